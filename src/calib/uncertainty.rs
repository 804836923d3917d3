//! Predicted uncertainty of what a calibration predicts: the point-in-camera error.
//!
//! For captures i and j, the point `p` 0.5 m in front of camera i is predicted in
//! camera j as `p_j = C_j⁻¹ C_i p` with `C = t_base_ee(q) t_ee_cam`. Its Jacobian with
//! respect to the free kinematic, compliance and hand-eye parameters follows from the spatial
//! twists of `C_i` and `C_j`: `dp_j = R_jᵀ [(ω_i − ω_j) × P + v_i − v_j]`, `P = C_i p`.
//! Propagating the parameter covariance gives `E|δp_j|² = tr(J Σ Jᵀ)`; the RMS over
//! pairs is the predicted counterpart of the true point-in-camera error.
//!
//! Where the solve modelled the robot's pose error, the arm's own error at each of the
//! two poses adds to it (the calibration cannot predict it, a real arm has it at every
//! pose): `tr(J_ξi Σ_robot J_ξiᵀ) + tr(J_ξj Σ_robot J_ξjᵀ)`, with `J_ξ` the map of a
//! flange-frame pose error to `δp_j`.

use super::method::Solution;
use crate::geometry::Pose;
use nalgebra::{DMatrix, Point3, Vector3};

/// Depth of the probe point in front of the camera, metres (as in the evaluation).
const PROBE_DEPTH_M: f64 = 0.5;

fn unit(i: usize) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    v[i] = 1.0;
    v
}

/// A free column and the spatial twist `(omega, v)` it gives the camera pose.
type ColumnTwist = (usize, Vector3<f64>, Vector3<f64>);

/// Camera pose and its spatial twists (base frame) for every free column that moves it.
/// Also returns the flange origin (base frame).
fn camera_twists(sol: &Solution, q: &[f64]) -> Option<(Pose, Vec<ColumnTwist>, Vector3<f64>)> {
    let (t_be, columns) = sol
        .problem
        .flange_and_twists(&sol.state, &sol.layout, q, true)?;
    let mut out: Vec<ColumnTwist> = columns
        .iter()
        .map(|(c, t)| {
            (
                *c,
                Vector3::new(t[0], t[1], t[2]),
                Vector3::new(t[3], t[4], t[5]),
            )
        })
        .collect();
    let t_ec = sol.state.t_ee_cam.translation.vector;
    for k in 0..6 {
        if let Some(c) = sol.layout.he_cols[k] {
            let (w_ee, v_ee) = if k < 3 {
                (unit(k), t_ec.cross(&unit(k)))
            } else {
                (Vector3::zeros(), unit(k - 3))
            };
            let w = t_be.rotation * w_ee;
            let v = t_be.rotation * v_ee + t_be.translation.vector.cross(&w);
            out.push((c, w, v));
        }
    }
    Some((t_be * sol.state.t_ee_cam, out, t_be.translation.vector))
}

/// Covariance-predicted RMS point-in-camera error (mm) over the given joint
/// configurations (all ordered pairs), or `None` without a covariance: the calibration's
/// own uncertainty plus, where the solve modelled it, the arm's pose error at both poses.
pub fn predicted_point_in_camera_rms_mm(
    sol: &Solution,
    configurations: &[Vec<f64>],
) -> Option<f64> {
    let p = predicted_point_in_camera(sol, configurations)?;
    Some((p.calibration_mm.powi(2) + p.robot_mm.powi(2)).sqrt())
}

/// The two parts of the predicted point-in-camera error, RMS over pairs, mm.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PredictedError {
    /// From the calibration's parameter uncertainty.
    pub calibration_mm: f64,
    /// From the arm's own pose error at the two poses (0 with exact poses).
    pub robot_mm: f64,
}

/// Both parts of the predicted point-in-camera error over the configurations.
pub fn predicted_point_in_camera(
    sol: &Solution,
    configurations: &[Vec<f64>],
) -> Option<PredictedError> {
    let cov = sol.covariance.as_ref()?;
    // Σ_robot in the pixel-noise scale the covariance carries: the solve weighed the
    // pose errors with these levels.
    let robot = sol.noise.and_then(|n| n.robot);
    let mut robot_sum = 0.0;
    let frames: Vec<_> = configurations
        .iter()
        .filter_map(|q| camera_twists(sol, q))
        .collect();
    let n = sol.layout.n_free;
    let probe = Point3::new(0.0, 0.0, PROBE_DEPTH_M);
    let mut sum = 0.0;
    let mut count = 0usize;
    for (a, (ci, ti, fi)) in frames.iter().enumerate() {
        let p = (ci * probe).coords;
        for (b, (cj, tj, fj)) in frames.iter().enumerate() {
            if a == b {
                continue;
            }
            let rjt = cj.rotation.inverse();
            let mut j = DMatrix::zeros(3, n);
            for (c, w, v) in ti {
                let d = rjt * (w.cross(&p) + v);
                for r in 0..3 {
                    j[(r, *c)] += d[r];
                }
            }
            for (c, w, v) in tj {
                let d = rjt * (w.cross(&p) + v);
                for r in 0..3 {
                    j[(r, *c)] -= d[r];
                }
            }
            sum += (&j * &cov.matrix * j.transpose()).trace();
            if let Some(r) = robot {
                // A flange error at pose i moves P by ω × P + v (its spatial twist),
                // at pose j the camera, so p_j moves by the same amount the other way:
                // with ω = R δφ, v = R δρ + t × ω, E|δp_j|² = 3 σ_t² + 2 σ_r² |P − t|²
                // per pose (t the flange origin; isotropic errors).
                let st2 = r.translation_m.powi(2);
                let sr2 = r.rotation_rad.powi(2);
                robot_sum +=
                    6.0 * st2 + 2.0 * sr2 * ((p - fi).norm_squared() + (p - fj).norm_squared());
            }
            count += 1;
        }
    }
    (count > 0).then(|| PredictedError {
        calibration_mm: (sum / count as f64).sqrt() * 1e3,
        robot_mm: (robot_sum / count as f64).sqrt() * 1e3,
    })
}
