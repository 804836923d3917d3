//! Parameter covariance, standard deviations and correlations at a solution.
//!
//! `Σ = σ² (JᵀWJ)⁻¹` with `σ² = Σ w|r|² / (m - n)` (m residual coordinates, n free
//! parameters): the Gauss-Newton approximation, valid when the model is right and the
//! noise is independent with equal variance, which the residual report lets a user
//! check.

use super::state::Layout;
use nalgebra::DMatrix;

/// Uncertainty of a solution.
#[derive(Debug, Clone)]
pub struct Covariance {
    /// Over the free columns.
    pub matrix: DMatrix<f64>,
    /// Estimated residual variance per coordinate, px².
    pub sigma2: f64,
}

/// A strongly correlated pair.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Correlation {
    /// First parameter.
    pub a: String,
    /// Second parameter.
    pub b: String,
    /// Correlation coefficient.
    pub rho: f64,
}

impl Covariance {
    /// From the normal matrix, the weighted squared residual sum and the count `m`.
    pub fn new(jtj: &DMatrix<f64>, weighted_sq_sum: f64, m: usize) -> Option<Self> {
        let n = jtj.nrows();
        if m <= n {
            return None;
        }
        let sigma2 = weighted_sq_sum / (m - n) as f64;
        // Scale to unit diagonal before inverting: columns span many units.
        let d: Vec<f64> = (0..n).map(|i| jtj[(i, i)].max(1e-300).sqrt()).collect();
        let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] / (d[i] * d[j]));
        let inv = scaled.cholesky()?.inverse();
        let matrix = DMatrix::from_fn(n, n, |i, j| sigma2 * inv[(i, j)] / (d[i] * d[j]));
        Some(Self { matrix, sigma2 })
    }

    /// Standard deviation of a free column.
    pub fn std(&self, col: usize) -> f64 {
        self.matrix[(col, col)].max(0.0).sqrt()
    }

    /// The `count` strongest correlations among the named parameters.
    pub fn strongest(&self, layout: &Layout, count: usize) -> Vec<Correlation> {
        let n = self.matrix.nrows();
        let mut all = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let rho = self.matrix[(i, j)] / (self.std(i) * self.std(j)).max(1e-300);
                all.push((rho, i, j));
            }
        }
        all.sort_by(|a, b| b.0.abs().total_cmp(&a.0.abs()));
        all.into_iter()
            .take(count)
            .map(|(rho, i, j)| Correlation {
                a: layout.column_name(i).into(),
                b: layout.column_name(j).into(),
                rho,
            })
            .collect()
    }
}
