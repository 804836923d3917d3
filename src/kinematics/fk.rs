//! Forward kinematics and its exact Jacobians.

use super::model::{KinematicsError, Mdh, MdhRow, ParamKind};
use crate::geometry::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

/// A spatial twist `(omega, v)` in the base frame: `dT T^-1 = [[omega]x, v; 0, 0]`.
/// A point `p` (base frame) carried by the moving part changes by `omega x p + v`.
pub type Twist = Vector6<f64>;

/// Elementary operations of one row, in order, each with its parameter kind.
const OPS: [ParamKind; 5] = [
    ParamKind::Alpha,
    ParamKind::A,
    ParamKind::Beta,
    ParamKind::Theta,
    ParamKind::D,
];

fn elementary(kind: ParamKind, value: f64) -> Pose {
    match kind {
        ParamKind::Alpha => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), value),
        ),
        ParamKind::A => Isometry3::translation(value, 0.0, 0.0),
        ParamKind::Beta => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), value),
        ),
        ParamKind::Theta => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), value),
        ),
        ParamKind::D => Isometry3::translation(0.0, 0.0, value),
    }
}

/// Spatial twist of an elementary op's generator, carried to the base frame by the pose
/// `p` of the frame in which the op acts (the adjoint `Ad_p`).
fn generator_twist(kind: ParamKind, p: &Pose) -> Twist {
    let (axis, rotational) = match kind {
        ParamKind::Alpha => (Vector3::x(), true),
        ParamKind::A => (Vector3::x(), false),
        ParamKind::Beta => (Vector3::y(), true),
        ParamKind::Theta => (Vector3::z(), true),
        ParamKind::D => (Vector3::z(), false),
    };
    let r_axis = p.rotation * axis;
    if rotational {
        let v = p.translation.vector.cross(&r_axis);
        Vector6::new(r_axis.x, r_axis.y, r_axis.z, v.x, v.y, v.z)
    } else {
        Vector6::new(0.0, 0.0, 0.0, r_axis.x, r_axis.y, r_axis.z)
    }
}

fn row_value(row: &MdhRow, kind: ParamKind, q: f64) -> f64 {
    match kind {
        ParamKind::Theta => row.theta + q,
        k => row.get(k),
    }
}

/// Poses of every joint frame and the flange: `t_base_frame[i]` for joint rows `1..=n`,
/// then `t_base_ee` last.
pub fn fk_all(mdh: &Mdh, q: &[f64]) -> Result<Vec<Pose>, KinematicsError> {
    check_len(mdh, q)?;
    let mut p = Pose::identity();
    let mut out = Vec::with_capacity(mdh.rows.len());
    for (i, row) in mdh.rows.iter().enumerate() {
        let qi = q.get(i).copied().unwrap_or(0.0);
        for kind in OPS {
            if kind == ParamKind::Beta && !mdh.has_beta[i] {
                continue;
            }
            p *= elementary(kind, row_value(row, kind, qi));
        }
        out.push(p);
    }
    Ok(out)
}

fn check_len(mdh: &Mdh, q: &[f64]) -> Result<(), KinematicsError> {
    if q.len() != mdh.joints() {
        return Err(KinematicsError::JointCount {
            robot: "model".into(),
            expected: mdh.joints(),
            actual: q.len(),
        });
    }
    Ok(())
}

/// Flange pose `t_base_ee`.
pub fn fk(mdh: &Mdh, q: &[f64]) -> Result<Pose, KinematicsError> {
    fk_all(mdh, q).map(|v| v[v.len() - 1])
}

/// Flange pose with the spatial twists of every joint and every kinematic parameter.
#[derive(Debug, Clone)]
pub struct ChainJacobian {
    /// `t_base_ee`.
    pub t_base_ee: Pose,
    /// `d t_base_ee / d q_i` as spatial twists, one per joint.
    pub joints: Vec<Twist>,
    /// `d t_base_ee / d parameter` as spatial twists, in [`Mdh::parameters`] order.
    pub params: Vec<Twist>,
}

