//! Inverse kinematics by damped least squares with null-space joint-limit avoidance.
//!
//! Each iteration solves `J dq = e` for the 6-vector pose error `e` (position of the
//! flange origin and rotation log, base frame) as `dq = J^T (J J^T + λ² I)^-1 e`; for
//! redundant arms (7 DOF) a step `(I - J^+ J) ∇h` in the null space pushes joints
//! toward the middle of their range without moving the flange. Joints are clamped to
//! the limits shrunk by a margin, so any returned solution respects the margin.
//! It is local: callers try several seeds (the model's home first).

use super::fk::fk_with_jacobians;
use super::model::{KinematicsError, Mdh, RobotModel};
use crate::geometry::Pose;
use nalgebra::{DMatrix, DVector, Vector3};

/// Tunables of the IK solver.
#[derive(Debug, Clone, Copy)]
pub struct IkOptions {
    /// Maximum iterations per seed.
    pub max_iterations: usize,
    /// Position tolerance, metres.
    pub position_tolerance: f64,
    /// Orientation tolerance, radians.
    pub rotation_tolerance: f64,
    /// Damping λ of the least-squares step.
    pub damping: f64,
    /// Distance kept from every joint limit, radians.
    pub limit_margin: f64,
    /// Gain of the null-space limit-avoidance step.
    pub null_space_gain: f64,
    /// Largest joint step per iteration, radians.
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 300,
            position_tolerance: 1e-7,
            rotation_tolerance: 1e-7,
            damping: 1e-3,
            limit_margin: 0.05,
            null_space_gain: 0.05,
            max_step: 0.3,
        }
    }
}

/// Why IK failed.
#[derive(Debug, thiserror::Error)]
pub enum IkError {
    /// No seed converged within the limits.
    #[error(
        "target unreachable within joint limits (margin {margin:.3} rad): best attempt missed by {position_mm:.2} mm and {rotation_deg:.3}°"
    )]
    Unreachable {
        /// Position miss of the best attempt, mm.
        position_mm: f64,
        /// Rotation miss of the best attempt, degrees.
        rotation_deg: f64,
        /// Limit margin used, radians.
        margin: f64,
    },
    /// Bad joint vector or model.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

fn pose_error(target: &Pose, current: &Pose) -> DVector<f64> {
    let dp: Vector3<f64> = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    DVector::from_row_slice(&[dp.x, dp.y, dp.z, dr.x, dr.y, dr.z])
}

