//! Kinematic calibration from laser-tracker measurements (the paper's Table 3 baseline).
//!
//! A marker sits at an unknown point `m` on the flange; the tracker measures it in its
//! own frame, whose pose `t_tracker_base` is unknown too. Residual per measurement:
//! `r = t_tracker_base · fk(q; θ) · m − p` (metres). The kinematic columns come from
//! the chain's spatial twists (`d(Pm) = ω × P + v`), the tracker pose is box-plus in the
//! tracker frame and the marker enters through the flange rotation. What a point
//! marker cannot reveal (the base gauge, the flange row, the last joint's zero) is
//! found and fixed by the same rank-revealing step as the image solvers.

use super::identify::{Unidentifiable, find_unidentifiable_named};
use super::lm::{Linearization, LmOptions, minimize};
use super::problem::TrackerMeasurement;
use super::state::{Blocks, Layout};
use crate::geometry::{Pose, kabsch, perturb};
use crate::kinematics::{Mdh, fk, fk_with_jacobians};
use nalgebra::{DMatrix, DVector, Point3, Vector3};

/// Result of a tracker calibration.
#[derive(Debug, Clone)]
pub struct TrackerSolution {
    /// Calibrated kinematics.
    pub mdh: Mdh,
    /// Estimated `t_tracker_base`.
    pub t_tracker_base: Pose,
    /// Estimated marker position in the flange frame, metres.
    pub marker_in_ee: Vector3<f64>,
    /// RMS 3D residual, mm.
    pub rms_mm: f64,
    /// Parameters fixed as unidentifiable.
    pub unidentifiable: Vec<Unidentifiable>,
}

#[derive(Clone)]
struct S {
    mdh: Mdh,
    t_tb: Pose,
    m: Vector3<f64>,
}

/// Why a tracker calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    /// Too few measurements.
    #[error("laser-tracker calibration needs at least {required} measurements, got {actual}")]
    TooFew {
        /// Needed.
        required: usize,
        /// Given.
        actual: usize,
    },
    /// Numerical failure.
    #[error("laser-tracker calibration failed: {0}")]
    Failed(String),
}

