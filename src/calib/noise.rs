//! Noise levels from a solve with pose errors: variance components (Förstner's
//! iteration) over the pixel residuals and the per-capture pose errors
//! ([`super::pose_error`]), eliminated per capture by the solver
//! ([`super::problem::ObsSchur`]).

use super::pose_error::{NoiseLevels, RobotSigma};
use super::problem::ObsSchur;
use nalgebra::{DMatrix, Matrix6, Vector6};

/// Variance components of a solution with pose errors: the redundancy each group of
/// observations holds and the noise levels they imply (Förstner's iteration: a group's
/// variance is its squared residuals over its redundancy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarianceComponents {
    /// New noise levels.
    pub levels: NoiseLevels,
    /// Redundancy of the pixel coordinates, of the pose errors' translations and of
    /// their rotations (they sum to `2 corners − free globals`).
    pub redundancy: (f64, f64, f64),
}

/// Cofactor of one observation's pose error in the pixel-unit problem:
/// `Q_ξξ = H⁻¹ + H⁻¹ C Q_gg Cᵀ H⁻¹`, with `C` its coupling to the global columns.
pub fn pose_error_cofactor(s: &ObsSchur, q_gg: &DMatrix<f64>) -> Matrix6<f64> {
    let c = s.coupling(q_gg.nrows());
    let hc = s.h_inv * &c; // 6 x n
    let extra = &hc * q_gg * hc.transpose();
    s.h_inv + Matrix6::from_fn(|i, j| extra[(i, j)])
}

/// Inverse of a normal matrix scaled to unit diagonal first (its columns span metres,
/// radians and pixels), or `None` if it is singular.
pub fn scaled_inverse(n: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let k = n.nrows();
    let d: Vec<f64> = (0..k).map(|i| n[(i, i)].max(1e-300).sqrt()).collect();
    let scaled = DMatrix::from_fn(k, k, |i, j| n[(i, j)] / (d[i] * d[j]));
    let inv = scaled.cholesky()?.inverse();
    Some(DMatrix::from_fn(k, k, |i, j| inv[(i, j)] / (d[i] * d[j])))
}

/// One step of variance-component estimation at a solution whose normal matrix is
/// `jtj` (pose errors eliminated, pixel units, no robust weights), with `schur` the
/// eliminated blocks, `prior` the weight the solve used, `pixel_sq` the sum of squared
/// pixel residuals over `pixel_coords` coordinates, and `pose_errors` the estimates.
/// `None` if the normal matrix is singular or a redundancy is not positive.
pub fn variance_components(
    jtj: &DMatrix<f64>,
    schur: &[ObsSchur],
    prior: &Matrix6<f64>,
    pose_errors: &[Vector6<f64>],
    pixel_sq: f64,
    pixel_coords: usize,
) -> Option<VarianceComponents> {
    let q_gg = scaled_inverse(jtj)?;
    let (mut r_t, mut r_r) = (0.0, 0.0);
    let (mut sq_t, mut sq_r) = (0.0, 0.0);
    for s in schur {
        let q = pose_error_cofactor(s, &q_gg);
        for k in 0..3 {
            r_t += 1.0 - prior[(k, k)] * q[(k, k)];
            r_r += 1.0 - prior[(k + 3, k + 3)] * q[(k + 3, k + 3)];
        }
        let xi = pose_errors.get(s.observation)?;
        sq_t += xi.fixed_rows::<3>(0).norm_squared();
        sq_r += xi.fixed_rows::<3>(3).norm_squared();
    }
    let r_px = pixel_coords as f64 - jtj.nrows() as f64 - r_t - r_r;
    if !(r_px > 0.0 && r_t > 0.0 && r_r > 0.0) {
        return None;
    }
    Some(VarianceComponents {
        levels: NoiseLevels {
            pixel_px: (pixel_sq / r_px).sqrt(),
            robot: Some(RobotSigma {
                translation_m: (sq_t / r_t).sqrt(),
                rotation_rad: (sq_r / r_r).sqrt(),
            }),
        },
        redundancy: (r_px, r_t, r_r),
    })
}
