//! What `armcal experiments` runs: the seeds, the main cell and the sweeps
//! ([`ExperimentOptions`], recorded in `results.json`), and the solver configurations
//! the runner is given beside them ([`MethodConfig`]).

use super::cell::CellOptions;
use super::paper;
use crate::calib::{Method, SolveOptions};
use crate::sim::{DepthModel, WorldOptions};
use serde::Serialize;

/// The methods solved on the main cell, in the order they are run.
pub const MAIN_METHODS: [Method; 7] = [
    Method::HandEye,
    Method::Ba,
    Method::PaperSmall,
    Method::PaperMedium,
    Method::PaperFull,
    Method::Rgbd,
    Method::Tracker,
];

/// The methods whose solve time is swept against the number of images.
pub const TIMING_METHODS: [Method; 2] = [Method::Ba, Method::PaperFull];

/// One solver configuration: a method and its options under a name, the key of its
/// results (a variant of a method, such as another loss, gets its own name).
#[derive(Debug, Clone)]
pub struct MethodConfig {
    /// Key of the results (`ba`, `paper-full`, or a variant's own name).
    pub name: String,
    /// The method.
    pub method: Method,
    /// Its options.
    pub solve: SolveOptions,
}

impl MethodConfig {
    /// `method` under its contract name with the default options.
    pub fn standard(method: Method) -> Self {
        Self {
            name: method.name().to_string(),
            method,
            solve: SolveOptions::default(),
        }
    }
}

/// The solver configurations of a run: what is solved where. A variant of a method is
/// one more entry of `main` (and a row of the report's tables).
#[derive(Debug, Clone)]
pub struct Methods {
    /// Solved on the main cell for every seed, in this order.
    pub main: Vec<MethodConfig>,
    /// The configuration of `main` (by name) whose covariance honesty is measured:
    /// observed against covariance-predicted point-in-camera error.
    pub honesty: Option<String>,
    /// Solved at every point of the sensitivity sweeps.
    pub sweep: MethodConfig,
    /// Timed against the number of training images, one solve at a time.
    pub timing: Vec<MethodConfig>,
}

impl Default for Methods {
    /// [`MAIN_METHODS`] on the main cell with the honesty of `ba`, `ba` in the sweeps,
    /// [`TIMING_METHODS`] timed; every one with the default options.
    fn default() -> Self {
        Self {
            main: MAIN_METHODS
                .into_iter()
                .map(MethodConfig::standard)
                .collect(),
            honesty: Some(Method::Ba.name().to_string()),
            sweep: MethodConfig::standard(Method::Ba),
            timing: TIMING_METHODS
                .into_iter()
                .map(MethodConfig::standard)
                .collect(),
        }
    }
}

/// Values of the sensitivity sweeps (each varies one thing from the main cell; every
/// sweep solves with [`Methods::sweep`]).
#[derive(Debug, Clone, Serialize)]
pub struct SweepOptions {
    /// Corner noise σ, px.
    pub noise_px: Vec<f64>,
    /// Factor on the true kinematic error's sigmas (length, twist, zero).
    pub kinematic_scale: Vec<f64>,
    /// Number of board placements.
    pub placements: Vec<usize>,
    /// Training poses per placement.
    pub poses: Vec<usize>,
}

impl SweepOptions {
    /// The default sweeps.
    pub fn full() -> Self {
        Self {
            noise_px: vec![0.1, 0.2, 0.3, 0.5, 0.7, 1.0],
            kinematic_scale: vec![0.5, 1.0, 2.0, 3.0, 4.0],
            placements: vec![1, 2, 3, 4, 6, 8],
            poses: vec![3, 5, 7, 10, 15],
        }
    }
    /// Coarse sweeps for `--quick`.
    pub fn coarse() -> Self {
        Self {
            noise_px: vec![0.1, 1.0],
            kinematic_scale: vec![0.5, 4.0],
            placements: vec![1, 6],
            poses: vec![3, 15],
        }
    }
}

