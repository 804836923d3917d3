//! The model check after a solve: do the data agree with the model and its noise
//! levels, and which captures do not?
//!
//! 1. **Held-out fit.** The test captures took no part in the solve. Under the
//!    calibrated model their corners' residuals have the covariance
//!    `C = σ_px² I + J_ξ Σ_robot J_ξᵀ + J_g Σ_g J_gᵀ` per capture (pixel noise, the arm's
//!    pose error at that pose, the calibration's own uncertainty), so
//!    `χ² = Σ rᵀ C⁻¹ r` over their corners follows a χ² law with one degree of
//!    freedom per coordinate when the model is right. The check reports
//!    `ratio = √(χ²/dof)`: about 1 when the noise levels explain the held-out data,
//!    larger when something is unmodelled (an exact-pose solve of a real arm, a board
//!    that moved, a wrong model).
//! 2. **Robot-pose outliers.** A training capture whose estimated pose error is far
//!    beyond the others (a frame taken while the arm still moved, a wrong joint
//!    reading) is found by the standardised residual of its pose-error prior,
//!    `T = ξ̂ᵀ Σ_vv⁻¹ ξ̂` with `Σ_vv = Σ_robot − Cov(ξ̂)` (the part of the prior the data
//!    could not explain), which is χ²(6) for a capture that fits.
//!
//! The verdict reads them with thresholds stated below.

use super::covariance::Covariance;
use super::noise::pose_error_cofactor;
use super::pose_error::{NoiseLevels, RobotSigma, prior_weight};
use super::problem::{ObsSchur, Problem, Split, ba_corner_jacobian, ba_corner_pose_error_jacobian};
use super::state::{Layout, State};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};
use serde::{Deserialize, Serialize};

/// Overall reading of the model check.
// Named `ModelVerdict` in the API's document: `Verdict` there is a scheduled run's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
#[schema(as = ModelVerdict)]
pub enum Verdict {
    /// The data agree with the model and its noise levels.
    Good,
    /// Something deserves a look (see the reasons).
    Check,
    /// The calibration should not be trusted (see the reasons).
    Poor,
}

/// How the held-out test captures agree with the model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeldOutFit {
    /// Test captures used.
    pub captures: usize,
    /// Degrees of freedom (corner coordinates).
    pub dof: usize,
    /// `√(χ²/dof)`: 1 when the noise levels explain the held-out residuals.
    pub ratio: f64,
    /// Probability of a χ² at least this large if the model were right.
    pub p_value: f64,
}

/// A training capture whose pose error stands out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseOutlier {
    /// Capture id.
    pub capture: String,
    /// Size of its estimated pose error: translation mm, rotation degrees.
    pub mm: f64,
    /// Rotation, degrees.
    pub deg: f64,
    /// `T = ξ̂ᵀ Σ_vv⁻¹ ξ̂`.
    pub statistic: f64,
    /// Probability of a statistic at least this large for a capture that fits, times
    /// the number of captures tested (a family-wise bound).
    pub p_value: f64,
    /// Whether the solve left it out.
    pub left_out: bool,
}

/// The model check of a solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCheck {
    /// Overall reading.
    pub verdict: Verdict,
    /// What the verdict rests on, in words for the technician.
    pub reasons: Vec<String>,
    /// Held-out fit, when there are test captures.
    pub held_out: Option<HeldOutFit>,
    /// Training captures whose pose error stands out (with pose errors modelled).
    pub pose_outliers: Vec<PoseOutlier>,
}

/// Held-out ratio above which the verdict asks for a check, and above which it is poor.
pub const HELD_OUT_CHECK: f64 = 1.5;
/// See [`HELD_OUT_CHECK`].
pub const HELD_OUT_POOR: f64 = 3.0;
/// Family-wise p-value below which a capture's pose error is flagged.
pub const POSE_FLAG_P: f64 = 1e-2;
/// Family-wise p-value below which a capture is left out of the solve.
pub const POSE_DROP_P: f64 = 1e-4;
/// Robot pose noise above which a light arm's calibration deserves a look (mm, deg).
pub const ROBOT_CHECK: RobotSigma = RobotSigma {
    translation_m: 1e-3,
    rotation_rad: 0.0017453292519943296,
};
/// Pixel noise above which the corners deserve a look, px.
pub const PIXEL_CHECK_PX: f64 = 1.0;