/// Solves `fk(mdh, q) = target` from each seed in turn; returns the first solution within
/// the model's limits shrunk by `opts.limit_margin`.
pub fn solve_ik(
    model: &RobotModel,
    mdh: &Mdh,
    target: &Pose,
    seeds: &[Vec<f64>],
    opts: &IkOptions,
) -> Result<Vec<f64>, IkError> {
    let n = model.joints();
    let mut best = (f64::INFINITY, f64::INFINITY);
    // Each seed is tried with limit avoidance first, then without: near a limit the
    // avoidance step can fight the clamp and stall.
    let gains = [opts.null_space_gain, 0.0];
    for (seed, gain) in seeds
        .iter()
        .flat_map(|s| gains.iter().map(move |g| (s, *g)))
    {
        model.check_joints(seed)?;
        let mut q: Vec<f64> = seed
            .iter()
            .zip(&model.limits)
            .map(|(v, l)| v.clamp(l.lower + opts.limit_margin, l.upper - opts.limit_margin))
            .collect();
        for _ in 0..opts.max_iterations {
            let jac = fk_with_jacobians(mdh, &q)?;
            let e = pose_error(target, &jac.t_base_ee);
            let pos_err = e.rows(0, 3).norm();
            let rot_err = e.rows(3, 3).norm();
            if pos_err < best.0 {
                best = (pos_err, rot_err);
            }
            if pos_err < opts.position_tolerance && rot_err < opts.rotation_tolerance {
                return Ok(q);
            }
            // Rows: velocity of the flange origin, then angular velocity.
            let p = jac.t_base_ee.translation.vector;
            let mut j = DMatrix::zeros(6, n);
            for (k, tw) in jac.joints.iter().enumerate() {
                let w = Vector3::new(tw[0], tw[1], tw[2]);
                let v = Vector3::new(tw[3], tw[4], tw[5]) + w.cross(&p);
                j.view_mut((0, k), (3, 1)).copy_from(&v);
                j.view_mut((3, k), (3, 1)).copy_from(&w);
            }
            let jt = j.transpose();
            let jjt = &j * &jt + DMatrix::identity(6, 6) * opts.damping.powi(2);
            let Some(inv) = jjt.try_inverse() else {
                break;
            };
            let pinv = &jt * inv;
            let mut dq = &pinv * &e;
            if n > 6 && gain > 0.0 {
                let grad = DVector::from_iterator(
                    n,
                    q.iter().zip(&model.limits).map(|(v, l)| {
                        let mid = 0.5 * (l.lower + l.upper);
                        let half = 0.5 * (l.upper - l.lower);
                        -(v - mid) / (half * half)
                    }),
                );
                // An undamped projector: the damped one leaks into the task and would
                // hold the flange off target by about gain * λ².
                let jjt0 = &j * &jt + DMatrix::identity(6, 6) * 1e-12;
                if let Some(inv0) = jjt0.try_inverse() {
                    let null = DMatrix::identity(n, n) - &jt * inv0 * &j;
                    dq += null * grad * gain;
                }
            }
            let step = dq.amax();
            if step > opts.max_step {
                dq *= opts.max_step / step;
            }
            for (k, l) in model.limits.iter().enumerate() {
                q[k] =
                    (q[k] + dq[k]).clamp(l.lower + opts.limit_margin, l.upper - opts.limit_margin);
            }
        }
    }
    Err(IkError::Unreachable {
        position_mm: best.0 * 1e3,
        rotation_deg: best.1.to_degrees(),
        margin: opts.limit_margin,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::fk;
    use rand::{Rng, SeedableRng};

    #[test]
    fn round_trips_on_random_reachable_poses() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let opts = IkOptions::default();
        for name in ["panda", "ur5e", "ur10e"] {
            let m = RobotModel::load(name).unwrap();
            let mut solved = 0;
            let trials = 30;
            for _ in 0..trials {
                let q_true: Vec<f64> = m
                    .limits
                    .iter()
                    .map(|l| rng.random_range(l.lower + 0.2..l.upper - 0.2))
                    .collect();
                let target = fk(&m.nominal, &q_true).unwrap();
                // Seeds: a perturbation of the truth's neighbourhood and the home pose.
                let near: Vec<f64> = q_true
                    .iter()
                    .map(|v| v + rng.random_range(-0.3..0.3))
                    .collect();
                let seeds = vec![near, m.home.clone()];
                if let Ok(q) = solve_ik(&m, &m.nominal, &target, &seeds, &opts) {
                    let got = fk(&m.nominal, &q).unwrap();
                    assert!((got.translation.vector - target.translation.vector).norm() < 1e-6);
                    assert!((got.rotation * target.rotation.inverse()).angle() < 1e-6);
                    assert!(m.within_limits(&q, opts.limit_margin - 1e-12));
                    solved += 1;
                }
            }
            assert!(
                solved >= trials * 9 / 10,
                "{name}: solved {solved}/{trials}"
            );
        }
    }

    #[test]
    fn reports_unreachable() {
        let m = RobotModel::load("panda").unwrap();
        let far = Pose::translation(3.0, 0.0, 0.5);
        let e = solve_ik(
            &m,
            &m.nominal,
            &far,
            std::slice::from_ref(&m.home),
            &IkOptions::default(),
        )
        .unwrap_err();
        assert!(matches!(e, IkError::Unreachable { position_mm, .. } if position_mm > 1000.0));
    }
}