/// What to run.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentOptions {
    /// Number of seeds (each a different simulated cell and session).
    pub seeds: usize,
    /// The first seed; seeds are `first_seed..first_seed + seeds`.
    pub first_seed: u64,
    /// Board placements of the main cell.
    pub placements: usize,
    /// Training poses per placement.
    pub poses: usize,
    /// Test poses per placement.
    pub test_poses: usize,
    /// Corner noise σ of the main cell, px.
    pub noise_px: f64,
    /// Laser-tracker measurements for the `tracker` method (the paper:
    /// [`paper::TRACKER_POSES`]).
    pub tracker_poses: usize,
    /// Seeds used by each sweep point (at most `seeds`).
    pub sweep_seeds: usize,
    /// Test poses per placement in the sweeps.
    pub sweep_test_poses: usize,
    /// The sweeps.
    pub sweeps: SweepOptions,
    /// Whether this is the `--quick` configuration (recorded in the report).
    pub quick: bool,
    /// Simulated worlds for the planner's observability-vs-random curve (0 = skip).
    pub planner_trials: usize,
    /// Training poses per placement of the solve-time sweep: [`Methods::timing`] on the
    /// main cell's placements, first seed, one solve at a time (empty = skip).
    pub timing_poses: Vec<usize>,
}

impl Default for ExperimentOptions {
    /// The paper-like cell, 5 seeds, full sweeps.
    fn default() -> Self {
        Self {
            seeds: 5,
            first_seed: 1,
            placements: 6,
            poses: 7,
            test_poses: 10,
            noise_px: 0.2,
            tracker_poses: paper::TRACKER_POSES,
            sweep_seeds: 5,
            sweep_test_poses: 5,
            sweeps: SweepOptions::full(),
            quick: false,
            planner_trials: 10,
            timing_poses: vec![2, 3, 5, 7, 10, 15],
        }
    }
}

/// Options out of range.
#[derive(Debug, thiserror::Error)]
#[error("invalid experiment options: {0}")]
pub struct OptionsError(pub String);

impl ExperimentOptions {
    /// The `--quick` configuration: 1 seed, coarse sweeps.
    pub fn quick() -> Self {
        Self {
            seeds: 1,
            sweep_seeds: 1,
            sweep_test_poses: 4,
            sweeps: SweepOptions::coarse(),
            quick: true,
            planner_trials: 2,
            timing_poses: vec![2, 4, 7],
            ..Self::default()
        }
    }

    /// The seeds of the main cell.
    pub fn seed_list(&self) -> Vec<u64> {
        (0..self.seeds as u64)
            .map(|k| self.first_seed + k)
            .collect()
    }

    /// The main cell: the default simulated world (Panda, D435-like camera, 7x5 board)
    /// with these options' placements, session and noise, depth images of the D435
    /// model and the tracker measurements.
    pub fn main_cell(&self) -> CellOptions {
        CellOptions {
            world: WorldOptions {
                placements: self.placements,
                ..WorldOptions::default()
            },
            poses: self.poses,
            test_poses: self.test_poses,
            noise_px: self.noise_px,
            tracker_poses: self.tracker_poses,
            depth: Some(DepthModel::default()),
        }
    }

    /// Checks the ranges the runner relies on, [`validate_cell`] of [`Self::main_cell`]
    /// included.
    pub fn validate(&self) -> Result<(), OptionsError> {
        let bad = |m: String| Err(OptionsError(m));
        if self.seeds == 0 {
            return bad("seeds must be at least 1".into());
        }
        validate_cell(&self.main_cell())?;
        if self
            .sweeps
            .noise_px
            .iter()
            .any(|n| !(n.is_finite() && *n >= 0.0))
        {
            return bad("corner noise must be a non-negative number of pixels".into());
        }
        if self
            .sweeps
            .kinematic_scale
            .iter()
            .any(|s| !(s.is_finite() && *s >= 0.0))
        {
            return bad("kinematic error scales must be non-negative".into());
        }
        if self.sweeps.placements.contains(&0) || self.sweeps.poses.iter().any(|&p| p < 2) {
            return bad("sweeps need at least 1 placement and 2 poses per placement".into());
        }
        if self.sweep_test_poses < 2 {
            return bad("sweeps need at least 2 test poses per placement".into());
        }
        if self.timing_poses.iter().any(|&p| p < 2) {
            return bad("the solve-time sweep needs at least 2 poses per placement".into());
        }
        Ok(())
    }
}

/// Checks the ranges the runner relies on in the cell it is given: at least one
/// placement, two training and two test poses per placement, a non-negative corner
/// noise.
pub fn validate_cell(cell: &CellOptions) -> Result<(), OptionsError> {
    let placements = cell.world.placements;
    if placements == 0 || cell.poses < 2 || cell.test_poses < 2 {
        return Err(OptionsError(format!(
            "the main cell needs at least 1 placement, 2 training and 2 test poses per placement, got {placements} placements, {} poses, {} test poses",
            cell.poses, cell.test_poses
        )));
    }
    if !(cell.noise_px.is_finite() && cell.noise_px >= 0.0) {
        return Err(OptionsError(
            "corner noise must be a non-negative number of pixels".into(),
        ));
    }
    Ok(())
}