/// Forward kinematics with exact joint and parameter Jacobians.
pub fn fk_with_jacobians(mdh: &Mdh, q: &[f64]) -> Result<ChainJacobian, KinematicsError> {
    check_len(mdh, q)?;
    let mut p = Pose::identity();
    let mut joints = Vec::with_capacity(mdh.joints());
    let mut params = Vec::with_capacity(mdh.rows.len() * 5);
    for (i, row) in mdh.rows.iter().enumerate() {
        let qi = q.get(i).copied().unwrap_or(0.0);
        for kind in OPS {
            if kind == ParamKind::Beta && !mdh.has_beta[i] {
                continue;
            }
            // The generator commutes with its own op, so the frame before the op carries it.
            let twist = generator_twist(kind, &p);
            params.push(twist);
            if kind == ParamKind::Theta && i < mdh.joints() {
                joints.push(twist);
            }
            p *= elementary(kind, row_value(row, kind, qi));
        }
    }
    Ok(ChainJacobian {
        t_base_ee: p,
        joints,
        params,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::RobotModel;
    use rand::{Rng, SeedableRng};

    /// Twist that maps `a` to `b` to first order: (log(Rb Ra^T), tb - ta - omega x ta).
    /// `centre` is the pose at the unperturbed value (keeps the difference O(h²)).
    fn finite_twist(a: &Pose, b: &Pose, centre: &Pose, h: f64) -> Twist {
        let dr = (b.rotation * a.rotation.inverse()).scaled_axis() / h;
        let dt = (b.translation.vector - a.translation.vector) / h;
        let v = dt - dr.cross(&centre.translation.vector);
        Vector6::new(dr.x, dr.y, dr.z, v.x, v.y, v.z)
    }

    fn random_q(m: &RobotModel, rng: &mut impl Rng) -> Vec<f64> {
        m.limits
            .iter()
            .map(|l| rng.random_range(l.lower..l.upper))
            .collect()
    }

    #[test]
    fn panda_flange_height_at_zero() {
        let m = RobotModel::load("panda").unwrap();
        let t = fk(&m.nominal, &[0.0; 7]).unwrap();
        assert!(
            (t.translation.z - 0.926).abs() < 1e-12,
            "{}",
            t.translation.z
        );
        assert!((t.translation.x - 0.088).abs() < 1e-12);
        assert!(t.translation.y.abs() < 1e-12);
    }

    #[test]
    fn ur5e_matches_published_zero_pose() {
        // UR5e at zero joints (standard DH): flange at x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        let m = RobotModel::load("ur5e").unwrap();
        let t = fk(&m.nominal, &[0.0; 6]).unwrap();
        let want = Vector3::new(-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997);
        assert!(
            (t.translation.vector - want).norm() < 1e-12,
            "{:?}",
            t.translation
        );
    }

    #[test]
    fn jacobians_match_central_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for name in ["panda", "ur5e", "ur10e"] {
            let m = RobotModel::load(name).unwrap();
            let mut mdh = m.nominal.clone();
            // Non-zero betas so their derivatives are exercised away from zero.
            for (row, hb) in mdh.has_beta.clone().iter().enumerate() {
                if *hb {
                    mdh.rows[row].beta = 0.01;
                }
            }
            for _ in 0..20 {
                let q = random_q(&m, &mut rng);
                let jac = fk_with_jacobians(&mdh, &q).unwrap();
                let h = 1e-6;
                for (k, (row, kind)) in mdh.parameters().iter().enumerate() {
                    let mut plus = mdh.clone();
                    *plus.rows[*row].get_mut(*kind) += h;
                    let mut minus = mdh.clone();
                    *minus.rows[*row].get_mut(*kind) -= h;
                    let tp = fk(&plus, &q).unwrap();
                    let tm = fk(&minus, &q).unwrap();
                    let fd = finite_twist(&tm, &tp, &jac.t_base_ee, 2.0 * h);
                    let err = (fd - jac.params[k]).norm();
                    assert!(
                        err < 1e-8,
                        "{name} {} err {err}",
                        mdh.param_name(*row, *kind)
                    );
                }
                for j in 0..q.len() {
                    let mut qp = q.clone();
                    qp[j] += h;
                    let mut qm = q.clone();
                    qm[j] -= h;
                    let fd = finite_twist(
                        &fk(&mdh, &qm).unwrap(),
                        &fk(&mdh, &qp).unwrap(),
                        &jac.t_base_ee,
                        2.0 * h,
                    );
                    assert!((fd - jac.joints[j]).norm() < 1e-8, "{name} joint {j}");
                }
                assert!(
                    (jac.t_base_ee.to_homogeneous() - fk(&mdh, &q).unwrap().to_homogeneous())
                        .abs()
                        .max()
                        < 1e-14
                );
            }
        }
    }

    #[test]
    fn fk_all_ends_with_flange_and_checks_length() {
        let m = RobotModel::load("panda").unwrap();
        let all = fk_all(&m.nominal, &m.home).unwrap();
        assert_eq!(all.len(), 8);
        assert_eq!(all[7], fk(&m.nominal, &m.home).unwrap());
        assert!(fk(&m.nominal, &[0.0; 3]).is_err());
    }
}
