//! Levenberg-Marquardt on dense normal equations with Marquardt's diagonal scaling.
//!
//! Each iteration solves `(JᵀWJ + λ diag(JᵀWJ)) δ = -JᵀWr` by Cholesky; the diagonal
//! term makes the step invariant to the units of each parameter (metres, radians,
//! pixels). A step is taken only if it lowers the (robust) cost; λ shrinks after a
//! success and grows after a failure. Cost evaluation and linearisation are separate
//! closures so that rejected steps cost one residual pass, not a Jacobian. The run
//! ends when an accepted step lowers the cost by less than the tolerance (relative),
//! when a lightly damped step is predicted to, or when no damping finds a lower cost.

use nalgebra::{DMatrix, DVector};

/// Normal equations at a state.
#[derive(Debug, Clone)]
pub struct Linearization {
    /// `JᵀWJ` over the free parameters.
    pub jtj: DMatrix<f64>,
    /// `JᵀWr`.
    pub jtr: DVector<f64>,
    /// Robust cost `½ Σ ρ(|r|²)`.
    pub cost: f64,
}

/// Tunables of the optimiser.
#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    /// Maximum iterations (accepted or rejected linearisations).
    pub max_iterations: usize,
    /// Stop when the relative cost decrease of an accepted step is below this.
    pub cost_tolerance: f64,
    /// Initial damping.
    pub initial_lambda: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            cost_tolerance: 1e-12,
            initial_lambda: 1e-4,
        }
    }
}

/// Outcome of a run.
#[derive(Debug, Clone, Copy)]
pub struct LmReport {
    /// Linearisations made.
    pub iterations: usize,
    /// Cost at the start.
    pub initial_cost: f64,
    /// Cost at the end.
    pub final_cost: f64,
    /// Whether the run stopped on a tolerance rather than the iteration cap.
    pub converged: bool,
}

/// Minimises a cost. `linearize(x)` gives normal equations, `cost(x)` the cost only,
/// `apply(x, δ)` a new state, `progress(iter, cost)` is called after each iteration.
pub fn minimize<S: Clone>(
    mut x: S,
    linearize: &dyn Fn(&S) -> Linearization,
    cost: &dyn Fn(&S) -> f64,
    apply: &dyn Fn(&S, &DVector<f64>) -> S,
    opts: &LmOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> (S, LmReport) {
    let mut lambda = opts.initial_lambda;
    let mut lin = linearize(&x);
    let initial_cost = lin.cost;
    let mut current = lin.cost;
    let mut converged = false;
    let mut iterations = 0;
    let n = lin.jtr.len();
    if n == 0 {
        return (
            x,
            LmReport {
                iterations: 0,
                initial_cost,
                final_cost: current,
                converged: true,
            },
        );
    }
    while iterations < opts.max_iterations {
        iterations += 1;
        let mut a = lin.jtj.clone();
        let max_diag = (0..n)
            .map(|i| lin.jtj[(i, i)])
            .fold(0.0, f64::max)
            .max(1e-300);
        for i in 0..n {
            a[(i, i)] += lambda * lin.jtj[(i, i)].max(1e-12 * max_diag);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
            continue;
        };
        let delta = chol.solve(&(-&lin.jtr));
        // Gauss-Newton's predicted decrease of this step. At the optimum it falls to
        // rounding level: the step is still taken if it lowers the cost, but then the
        // run ends instead of rejecting rounding-noise steps while λ climbs (~30
        // cost evaluations).
        let predicted = -delta.dot(&lin.jtr) - 0.5 * delta.dot(&(&lin.jtj * &delta));
        let at_rounding_level = lambda <= 1.0 && predicted <= opts.cost_tolerance * current;
        let candidate = apply(&x, &delta);
        let c = cost(&candidate);
        if c.is_finite() && c < current {
            let rel = (current - c) / current.max(1e-300);
            x = candidate;
            current = c;
            lambda = (lambda / 3.0).max(1e-12);
            progress(iterations, current);
            if rel < opts.cost_tolerance || at_rounding_level {
                converged = true;
                break;
            }
            lin = linearize(&x);
        } else if at_rounding_level {
            converged = true;
            break;
        } else {
            lambda *= 4.0;
            if lambda > 1e12 {
                // No step lowers the cost: at a minimum to machine precision.
                converged = true;
                break;
            }
        }
    }
    (
        x,
        LmReport {
            iterations,
            initial_cost,
            final_cost: current,
            converged,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_rosenbrock_as_least_squares() {
        // r = (10 (y - x²), 1 - x); minimum at (1, 1).
        let lin = |p: &DVector<f64>| {
            let (x, y) = (p[0], p[1]);
            let r = DVector::from_vec(vec![10.0 * (y - x * x), 1.0 - x]);
            let j = DMatrix::from_row_slice(2, 2, &[-20.0 * x, 10.0, -1.0, 0.0]);
            Linearization {
                jtj: j.transpose() * &j,
                jtr: j.transpose() * &r,
                cost: 0.5 * r.norm_squared(),
            }
        };
        let cost = |p: &DVector<f64>| lin(p).cost;
        let apply = |p: &DVector<f64>, d: &DVector<f64>| p + d;
        let (x, rep) = minimize(
            DVector::from_vec(vec![-1.2, 1.0]),
            &lin,
            &cost,
            &apply,
            &LmOptions::default(),
            &mut |_, _| {},
        );
        assert!(
            (x[0] - 1.0).abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6,
            "{x}"
        );
        assert!(rep.final_cost < 1e-12 && rep.converged);
    }
}