/// Survival function of χ² with `k` degrees of freedom (Wilson-Hilferty: the cube root
/// of χ²/k is nearly normal; good to a few percent in the tail that matters here).
pub fn chi2_sf(x: f64, k: f64) -> f64 {
    if !(x > 0.0) || !(k > 0.0) {
        return 1.0;
    }
    let h = 2.0 / (9.0 * k);
    let z = ((x / k).cbrt() - (1.0 - h)) / h.sqrt();
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function (Numerical Recipes' Chebyshev fit, |error| < 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The held-out fit of a solution (its problem, state, layout, covariance and noise
/// levels), or `None` without test captures or covariance.
pub fn held_out_fit(
    problem: &Problem,
    sol_state: &State,
    layout: &Layout,
    covariance: Option<&Covariance>,
    noise: Option<NoiseLevels>,
) -> Option<HeldOutFit> {
    let cov = covariance?;
    let noise = noise?;
    let sigma2 = noise.pixel_px * noise.pixel_px;
    // Pose-error Jacobians need a (zero) pose error on every observation.
    let mut state = sol_state.clone();
    state.pose_errors = vec![Vector6::zeros(); problem.observations.len()];
    let robot_cov = noise.robot.map(|r| {
        let t = r.translation_m * r.translation_m;
        let a = r.rotation_rad * r.rotation_rad;
        Matrix6::from_diagonal(&Vector6::new(t, t, t, a, a, a))
    });
    let (mut chi2, mut dof, mut captures) = (0.0, 0usize, 0usize);
    for (o, ob) in problem.observations.iter().enumerate() {
        if ob.split != Split::Test {
            continue;
        }
        let mut rows_r = Vec::new();
        let mut rows_g: Vec<DMatrix<f64>> = Vec::new();
        let mut rows_x = Vec::new();
        for k in 0..ob.corners.len() {
            let Some((r, jg)) = ba_corner_jacobian(problem, o, k, &state, layout) else {
                continue;
            };
            let Some((_, jx)) = ba_corner_pose_error_jacobian(problem, o, k, &state, layout) else {
                continue;
            };
            rows_r.push(r);
            rows_g.push(jg);
            rows_x.push(jx);
        }
        let m = 2 * rows_r.len();
        if m == 0 {
            continue;
        }
        let n = layout.n_free;
        let mut jg = DMatrix::zeros(m, n);
        let mut jx = DMatrix::zeros(m, 6);
        let mut r = DVector::zeros(m);
        for (i, ((ri, gi), xi)) in rows_r.iter().zip(&rows_g).zip(&rows_x).enumerate() {
            r[2 * i] = ri.x;
            r[2 * i + 1] = ri.y;
            jg.view_mut((2 * i, 0), (2, n)).copy_from(gi);
            for c in 0..6 {
                jx[(2 * i, c)] = xi[(0, c)];
                jx[(2 * i + 1, c)] = xi[(1, c)];
            }
        }
        let mut c = &jg * &cov.matrix * jg.transpose();
        if let Some(rc) = &robot_cov {
            c += &jx * rc * jx.transpose();
        }
        for i in 0..m {
            c[(i, i)] += sigma2;
        }
        let Some(ch) = c.cholesky() else {
            continue;
        };
        chi2 += r.dot(&ch.solve(&r));
        dof += m;
        captures += 1;
    }
    (dof > 0).then(|| HeldOutFit {
        captures,
        dof,
        ratio: (chi2 / dof as f64).sqrt(),
        p_value: chi2_sf(chi2, dof as f64),
    })
}

/// Standardised pose-error statistics of the training captures at a solution:
/// `(observation, T, mm, deg)`. `schur` are the eliminated blocks of the final
/// evaluation; the covariance gives `Q_gg`.
pub fn pose_statistics(
    sol_state_pose_errors: &[Vector6<f64>],
    schur: &[ObsSchur],
    covariance: &Covariance,
    robot: &RobotSigma,
    pixel_px: f64,
) -> Vec<(usize, f64, f64, f64)> {
    // Cofactors are in the pixel-unit problem: Q = Cov / σ0².
    let s0 = covariance.sigma2.max(1e-300);
    let q_gg = &covariance.matrix / s0;
    let w = prior_weight(robot, pixel_px);
    let p_inv = w.try_inverse().unwrap_or_else(Matrix6::zeros);
    let mut out = Vec::new();
    for s in schur {
        let Some(xi) = sol_state_pose_errors.get(s.observation) else {
            continue;
        };
        let q = pose_error_cofactor(s, &q_gg);
        let vv = (p_inv - q) * s0;
        // Σ_vv may be close to singular along directions the data fix well: a
        // pseudo-inverse through its eigenvalues, ignoring the tiny ones.
        let eig = vv.symmetric_eigen();
        let top = eig.eigenvalues.max().max(1e-300);
        let mut t = 0.0;
        for i in 0..6 {
            let l = eig.eigenvalues[i];
            if l > 1e-6 * top {
                let proj = eig.eigenvectors.column(i).dot(xi);
                t += proj * proj / l;
            }
        }
        let mm = xi.fixed_rows::<3>(0).norm() * 1e3;
        let deg = xi.fixed_rows::<3>(3).norm().to_degrees();
        out.push((s.observation, t, mm, deg));
    }
    out
}

/// The verdict and its reasons from the parts of a check.
pub fn verdict(
    held_out: Option<&HeldOutFit>,
    pose_outliers: &[PoseOutlier],
    noise: Option<&NoiseLevels>,
    train_captures: usize,
) -> (Verdict, Vec<String>) {
    let mut v = Verdict::Good;
    let mut reasons = Vec::new();
    // Records a reason that lowers the verdict to `to` (never raises it).
    fn worse(to: Verdict, why: String, v: &mut Verdict, reasons: &mut Vec<String>) {
        if matches!(
            (*v, to),
            (Verdict::Good, _) | (Verdict::Check, Verdict::Poor)
        ) {
            *v = to;
        }
        reasons.push(why);
    }
    match held_out {
        Some(h) if h.ratio > HELD_OUT_POOR => worse(
            Verdict::Poor,
            format!(
                "the {} held-out test captures are {:.1}x farther from the model than the noise levels explain: something is not modelled (a board or camera that moved, wrong robot poses, a wrong robot model)",
                h.captures, h.ratio
            ),
            &mut v,
            &mut reasons,
        ),
        Some(h) if h.ratio > HELD_OUT_CHECK => worse(
            Verdict::Check,
            format!(
                "the {} held-out test captures are {:.1}x farther from the model than the noise levels explain",
                h.captures, h.ratio
            ),
            &mut v,
            &mut reasons,
        ),
        Some(h) => reasons.push(format!(
            "the {} held-out test captures agree with the model and its noise levels ({:.2}x)",
            h.captures, h.ratio
        )),
        None => reasons.push("no held-out test captures to check the model against".into()),
    }
    let left: Vec<&PoseOutlier> = pose_outliers.iter().filter(|p| p.left_out).collect();
    if !left.is_empty() {
        let to = if 10 * left.len() > train_captures {
            Verdict::Poor
        } else {
            Verdict::Check
        };
        worse(
            to,
            format!(
                "left out {} capture(s) whose robot pose was off far beyond the others (a frame taken while the arm moved?): {}",
                left.len(),
                left.iter()
                    .map(|p| format!("{} ({:.2} mm, {:.3}°)", p.capture, p.mm, p.deg))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            &mut v,
            &mut reasons,
        );
    }
    let flagged: Vec<&PoseOutlier> = pose_outliers.iter().filter(|p| !p.left_out).collect();
    if !flagged.is_empty() {
        worse(
            Verdict::Check,
            format!(
                "robot pose of {} capture(s) stands out: {}",
                flagged.len(),
                flagged
                    .iter()
                    .map(|p| format!("{} ({:.2} mm, {:.3}°)", p.capture, p.mm, p.deg))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            &mut v,
            &mut reasons,
        );
    }
    if let Some(n) = noise {
        if n.pixel_px > PIXEL_CHECK_PX {
            worse(
                Verdict::Check,
                format!(
                    "the corners are off by {:.2} px on average: check focus, motion blur and the board's flatness",
                    n.pixel_px
                ),
                &mut v,
                &mut reasons,
            );
        }
        if let Some(r) = n.robot
            && (r.translation_m > ROBOT_CHECK.translation_m
                || r.rotation_rad > ROBOT_CHECK.rotation_rad)
        {
            worse(
                Verdict::Check,
                format!(
                    "the arm's poses are off by {:.2} mm / {:.3}° beyond its kinematic model: check the payload, the robot model and that the board and camera are rigidly mounted",
                    r.mm(),
                    r.deg()
                ),
                &mut v,
                &mut reasons,
            );
        }
    }
    (v, reasons)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_tail_matches_known_quantiles() {
        // χ²(6) upper 5 % point 12.592, 0.1 % point 22.458; χ²(1000) 5 % point 1074.68.
        assert!((chi2_sf(12.592, 6.0) - 0.05).abs() < 0.003);
        assert!((chi2_sf(22.458, 6.0) - 0.001).abs() < 0.0002);
        assert!((chi2_sf(1074.68, 1000.0) - 0.05).abs() < 0.002);
        assert!((chi2_sf(1000.0, 1000.0) - 0.5).abs() < 0.01);
    }
}
