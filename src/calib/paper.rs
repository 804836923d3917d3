//! The paper's pairwise objective (eq. 9) and its Small/Medium/Full presets.

use super::problem::Problem;
use super::solve::{Method, Solution, SolveError, SolveOptions};

/// Solves with the paper's method.
pub fn solve_paper(
    _problem: Problem,
    method: Method,
    _opts: &SolveOptions,
    _progress: &mut dyn FnMut(usize, f64),
) -> Result<Solution, SolveError> {
    Err(SolveError::Unsupported(format!(
        "method '{}' is not available in this build",
        method.name()
    )))
}