/// Calibrates kinematics from tracker measurements, starting from `start`.
pub fn calibrate_from_tracker(
    start: &Mdh,
    meas: &[TrackerMeasurement],
    lm: &LmOptions,
    tolerance: f64,
) -> Result<TrackerSolution, TrackerError> {
    if meas.len() < 10 {
        return Err(TrackerError::TooFew {
            required: 10,
            actual: meas.len(),
        });
    }
    // Initial tracker pose: register the nominal flange origins onto the measurements.
    let src: Vec<Point3<f64>> = meas
        .iter()
        .map(|t| fk(start, &t.joints).map(|p| Point3::from(p.translation.vector)))
        .collect::<Result<_, _>>()
        .map_err(|e| TrackerError::Failed(e.to_string()))?;
    let dst: Vec<Point3<f64>> = meas.iter().map(|t| Point3::from(t.position)).collect();
    let t_tb = kabsch(&src, &dst).map_err(|e| TrackerError::Failed(e.to_string()))?;
    let mut layout = Layout::new(
        start,
        0,
        0,
        Blocks {
            kinematics: true,
            hand_eye: false,
            intrinsics: false,
            boards: false,
            image_poses: false,
            compliance: false,
        },
        &|_| None,
    );
    // Columns: tracker pose (6), marker (3), then the free kinematic columns.
    let names = |layout: &Layout| -> Vec<String> {
        let mut n: Vec<String> = [
            "tracker.rx",
            "tracker.ry",
            "tracker.rz",
            "tracker.tx",
            "tracker.ty",
            "tracker.tz",
            "marker.x",
            "marker.y",
            "marker.z",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        n.extend(layout.free().map(|p| p.name.clone()));
        n
    };
    let eval = |layout: &Layout, s: &S, jac: bool| -> Linearization {
        let n = 9 + layout.n_free;
        let mut jtj = DMatrix::zeros(if jac { n } else { 0 }, if jac { n } else { 0 });
        let mut jtr = DVector::zeros(if jac { n } else { 0 });
        let mut cost = 0.0;
        for t in meas {
            let Ok(chain) = fk_with_jacobians(&s.mdh, &t.joints) else {
                continue;
            };
            let p_base = chain.t_base_ee * Point3::from(s.m);
            let p_tr = s.t_tb * p_base;
            let r = p_tr.coords - t.position;
            cost += 0.5 * r.norm_squared();
            if !jac {
                continue;
            }
            let mut j = DMatrix::zeros(3, n);
            let rot_tb = s.t_tb.rotation.to_rotation_matrix().into_inner();
            let rp = rot_tb * p_base.coords;
            for a in 0..3 {
                let mut e = Vector3::zeros();
                e[a] = 1.0;
                j.fixed_view_mut::<3, 1>(0, a).copy_from(&e.cross(&rp));
                j[(a, 3 + a)] = 1.0;
            }
            let r_be = chain.t_base_ee.rotation.to_rotation_matrix().into_inner();
            j.fixed_view_mut::<3, 3>(0, 6).copy_from(&(rot_tb * r_be));
            for (i, c) in layout.kin_cols.iter().enumerate() {
                if let (Some(c), Some(tw)) = (c, chain.params.get(i)) {
                    let w = Vector3::new(tw[0], tw[1], tw[2]);
                    let v = Vector3::new(tw[3], tw[4], tw[5]);
                    j.fixed_view_mut::<3, 1>(0, 9 + c)
                        .copy_from(&(rot_tb * (w.cross(&p_base.coords) + v)));
                }
            }
            jtj += j.transpose() * &j;
            jtr += j.transpose() * r;
        }
        Linearization { jtj, jtr, cost }
    };
    let apply = |layout: &Layout, s: &S, d: &DVector<f64>| -> S {
        let kin = DVector::from_iterator(layout.n_free, (0..layout.n_free).map(|c| d[9 + c]));
        let mut mdh = s.mdh.clone();
        for (i, (row, kind)) in layout.kin_params.iter().enumerate() {
            if let Some(c) = layout.kin_cols[i] {
                *mdh.rows[*row].get_mut(*kind) += kin[c];
            }
        }
        S {
            mdh,
            t_tb: perturb(
                &s.t_tb,
                &Vector3::new(d[0], d[1], d[2]),
                &Vector3::new(d[3], d[4], d[5]),
            ),
            m: s.m + Vector3::new(d[6], d[7], d[8]),
        }
    };
    let mut s = S {
        mdh: start.clone(),
        t_tb,
        m: Vector3::zeros(),
    };
    // Stage 1: tracker pose and marker with the kinematics held.
    let all_fixed = Layout::new(
        start,
        0,
        0,
        Blocks {
            kinematics: false,
            hand_eye: false,
            intrinsics: false,
            boards: false,
            image_poses: false,
            compliance: false,
        },
        &|_| None,
    );
    let (s1, _) = minimize(
        s,
        &|x| eval(&all_fixed, x, true),
        &|x| eval(&all_fixed, x, false).cost,
        &|x, d| apply(&all_fixed, x, d),
        lm,
        &mut |_, _| {},
    );
    s = s1;
    // Stage 2: identifiability, then everything.
    let lin = eval(&layout, &s, true);
    let bad = find_unidentifiable_named(&lin.jtj, &names(&layout), tolerance);
    let col_param: Vec<usize> = (0..layout.n_free)
        .map(|c| {
            layout
                .params
                .iter()
                .position(|p| p.column == Some(c))
                .unwrap_or(0)
        })
        .collect();
    let mut unidentifiable = Vec::new();
    for (c, u) in bad {
        if c < 9 {
            return Err(TrackerError::Failed(format!(
                "{} cannot be determined: {}",
                u.name, u.reason
            )));
        }
        layout.fix(col_param[c - 9], u.reason.clone());
        unidentifiable.push(u);
    }
    layout.reindex();
    let (s2, rep) = minimize(
        s,
        &|x| eval(&layout, x, true),
        &|x| eval(&layout, x, false).cost,
        &|x, d| apply(&layout, x, d),
        lm,
        &mut |_, _| {},
    );
    let rms_mm = (2.0 * rep.final_cost / meas.len() as f64).sqrt() * 1e3;
    Ok(TrackerSolution {
        mdh: s2.mdh,
        t_tracker_base: s2.t_tb,
        marker_in_ee: s2.m,
        rms_mm,
        unidentifiable,
    })
}

/// Parses `tracker.csv`: a header, then `q1..qn,x_mm,y_mm,z_mm` per row.
pub fn parse_tracker_csv(text: &str, joints: usize) -> Result<Vec<TrackerMeasurement>, String> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.starts_with('q')) {
            continue;
        }
        let vals: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse::<f64>()).collect();
        let vals = vals.map_err(|e| format!("tracker.csv line {}: {e}", i + 1))?;
        if vals.len() != joints + 3 {
            return Err(format!(
                "tracker.csv line {}: {} values, expected {} joints + x,y,z",
                i + 1,
                vals.len(),
                joints
            ));
        }
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(format!("tracker.csv line {}: non-finite value", i + 1));
        }
        out.push(TrackerMeasurement {
            joints: vals[..joints].to_vec(),
            position: Vector3::new(vals[joints], vals[joints + 1], vals[joints + 2]) * 1e-3,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::RobotModel;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recovers_kinematics_from_exact_measurements() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let model = RobotModel::load("panda").unwrap();
        let mut truth = model.nominal.clone();
        for (row, kind) in truth.parameters() {
            *truth.rows[row].get_mut(kind) += rng.random_range(-1e-3..1e-3);
        }
        let t_tb = Pose::translation(2.0, 0.5, 0.3) * Pose::rotation(Vector3::new(0.0, 0.0, 1.0));
        let m = Vector3::new(0.03, -0.02, 0.05);
        let meas: Vec<TrackerMeasurement> = (0..60)
            .map(|_| {
                let q: Vec<f64> = model
                    .limits
                    .iter()
                    .map(|l| rng.random_range(l.lower + 0.1..l.upper - 0.1))
                    .collect();
                let p = t_tb * (fk(&truth, &q).unwrap() * Point3::from(m));
                TrackerMeasurement {
                    joints: q,
                    position: p.coords,
                }
            })
            .collect();
        let sol =
            calibrate_from_tracker(&model.nominal, &meas, &LmOptions::default(), 1e-8).unwrap();
        assert!(sol.rms_mm < 1e-6, "rms {} mm", sol.rms_mm);
        // Predictions of the marker agree with the truth everywhere.
        let q = model.home.clone();
        let a = sol.t_tracker_base * (fk(&sol.mdh, &q).unwrap() * Point3::from(sol.marker_in_ee));
        let b = t_tb * (fk(&truth, &q).unwrap() * Point3::from(m));
        assert!((a - b).norm() < 1e-8);
        assert!(!sol.unidentifiable.is_empty());
    }

    #[test]
    fn csv_errors_name_the_line() {
        let e = parse_tracker_csv("q1,q2,x_mm,y_mm,z_mm\n0,0,1,2\n", 2).unwrap_err();
        assert!(e.contains("line 2"), "{e}");
        let ok = parse_tracker_csv("q1,q2,x_mm,y_mm,z_mm\n0.1,0.2,1000,2000,3000\n", 2).unwrap();
        assert!((ok[0].position.x - 1.0).abs() < 1e-12);
    }
}
