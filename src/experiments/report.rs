//! `armcal experiments`: the paper's tables (and sensitivity sweeps) reproduced on a
//! simulated cell, with the paper's numbers beside ours, written as `report.md`,
//! `report.html` (self-contained: its figures are PNG data URIs), `results.json` and
//! the figures as `plots/*.png` ([`super::figures`]).
//!
//! The cell is paper-like (Panda, D435-like camera, 7x5 board, 6 placements x 7
//! training poses, about 10 test poses per placement, 0.2 px corner noise) and is
//! simulated at the corner level ([`super::corner_problem`]): no rendering, so a seed
//! takes seconds. Two inputs the corner-level simulation does not make are added here:
//!
//! - **Depth** for the RGB-D method (Table 2): each training image gets a small 16-bit
//!   depth image (millimetres, aligned to the colour image, cropped to the corners'
//!   bounding box; pixels outside it are absent) that holds, at each corner's rounded
//!   pixel and its 8 neighbours, the true depth of the board plane along that pixel's
//!   ray plus independent noise of the D435 model's RMS σ(z) = z²·0.08/(640·0.05) and a
//!   per-image common offset of the same RMS at the board's depth
//!   ([`crate::sim::DepthModel`], as [`crate::sim::render_depth`] does for whole images).
//! - **Laser-tracker measurements** for Table 3: a marker at a random point on the
//!   flange measured in a random tracker frame 2 m from the base, at random joint
//!   configurations above the table, through the true kinematics, with noise
//!   σ = ½(15 µm + 6 µm/m · distance) per axis (the AT960's ±(15 µm + 6 µm/m) as 2σ).
//!
//! Every method solves the same simulated session per seed. The paper's metric
//! ([`crate::calib::paper_metric`]) is computed on the test captures; so are the true
//! errors only simulation can give ([`crate::calib::truth_metrics`]: point-in-camera
//! error over all ordered test pairs and over pairs at the same placement). Solve times
//! are wall-clock of initialisation + solve; the main cell's solves run one at a time
//! (the paper-style solver itself uses every core), the `ba` sweeps run in parallel.
//! A solve-time sweep times `ba` and `paper-full`, one solve at a time, on sessions of
//! the main cell's placements with more and more poses per placement.
//!
//! A failed solve is recorded with its error and shown as such, never dropped.

use crate::calib::{
    Method, PaperMetricDetail, Problem, Solution, SolveOptions, Stats, TrackerMeasurement,
    paper_metric, paper_metric_detail, solve, truth_metrics,
};
use crate::dataset::Split;
use crate::experiments::figures::{Figure, FigureSection, write_figures};
use crate::experiments::plots::PlotError;
use crate::experiments::{corner_problem, honesty, solved_model, true_model, validation_moves};
use crate::sim::{DepthModel, World, WorldError, WorldOptions};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// One row of the paper's results (its Tables 1-4).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PaperRow {
    /// The paper's table number.
    pub table: u8,
    /// The case as the paper names it.
    pub case: &'static str,
    /// 2D error, px: mean and standard deviation.
    pub err2d_px: (f64, f64),
    /// 3D error, mm: mean and standard deviation.
    pub err3d_mm: (f64, f64),
    /// 2D RMSE, px.
    pub rmse2d_px: f64,
    /// 3D RMSE, mm.
    pub rmse3d_mm: f64,
    /// Solve time as the paper reports it, where it does.
    pub time: Option<&'static str>,
}

/// The paper's hand-eye-only row (Table 1).
pub const PAPER_HAND_EYE: PaperRow = PaperRow {
    table: 1,
    case: "hand-eye only (nominal kinematics)",
    err2d_px: (9.15, 4.51),
    err3d_mm: (7.39, 3.18),
    rmse2d_px: 10.20,
    rmse3d_mm: 8.05,
    time: None,
};
/// The paper's proposed method, Full preset (Tables 1 and 4).
pub const PAPER_FULL: PaperRow = PaperRow {
    table: 1,
    case: "hand-eye + arm (proposed, Full)",
    err2d_px: (0.76, 0.46),
    err3d_mm: (0.64, 0.38),
    rmse2d_px: 0.89,
    rmse3d_mm: 0.73,
    time: Some("~10 h"),
};
/// The paper's RGB-D row (Table 2).
pub const PAPER_RGBD: PaperRow = PaperRow {
    table: 2,
    case: "RGB-D (depth for 3D corners, intrinsics fixed)",
    err2d_px: (1.10, 0.76),
    err3d_mm: (1.37, 1.03),
    rmse2d_px: 1.34,
    rmse3d_mm: 1.71,
    time: None,
};
/// The paper's laser-tracker row (Table 3).
pub const PAPER_TRACKER: PaperRow = PaperRow {
    table: 3,
    case: "laser tracker (60 poses) then hand-eye",
    err2d_px: (1.81, 1.02),
    err3d_mm: (1.81, 1.05),
    rmse2d_px: 2.08,
    rmse3d_mm: 2.09,
    time: None,
};
/// The paper's Small preset (Table 4).
pub const PAPER_SMALL: PaperRow = PaperRow {
    table: 4,
    case: "Small (29 params)",
    err2d_px: (1.30, 0.81),
    err3d_mm: (1.35, 0.73),
    rmse2d_px: 1.54,
    rmse3d_mm: 1.65,
    time: Some("~3 min"),
};
/// The paper's Medium preset (Table 4).
pub const PAPER_MEDIUM: PaperRow = PaperRow {
    table: 4,
    case: "Medium (38 params)",
    err2d_px: (1.07, 0.79),
    err3d_mm: (1.32, 0.73),
    rmse2d_px: 1.40,
    rmse3d_mm: 1.51,
    time: Some("~30 min"),
};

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

/// Values of the sensitivity sweeps (each varies one thing from the main cell; every
/// sweep solves with `ba`).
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
    /// Laser-tracker measurements for the `tracker` method (the paper: 60).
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
    /// Training poses per placement of the solve-time sweep: [`TIMING_METHODS`] on the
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
            tracker_poses: 60,
            sweep_seeds: 5,
            sweep_test_poses: 5,
            sweeps: SweepOptions::full(),
            quick: false,
            planner_trials: 10,
            timing_poses: vec![2, 3, 5, 7, 10, 15],
        }
    }
}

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

    fn seed_list(&self) -> Vec<u64> {
        (0..self.seeds as u64)
            .map(|k| self.first_seed + k)
            .collect()
    }

    fn validate(&self) -> Result<(), ExperimentError> {
        let bad = |m: String| Err(ExperimentError::Options(m));
        if self.seeds == 0 {
            return bad("seeds must be at least 1".into());
        }
        if self.placements == 0 || self.poses < 2 || self.test_poses < 2 {
            return bad(format!(
                "the main cell needs at least 1 placement, 2 training and 2 test poses per placement, got {} placements, {} poses, {} test poses",
                self.placements, self.poses, self.test_poses
            ));
        }
        if !(self.noise_px.is_finite() && self.noise_px >= 0.0)
            || self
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

/// Why the experiments or the report failed.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Options out of range.
    #[error("invalid experiment options: {0}")]
    Options(String),
    /// The planner's curve could not be computed.
    #[error("planner curve: {0}")]
    Planner(String),
    /// The main cell could not be simulated for a seed.
    #[error("seed {seed}: simulating the cell failed: {source}")]
    Simulate {
        /// The seed.
        seed: u64,
        /// The cause.
        #[source]
        source: WorldError,
    },
    /// A report file could not be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `results.json` could not be serialised.
    #[error("serialising results.json: {0}")]
    Json(#[from] serde_json::Error),
    /// A chart could not be drawn or written.
    #[error("plot: {0}")]
    Plot(#[from] PlotError),
}

/// The numbers of one solve on one seed.
#[derive(Debug, Clone, Serialize)]
pub struct RunMetrics {
    /// The paper's 2D error on the test split, px.
    pub err2d_px: Stats,
    /// The paper's 3D error on the test split, mm.
    pub err3d_mm: Stats,
    /// True point-in-camera error over all ordered test pairs, mm.
    pub point_in_camera_mm: Stats,
    /// The same over pairs at the same placement, mm.
    pub point_in_camera_same_placement_mm: Stats,
    /// Final training RMS reprojection error, px.
    pub train_rms_px: f64,
    /// Wall-clock of initialisation + solve, ms.
    pub time_ms: f64,
    /// Training captures used.
    pub train_captures: usize,
    /// Parameters fixed as unidentifiable.
    pub unidentifiable: usize,
    /// The 5 cm approach validation move at every placement with this calibration
    /// (main cell only; not run in the sweeps).
    pub validation: Option<ValidationMetrics>,
}

/// The approach validation move (paper Fig. 7) with one calibration on one seed: true
/// distances of the tool centre from the board's normal line and from the target.
#[derive(Debug, Clone, Serialize)]
pub struct ValidationMetrics {
    /// Distance from the normal line over the moves made, mm.
    pub from_normal_mm: Stats,
    /// Distance from the target point over the moves made, mm.
    pub from_target_mm: Stats,
    /// Moves that could not be made, and why (`placement N: reason`).
    pub failed: Vec<String>,
}

impl ValidationMetrics {
    fn of(samples: &[crate::experiments::ValidationSample]) -> Self {
        let done: Vec<_> = samples.iter().filter_map(|s| s.truth).collect();
        Self {
            from_normal_mm: Stats::of(&done.iter().map(|t| t.from_normal_mm).collect::<Vec<_>>()),
            from_target_mm: Stats::of(&done.iter().map(|t| t.from_target_mm).collect::<Vec<_>>()),
            failed: samples
                .iter()
                .filter_map(|s| {
                    s.error
                        .as_ref()
                        .map(|e| format!("placement {}: {e}", s.placement))
                })
                .collect(),
        }
    }
}

/// One solve on one seed: its numbers, or why it failed.
#[derive(Debug, Clone, Serialize)]
pub struct RunRecord {
    /// The seed.
    pub seed: u64,
    /// The numbers, if the solve succeeded.
    pub metrics: Option<RunMetrics>,
    /// The error, if it failed.
    pub error: Option<String>,
}

/// Mean (and spread) over seeds of one method's runs on the main cell.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Aggregate {
    /// Successful runs.
    pub ok: usize,
    /// Failed runs.
    pub failed: usize,
    /// Mean over seeds of the per-seed mean 2D error, px.
    pub err2d_mean: f64,
    /// Mean over seeds of the per-seed standard deviation of the 2D error, px.
    pub err2d_std: f64,
    /// RMS over seeds of the per-seed 2D RMSE, px.
    pub err2d_rmse: f64,
    /// Standard deviation over seeds of the per-seed mean 2D error, px.
    pub err2d_seed_std: f64,
    /// As `err2d_mean`, 3D, mm.
    pub err3d_mean: f64,
    /// As `err2d_std`, 3D, mm.
    pub err3d_std: f64,
    /// As `err2d_rmse`, 3D, mm.
    pub err3d_rmse: f64,
    /// As `err2d_seed_std`, 3D, mm.
    pub err3d_seed_std: f64,
    /// Mean over seeds of the mean point-in-camera error (all pairs), mm.
    pub pic_mean: f64,
    /// Largest point-in-camera error over all seeds (all pairs), mm.
    pub pic_max: f64,
    /// Standard deviation over seeds of the mean point-in-camera error, mm.
    pub pic_seed_std: f64,
    /// Mean over seeds of the mean same-placement point-in-camera error, mm.
    pub pic_same_mean: f64,
    /// Largest same-placement point-in-camera error over all seeds, mm.
    pub pic_same_max: f64,
    /// Mean wall-clock time per solve, ms.
    pub time_ms_mean: f64,
    /// Longest wall-clock time of a solve, ms.
    pub time_ms_max: f64,
    /// Validation move: mean over seeds of the mean distance from the normal line, mm.
    pub validation_normal_mean: f64,
    /// Validation move: largest distance from the normal line over all seeds, mm.
    pub validation_normal_max: f64,
    /// Validation move: mean over seeds of the mean distance from the target, mm.
    pub validation_target_mean: f64,
    /// Validation moves made over all seeds.
    pub validation_moves: usize,
    /// Validation moves that could not be made over all seeds.
    pub validation_failed: usize,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let s = Stats::of(v);
    (s.mean, s.std)
}

impl Aggregate {
    fn of(runs: &[RunRecord]) -> Self {
        let ok: Vec<&RunMetrics> = runs.iter().filter_map(|r| r.metrics.as_ref()).collect();
        let mut a = Self {
            ok: ok.len(),
            failed: runs.len() - ok.len(),
            ..Self::default()
        };
        if ok.is_empty() {
            return a;
        }
        let col =
            |f: &dyn Fn(&RunMetrics) -> f64| -> Vec<f64> { ok.iter().map(|m| f(m)).collect() };
        let rms = |v: Vec<f64>| Stats::of(&v).rmse;
        let max = |v: Vec<f64>| v.into_iter().fold(0.0, f64::max);
        (a.err2d_mean, a.err2d_seed_std) = mean_std(&col(&|m| m.err2d_px.mean));
        a.err2d_std = mean_std(&col(&|m| m.err2d_px.std)).0;
        a.err2d_rmse = rms(col(&|m| m.err2d_px.rmse));
        (a.err3d_mean, a.err3d_seed_std) = mean_std(&col(&|m| m.err3d_mm.mean));
        a.err3d_std = mean_std(&col(&|m| m.err3d_mm.std)).0;
        a.err3d_rmse = rms(col(&|m| m.err3d_mm.rmse));
        (a.pic_mean, a.pic_seed_std) = mean_std(&col(&|m| m.point_in_camera_mm.mean));
        a.pic_max = max(col(&|m| m.point_in_camera_mm.max));
        a.pic_same_mean = mean_std(&col(&|m| m.point_in_camera_same_placement_mm.mean)).0;
        a.pic_same_max = max(col(&|m| m.point_in_camera_same_placement_mm.max));
        a.time_ms_mean = mean_std(&col(&|m| m.time_ms)).0;
        a.time_ms_max = max(col(&|m| m.time_ms));
        let vals: Vec<&ValidationMetrics> =
            ok.iter().filter_map(|m| m.validation.as_ref()).collect();
        let moved: Vec<&&ValidationMetrics> =
            vals.iter().filter(|v| v.from_normal_mm.count > 0).collect();
        let vcol = |f: &dyn Fn(&ValidationMetrics) -> f64| -> Vec<f64> {
            moved.iter().map(|v| f(v)).collect()
        };
        a.validation_normal_mean = mean_std(&vcol(&|v| v.from_normal_mm.mean)).0;
        a.validation_normal_max = max(vcol(&|v| v.from_normal_mm.max));
        a.validation_target_mean = mean_std(&vcol(&|v| v.from_target_mm.mean)).0;
        a.validation_moves = vals.iter().map(|v| v.from_normal_mm.count).sum();
        a.validation_failed = vals.iter().map(|v| v.failed.len()).sum();
        a
    }
}

/// One method's runs on the main cell.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// Contract name (`ba`, `paper-full`, ...).
    pub method: &'static str,
    /// One record per seed.
    pub runs: Vec<RunRecord>,
    /// Over the seeds.
    pub aggregate: Aggregate,
}

/// A row of one of the report's tables.
#[derive(Debug, Clone, Serialize)]
pub struct TableRow {
    /// What the row is.
    pub label: String,
    /// The method whose numbers it shows.
    pub method: &'static str,
    /// The paper's numbers for the same case, where the paper has them.
    pub paper: Option<PaperRow>,
}

/// One of the paper's tables, reproduced.
#[derive(Debug, Clone, Serialize)]
pub struct TableSpec {
    /// Heading (also the markdown heading).
    pub title: String,
    /// Rows.
    pub rows: Vec<TableRow>,
    /// Whether to show solve times.
    pub show_time: bool,
}

/// One point of a sweep: the true point-in-camera error of `ba` over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    /// The swept value.
    pub x: f64,
    /// Per-seed mean point-in-camera error (all test pairs), mm; failed seeds absent.
    pub pic_mean_mm: Vec<f64>,
    /// Per-seed largest point-in-camera error, mm.
    pub pic_max_mm: Vec<f64>,
    /// Per-seed parameters fixed as unidentifiable.
    pub unidentifiable: Vec<usize>,
    /// Mean over the successful seeds, mm.
    pub mean_mm: Option<f64>,
    /// Standard deviation over the successful seeds, mm.
    pub std_mm: Option<f64>,
    /// Errors of failed seeds (`seed N: message`).
    pub failures: Vec<String>,
}

/// A sensitivity sweep.
#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    /// Short name (`noise`, `kinematic_error`, `placements`, `poses`).
    pub name: &'static str,
    /// Heading.
    pub title: &'static str,
    /// Axis label of the swept value.
    pub x_label: &'static str,
    /// Points in sweep order.
    pub points: Vec<SweepPoint>,
}

/// Covariance honesty of `ba` over the seeds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct HonestyResult {
    /// Per seed: (seed, observed RMS point-in-camera error mm, predicted RMS mm).
    pub per_seed: Vec<(u64, f64, f64)>,
    /// Observed RMS over all seeds / predicted RMS over all seeds.
    pub ratio_of_rms: Option<f64>,
    /// Mean of the per-seed ratios.
    pub mean_ratio: Option<f64>,
}

/// The methods whose solve time is swept against the number of images.
pub const TIMING_METHODS: [Method; 2] = [Method::Ba, Method::PaperFull];

/// The methods whose per-capture errors and lifted corners are kept for the figures.
pub const FIGURE_METHODS: [&str; 3] = ["hand-eye", "paper-full", "ba"];

/// One solve of the solve-time sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SolveTimePoint {
    /// Contract name of the method.
    pub method: &'static str,
    /// Training poses per placement.
    pub poses_per_placement: usize,
    /// Training images given to the solver.
    pub images: usize,
    /// Wall-clock of initialisation + solve, ms; `None` if it failed.
    pub time_ms: Option<f64>,
    /// Why it failed.
    pub error: Option<String>,
}

/// One method's solve on the first seed, capture by capture (for the figures).
#[derive(Debug, Clone)]
pub struct MethodDetail {
    /// Contract name of the method.
    pub method: &'static str,
    /// The paper's metric with its per-capture errors and lifted corners.
    pub detail: PaperMetricDetail,
}

/// What the figures need beyond the aggregates (not written to `results.json`: tens of
/// thousands of per-corner values).
#[derive(Debug, Clone, Default)]
pub struct FigureData {
    /// The seed the per-capture data are of (the first seed).
    pub seed: Option<u64>,
    /// Per method of [`FIGURE_METHODS`] whose solve succeeded on that seed.
    pub methods: Vec<MethodDetail>,
}

impl FigureData {
    /// A method's detail by contract name.
    pub fn method(&self, name: &str) -> Option<&PaperMetricDetail> {
        self.methods
            .iter()
            .find(|m| m.method == name)
            .map(|m| &m.detail)
    }
}

/// Everything `armcal experiments` measured.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentResults {
    /// armcal version.
    pub armcal_version: &'static str,
    /// What was run.
    pub options: ExperimentOptions,
    /// Seeds of the main cell.
    pub seeds: Vec<u64>,
    /// Worker threads available.
    pub threads: usize,
    /// Wall-clock of the whole run, s.
    pub elapsed_s: f64,
    /// Per method, in [`MAIN_METHODS`] order.
    pub methods: Vec<MethodResult>,
    /// The four tables.
    pub tables: Vec<TableSpec>,
    /// The sweeps.
    pub sweeps: Vec<Sweep>,
    /// Solve time against the number of training images.
    pub solve_times: Vec<SolveTimePoint>,
    /// Per-capture data for the figures.
    #[serde(skip)]
    pub figures: FigureData,
    /// Covariance honesty.
    pub honesty: HonestyResult,
    /// The planner's curve: true point-in-camera error against the number of poses for
    /// random and observability-driven selection (issue: pose planner).
    pub planner_curve: Option<crate::planner::experiment::Curve>,
    /// Things the report does not measure yet.
    pub not_yet: Vec<String>,
    /// The honest reading, one paragraph per item.
    pub reading: Vec<String>,
}

impl ExperimentResults {
    /// A method's result by contract name.
    pub fn method(&self, name: &str) -> Option<&MethodResult> {
        self.methods.iter().find(|m| m.method == name)
    }
}

/// Adds a synthetic depth image to every training observation (see the module docs).
fn add_depth(world: &World, problem: &mut Problem, rng: &mut ChaCha8Rng) -> Result<(), WorldError> {
    let model = DepthModel::default();
    for o in problem
        .observations
        .iter_mut()
        .filter(|o| o.split == Split::Train)
    {
        let Some(q) = o.joints.as_ref() else { continue };
        let t_cam_board = world.t_base_cam(q)?.inverse() * world.boards[o.placement];
        let normal = t_cam_board.rotation * Vector3::z();
        let plane_d = normal.dot(&t_cam_board.translation.vector);
        let z_board = t_cam_board.translation.vector.z.max(0.0);
        let bias = Normal::new(0.0, model.sigma(z_board))
            .map(|d| d.sample(rng))
            .unwrap_or(0.0);
        let pixels: Vec<(i64, i64)> = o
            .corners
            .iter()
            .map(|c| (c[0].round() as i64, c[1].round() as i64))
            .collect();
        let (w, h) = pixels
            .iter()
            .fold((1i64, 1i64), |(w, h), &(x, y)| (w.max(x + 2), h.max(y + 2)));
        let (w, h) = (
            w.clamp(1, world.image.width as i64) as u32,
            h.clamp(1, world.image.height as i64) as u32,
        );
        let mut img = crate::calib::DepthImage::new(w, h);
        for &(x, y) in &pixels {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (px, py) = (x + dx, y + dy);
                    if px < 0 || py < 0 || px >= w as i64 || py >= h as i64 {
                        continue;
                    }
                    let Ok(n) = world.intrinsics.undistort_point(px as f64, py as f64) else {
                        continue;
                    };
                    let denom = normal.dot(&Vector3::new(n.x, n.y, 1.0));
                    if denom.abs() < 1e-12 {
                        continue;
                    }
                    let z = plane_d / denom;
                    let noisy = z
                        + bias
                        + Normal::new(0.0, model.sigma(z))
                            .map(|d| d.sample(rng))
                            .unwrap_or(0.0);
                    img.put_pixel(
                        px as u32,
                        py as u32,
                        image::Luma([(noisy * 1e3).round().clamp(1.0, 65535.0) as u16]),
                    );
                }
            }
        }
        o.depth = Some(Arc::new(img));
    }
    Ok(())
}

/// Simulated laser-tracker measurements of the world's true kinematics (see
/// [`World::simulate_tracker`]).
fn simulate_tracker(
    world: &World,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<TrackerMeasurement>, WorldError> {
    Ok(world
        .simulate_tracker(count, rng)?
        .measurements
        .into_iter()
        .map(|(joints, position)| TrackerMeasurement { joints, position })
        .collect())
}

/// The main cell of one seed, with depth and tracker measurements.
fn main_cell(opts: &ExperimentOptions, seed: u64) -> Result<(World, Problem), ExperimentError> {
    let err = |source| ExperimentError::Simulate { seed, source };
    let world_opts = WorldOptions {
        placements: opts.placements,
        ..WorldOptions::default()
    };
    let (world, mut problem) = corner_problem(
        &world_opts,
        seed,
        opts.poses,
        opts.test_poses,
        opts.noise_px,
    )
    .map_err(err)?;
    // A separate stream, so depth and tracker do not change the session itself.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_d397_7a3c_11e5);
    add_depth(&world, &mut problem, &mut rng).map_err(err)?;
    if opts.tracker_poses > 0 {
        problem.tracker = simulate_tracker(&world, opts.tracker_poses, &mut rng).map_err(err)?;
    }
    Ok((world, problem))
}

/// `validate`: `(seed, corner noise px)` to also run the validation moves.
fn metrics(
    world: &World,
    sol: &Solution,
    time_ms: f64,
    validate: Option<(u64, f64)>,
) -> RunMetrics {
    let model = solved_model(sol);
    let validation = validate.map(|(seed, noise_px)| {
        ValidationMetrics::of(&validation_moves(
            world,
            &model,
            seed,
            noise_px,
            VALIDATION_STANDOFF_M,
        ))
    });
    let pm = paper_metric(&sol.problem, &model);
    let tm = truth_metrics(&sol.problem, &model, &true_model(world));
    RunMetrics {
        err2d_px: pm.err2d_px,
        err3d_mm: pm.err3d_mm,
        point_in_camera_mm: tm.point_in_camera_mm,
        point_in_camera_same_placement_mm: tm.point_in_camera_same_placement_mm,
        train_rms_px: sol.rms_px.1,
        time_ms,
        train_captures: sol.problem.train().len(),
        unidentifiable: sol.unidentifiable.len(),
        validation,
    }
}

/// The paper's approach standoff, metres.
pub const VALIDATION_STANDOFF_M: f64 = 0.05;

fn solve_timed(problem: Problem, method: Method) -> (Result<Solution, String>, f64) {
    let t = Instant::now();
    let r =
        solve(problem, method, &SolveOptions::default(), &mut |_, _| {}).map_err(|e| e.to_string());
    (r, t.elapsed().as_secs_f64() * 1e3)
}

/// Runs `jobs` on the rayon pool, calling `progress` on this thread as each finishes
/// (`progress` need not be `Sync`).
fn par_with_progress<J, R>(
    jobs: Vec<J>,
    work: impl Fn(J) -> (R, String) + Sync + Send,
    progress: &dyn Fn(&str),
) -> Vec<R>
where
    J: Send,
    R: Send,
{
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::scope(|s| {
        let work = &work;
        let handle = s.spawn(move || {
            jobs.into_par_iter()
                .map_with(tx, |tx, j| {
                    let (r, msg) = work(j);
                    let _ = tx.send(msg);
                    r
                })
                .collect::<Vec<R>>()
        });
        for msg in rx {
            progress(&msg);
        }
        match handle.join() {
            Ok(v) => v,
            Err(p) => std::panic::resume_unwind(p),
        }
    })
}

fn tables() -> Vec<TableSpec> {
    let row = |label: &str, method: &'static str, paper: Option<PaperRow>| TableRow {
        label: label.into(),
        method,
        paper,
    };
    vec![
        TableSpec {
            title: "Table 1: hand-eye only vs whole calibration".into(),
            rows: vec![
                row(
                    "hand-eye only (nominal kinematics)",
                    "hand-eye",
                    Some(PAPER_HAND_EYE),
                ),
                row(
                    "hand-eye + arm (paper's method, Full)",
                    "paper-full",
                    Some(PAPER_FULL),
                ),
                row("hand-eye + arm (armcal ba)", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 2: RGB-D vs RGB".into(),
            rows: vec![
                row(
                    "RGB-D (depth for 3D corners, intrinsics fixed)",
                    "rgbd",
                    Some(PAPER_RGBD),
                ),
                row("RGB (paper's method, Full)", "paper-full", Some(PAPER_FULL)),
                row("RGB (armcal ba)", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 3: laser tracker + hand-eye vs the proposed method".into(),
            rows: vec![
                row(
                    "laser tracker (60 poses) then hand-eye",
                    "tracker",
                    Some(PAPER_TRACKER),
                ),
                row(
                    "proposed (paper's method, Full)",
                    "paper-full",
                    Some(PAPER_FULL),
                ),
                row("armcal ba", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 4: Small / Medium / Full presets and solve times".into(),
            rows: vec![
                row("Small (29 params)", "paper-small", Some(PAPER_SMALL)),
                row("Medium (38 params)", "paper-medium", Some(PAPER_MEDIUM)),
                row("Full (38 + 6 per image)", "paper-full", Some(PAPER_FULL)),
                row(
                    "armcal ba (kinematics, hand-eye, intrinsics, 6 per placement)",
                    "ba",
                    None,
                ),
            ],
            show_time: true,
        },
    ]
}

/// Which sweep a job belongs to.
#[derive(Debug, Clone, Copy)]
enum SweepKind {
    Noise,
    Kinematic,
    Placements,
    Poses,
}

fn sweep_job(
    opts: &ExperimentOptions,
    kind: SweepKind,
    x: f64,
    seed: u64,
) -> Result<RunMetrics, String> {
    let mut w = WorldOptions {
        placements: opts.placements,
        ..WorldOptions::default()
    };
    let (mut poses, mut noise) = (opts.poses, opts.noise_px);
    match kind {
        SweepKind::Noise => noise = x,
        SweepKind::Kinematic => {
            w.length_sigma *= x;
            w.twist_sigma *= x;
            w.zero_sigma *= x;
        }
        SweepKind::Placements => w.placements = x as usize,
        SweepKind::Poses => poses = x as usize,
    }
    let (world, problem) =
        corner_problem(&w, seed, poses, opts.sweep_test_poses, noise).map_err(|e| e.to_string())?;
    let (sol, ms) = solve_timed(problem, Method::Ba);
    let sol = sol?;
    Ok(metrics(&world, &sol, ms, None))
}

fn run_sweeps(opts: &ExperimentOptions, progress: &dyn Fn(&str)) -> Vec<Sweep> {
    let s = &opts.sweeps;
    let defs: Vec<(
        SweepKind,
        &'static str,
        &'static str,
        &'static str,
        Vec<f64>,
    )> = vec![
        (
            SweepKind::Noise,
            "noise",
            "Sweep: corner noise",
            "corner noise σ (px)",
            s.noise_px.clone(),
        ),
        (
            SweepKind::Kinematic,
            "kinematic_error",
            "Sweep: kinematic error magnitude",
            "× default length/twist/zero sigmas (0.7 mm, 0.07°, 0.1°)",
            s.kinematic_scale.clone(),
        ),
        (
            SweepKind::Placements,
            "placements",
            "Sweep: number of placements",
            "board placements",
            s.placements.iter().map(|&p| p as f64).collect(),
        ),
        (
            SweepKind::Poses,
            "poses",
            "Sweep: poses per placement",
            "training poses per placement",
            s.poses.iter().map(|&p| p as f64).collect(),
        ),
    ];
    let seeds: Vec<u64> = opts
        .seed_list()
        .into_iter()
        .take(opts.sweep_seeds.max(1))
        .collect();
    let mut jobs = Vec::new();
    for (d, def) in defs.iter().enumerate() {
        for (p, &x) in def.4.iter().enumerate() {
            for &seed in &seeds {
                jobs.push((d, p, x, seed));
            }
        }
    }
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results = par_with_progress(
        jobs,
        |(d, p, x, seed)| {
            let r = sweep_job(opts, defs[d].0, x, seed);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            let msg = match &r {
                Ok(m) => format!(
                    "sweep {n}/{total}: {} = {x} seed {seed}: ba point-in-camera {:.3} mm",
                    defs[d].1, m.point_in_camera_mm.mean
                ),
                Err(e) => format!(
                    "sweep {n}/{total}: {} = {x} seed {seed}: failed: {e}",
                    defs[d].1
                ),
            };
            ((d, p, seed, r), msg)
        },
        progress,
    );
    defs.iter()
        .enumerate()
        .map(|(d, def)| Sweep {
            name: def.1,
            title: def.2,
            x_label: def.3,
            points: def
                .4
                .iter()
                .enumerate()
                .map(|(p, &x)| {
                    let mut pt = SweepPoint {
                        x,
                        pic_mean_mm: vec![],
                        pic_max_mm: vec![],
                        unidentifiable: vec![],
                        mean_mm: None,
                        std_mm: None,
                        failures: vec![],
                    };
                    for (_, _, seed, r) in results.iter().filter(|r| r.0 == d && r.1 == p) {
                        match r {
                            Ok(m) => {
                                pt.pic_mean_mm.push(m.point_in_camera_mm.mean);
                                pt.pic_max_mm.push(m.point_in_camera_mm.max);
                                pt.unidentifiable.push(m.unidentifiable);
                            }
                            Err(e) => pt.failures.push(format!("seed {seed}: {e}")),
                        }
                    }
                    if !pt.pic_mean_mm.is_empty() {
                        let (m, sd) = mean_std(&pt.pic_mean_mm);
                        pt.mean_mm = Some(m);
                        pt.std_mm = Some(sd);
                    }
                    pt
                })
                .collect(),
        })
        .collect()
}

/// The solve-time sweep: for each of `opts.timing_poses`, a session of the main cell's
/// placements with that many training poses per placement (first seed), solved by each
/// of [`TIMING_METHODS`] one at a time.
fn run_solve_times(opts: &ExperimentOptions, progress: &dyn Fn(&str)) -> Vec<SolveTimePoint> {
    let world_opts = WorldOptions {
        placements: opts.placements,
        ..WorldOptions::default()
    };
    let mut out = Vec::new();
    for &poses in &opts.timing_poses {
        // Two test poses per placement: only the solve is timed.
        let cell = corner_problem(&world_opts, opts.first_seed, poses, 2, opts.noise_px);
        for method in TIMING_METHODS {
            let mut point = SolveTimePoint {
                method: method.name(),
                poses_per_placement: poses,
                images: opts.placements * poses,
                time_ms: None,
                error: None,
            };
            match &cell {
                Ok((_, problem)) => {
                    point.images = problem.train().len();
                    match solve_timed(problem.clone(), method) {
                        (Ok(_), ms) => point.time_ms = Some(ms),
                        (Err(e), _) => point.error = Some(e),
                    }
                }
                Err(e) => point.error = Some(format!("simulating the cell failed: {e}")),
            }
            progress(&match (&point.time_ms, &point.error) {
                (Some(ms), _) => format!(
                    "solve time: {:<10} {} images: {}",
                    point.method,
                    point.images,
                    fmt_time(*ms)
                ),
                (None, e) => format!(
                    "solve time: {:<10} {} images: failed: {}",
                    point.method,
                    point.images,
                    e.as_deref().unwrap_or("?")
                ),
            });
            out.push(point);
        }
    }
    out
}

/// Runs the experiments: the main cell for every seed and method, the covariance
/// honesty of `ba`, and the sweeps. `progress` gets one line per finished step (it is
/// called on the calling thread). A solve that fails is recorded, not fatal; a cell
/// that cannot be simulated is.
pub fn run_experiments(
    opts: &ExperimentOptions,
    progress: &dyn Fn(&str),
) -> Result<ExperimentResults, ExperimentError> {
    opts.validate()?;
    let t0 = Instant::now();
    let seeds = opts.seed_list();
    progress(&format!("simulating {} seeds", seeds.len()));
    let cells = par_with_progress(
        seeds.clone(),
        |seed| {
            (
                main_cell(opts, seed),
                format!("seed {seed}: cell simulated"),
            )
        },
        progress,
    )
    .into_iter()
    .collect::<Result<Vec<_>, _>>()?;
    let mut runs: Vec<Vec<RunRecord>> = vec![Vec::new(); MAIN_METHODS.len()];
    let mut honesty_rows = Vec::new();
    let mut figures = FigureData {
        seed: seeds.first().copied(),
        methods: Vec::new(),
    };
    // One solve at a time, so times are not inflated by each other (the paper-style
    // solver uses every core itself).
    for (&seed, (world, problem)) in seeds.iter().zip(&cells) {
        for (k, &method) in MAIN_METHODS.iter().enumerate() {
            let (sol, ms) = solve_timed(problem.clone(), method);
            let rec = match sol {
                Ok(sol) => {
                    let m = metrics(world, &sol, ms, Some((seed, opts.noise_px)));
                    progress(&format!(
                        "seed {seed}: {:<12} 2D {:.3} px, 3D {:.3} mm, point-in-camera {:.3} mm, {:.0} ms",
                        method.name(),
                        m.err2d_px.mean,
                        m.err3d_mm.mean,
                        m.point_in_camera_mm.mean,
                        ms
                    ));
                    if method == Method::Ba
                        && let Some((observed, predicted)) = honesty(world, &sol)
                    {
                        honesty_rows.push((seed, observed, predicted));
                    }
                    if Some(seed) == figures.seed && FIGURE_METHODS.contains(&method.name()) {
                        figures.methods.push(MethodDetail {
                            method: method.name(),
                            detail: paper_metric_detail(&sol.problem, &solved_model(&sol)),
                        });
                    }
                    RunRecord {
                        seed,
                        metrics: Some(m),
                        error: None,
                    }
                }
                Err(e) => {
                    progress(&format!("seed {seed}: {:<12} failed: {e}", method.name()));
                    RunRecord {
                        seed,
                        metrics: None,
                        error: Some(e),
                    }
                }
            };
            runs[k].push(rec);
        }
    }
    drop(cells);
    let methods: Vec<MethodResult> = MAIN_METHODS
        .iter()
        .zip(runs)
        .map(|(m, runs)| MethodResult {
            method: m.name(),
            aggregate: Aggregate::of(&runs),
            runs,
        })
        .collect();
    let honesty = honesty_summary(honesty_rows);
    let sweeps = run_sweeps(opts, progress);
    let solve_times = run_solve_times(opts, progress);
    let planner_curve = if opts.planner_trials > 0 {
        progress("planner: observability-driven vs random pose selection");
        let curve_opts = crate::planner::experiment::CurveOptions {
            trials: opts.planner_trials,
            seed: opts.first_seed,
            counts: if opts.quick {
                vec![6, 10, 20]
            } else {
                crate::planner::experiment::CurveOptions::default().counts
            },
            ..Default::default()
        };
        Some(
            crate::planner::experiment::observability_curve(&curve_opts)
                .map_err(|e| ExperimentError::Planner(e.to_string()))?,
        )
    } else {
        None
    };
    let mut results = ExperimentResults {
        armcal_version: env!("CARGO_PKG_VERSION"),
        options: opts.clone(),
        seeds,
        threads: rayon::current_num_threads(),
        elapsed_s: t0.elapsed().as_secs_f64(),
        methods,
        tables: tables(),
        sweeps,
        solve_times,
        figures,
        honesty,
        planner_curve,
        not_yet: vec![
            "Validation move in images: the simulated move is measured against the true board; the rendered end-pose image of paper Fig. 7 is not drawn.".into(),
        ],
        reading: Vec::new(),
    };
    results.reading = reading(&results);
    Ok(results)
}

fn honesty_summary(rows: Vec<(u64, f64, f64)>) -> HonestyResult {
    if rows.is_empty() {
        return HonestyResult::default();
    }
    let n = rows.len() as f64;
    let obs = (rows.iter().map(|r| r.1 * r.1).sum::<f64>() / n).sqrt();
    let pred = (rows.iter().map(|r| r.2 * r.2).sum::<f64>() / n).sqrt();
    let mean_ratio = rows.iter().map(|r| r.1 / r.2).sum::<f64>() / n;
    HonestyResult {
        per_seed: rows,
        ratio_of_rms: (pred > 0.0).then(|| obs / pred),
        mean_ratio: mean_ratio.is_finite().then_some(mean_ratio),
    }
}

/// A short honest reading of the numbers against the paper's.
fn reading(r: &ExperimentResults) -> Vec<String> {
    let agg = |m: &str| r.method(m).map(|m| &m.aggregate).filter(|a| a.ok > 0);
    let mut out = vec![format!(
        "Scale: our cell is simulated with {} px Gaussian corner noise and no unmodelled errors (no joint compliance, gear backlash, thermal drift, detector bias or board flatness error), so every method's absolute numbers are lower than the paper's real Panda; compare ratios and orderings, not absolute values. The paper's ± is the spread over corners of one dataset; ours is the same spread averaged over {} seeds, with the spread of the per-seed means over seeds in its own column.",
        r.options.noise_px,
        r.seeds.len()
    )];
    if let (Some(he), Some(full), Some(ba)) = (agg("hand-eye"), agg("paper-full"), agg("ba")) {
        let ours = he.err2d_mean / full.err2d_mean.max(1e-12);
        let paper = PAPER_HAND_EYE.err2d_px.0 / PAPER_FULL.err2d_px.0;
        out.push(format!(
            "Table 1 {}: calibrating the arm with the hand-eye transform cuts the test 2D error {:.1}x (paper {:.1}x); the true point-in-camera error falls from {:.2} mm (hand-eye only) to {:.2} mm (paper-full) and {:.2} mm (ba). Hand-eye only comes nearest the paper's absolute numbers ({:.2} vs 9.15 px, {:.2} vs 7.39 mm), because there the error is dominated by the kinematic error, which the simulated cell has at a realistic size (0.7 mm, 0.07°, 0.1° per parameter); what remains after calibration is set by the corner noise, which is lower here.",
            if ours > 3.0 { "agrees" } else { "does not agree" },
            ours,
            paper,
            he.pic_mean,
            full.pic_mean,
            ba.pic_mean,
            he.err2d_mean,
            he.err3d_mean
        ));
    }
    if let (Some(he), Some(full), Some(ba)) = (agg("hand-eye"), agg("paper-full"), agg("ba"))
        && full.validation_moves > 0
    {
        out.push(format!(
            "Validation move (Fig. 7) {}: the tool centre ends {:.2} mm (mean, max {:.2}) from the board's normal line with hand-eye only, {:.3} mm (max {:.3}) with paper-full and {:.3} mm (max {:.3}) with ba; {} of {} moves could not be made (a straight-down approach out of reach or in collision), reported per seed in results.json. The simulated flange is concentric with the last joint's axis: a flange off that axis would move the tool centre off the line by the same amount whatever the calibration, since a wrist camera cannot see it (an earlier version of the simulator drew such an error and every calibration then missed by 0.3-1.6 mm).",
            if full.validation_normal_max < 0.5 && he.validation_normal_mean > 2.0 * full.validation_normal_mean { "agrees" } else { "does not agree" },
            he.validation_normal_mean,
            he.validation_normal_max,
            full.validation_normal_mean,
            full.validation_normal_max,
            ba.validation_normal_mean,
            ba.validation_normal_max,
            full.validation_failed,
            full.validation_moves + full.validation_failed,
        ));
    }
    if let (Some(rgbd), Some(full)) = (agg("rgbd"), agg("paper-full")) {
        let c = compare(rgbd.err2d_mean, full.err2d_mean);
        let worse = c == "worse than";
        out.push(format!(
            "Table 2 {}: RGB-D is {} RGB ({:.2} vs {:.2} px, {:.2} vs {:.2} mm; paper 1.10 vs 0.76 px). With D435-like depth noise (σ = 0.6 mm at 0.5 m, 2.5 mm at 1 m, plus a per-image offset) the depth-lifted 3D corners are much noisier than what PnP gets from 35 corners at 0.2 px, and the intrinsics stay at a camera-only calibration.",
            if worse { "agrees" } else { "does not agree" },
            c,
            rgbd.err2d_mean,
            full.err2d_mean,
            rgbd.err3d_mean,
            full.err3d_mean
        ));
    }
    if let (Some(tr), Some(full)) = (agg("tracker"), agg("paper-full")) {
        let c = compare(tr.err2d_mean, full.err2d_mean);
        out.push(format!(
            "Table 3 {}: tracker + hand-eye gives {:.2} px / {:.2} mm ({} the proposed {:.2} px / {:.2} mm; true point-in-camera {:.2} vs {:.2} mm), where the paper has 1.81 vs 0.76 px. {}",
            if c == "worse than" { "agrees in direction" } else { "does not reproduce the paper's gap" },
            tr.err2d_mean,
            tr.err3d_mean,
            c,
            full.err2d_mean,
            full.err3d_mean,
            tr.pic_mean,
            full.pic_mean,
            if c == "worse than" {
                "The tracker identifies the kinematics, but the hand-eye transform is then fitted on top of fixed kinematics, and the tracker's poses cover a different part of the workspace than the camera views."
            } else {
                "Our simulated tracker measures an arm whose kinematics are exactly the modified-DH model it fits (no compliance, no non-geometric errors, no tracker-to-robot synchronisation error) with 15 µm-class noise, so it recovers the kinematics almost perfectly, which a real arm does not allow; the paper's gap most likely comes from such unmodelled errors, which this simulation cannot show."
            }
        ));
    }
    if let (Some(s), Some(m), Some(f)) =
        (agg("paper-small"), agg("paper-medium"), agg("paper-full"))
    {
        let ordered = s.err2d_mean >= m.err2d_mean && m.err2d_mean >= f.err2d_mean;
        out.push(format!(
            "Table 4 {}: Small {:.2} px, Medium {:.2} px, Full {:.2} px (paper 1.30, 1.07, 0.76). Times: {}, {}, {} per solve here against the paper's ~3 min, ~30 min and ~10 h: exact Jacobians and Gauss-Newton normal equations instead of scipy's finite differences. Small keeps the camera-only intrinsics, Medium refines them, Full also refines each image's board pose.",
            if ordered { "agrees in ordering" } else { "does not agree in ordering" },
            s.err2d_mean,
            m.err2d_mean,
            f.err2d_mean,
            fmt_time(s.time_ms_mean),
            fmt_time(m.time_ms_mean),
            fmt_time(f.time_ms_mean)
        ));
    }
    if let (Some(ba), Some(full)) = (agg("ba"), agg("paper-full")) {
        out.push(format!(
            "armcal's ba (maximum likelihood, one board pose per placement) against the paper's Full: point-in-camera {:.2} vs {:.2} mm, test 2D {:.2} vs {:.2} px, in {} vs {}.",
            ba.pic_mean,
            full.pic_mean,
            ba.err2d_mean,
            full.err2d_mean,
            fmt_time(ba.time_ms_mean),
            fmt_time(full.time_ms_mean)
        ));
    }
    if let Some(ratio) = r.honesty.ratio_of_rms {
        out.push(format!(
            "Covariance honesty: observed / predicted RMS point-in-camera error over {} seeds = {:.2} ({}). With few seeds this ratio itself is uncertain by roughly ±{:.0} %.",
            r.honesty.per_seed.len(),
            ratio,
            if (0.8..=1.25).contains(&ratio) {
                "the reported uncertainty is about right"
            } else if ratio > 1.25 {
                "the covariance is optimistic: observed errors are larger than predicted"
            } else {
                "the covariance is pessimistic"
            },
            100.0 / (2.0 * r.honesty.per_seed.len() as f64).sqrt()
        ));
    }
    for m in TIMING_METHODS {
        let ok: Vec<(f64, f64)> = r
            .solve_times
            .iter()
            .filter(|t| t.method == m.name())
            .filter_map(|t| Some((t.images as f64, t.time_ms?)))
            .collect();
        if let (Some(first), Some(last)) = (ok.first(), ok.last())
            && last.0 > first.0
            && first.1 > 0.0
        {
            let exponent = (last.1 / first.1).ln() / (last.0 / first.0).ln();
            out.push(format!(
                "Solve time of {}: {} at {} training images, {} at {} (time grows about as images^{:.1} over this range).",
                m.name(),
                fmt_time(first.1),
                first.0,
                fmt_time(last.1),
                last.0,
                exponent
            ));
        }
    }
    for sw in &r.sweeps {
        let ok: Vec<(f64, f64)> = sw
            .points
            .iter()
            .filter_map(|p| p.mean_mm.map(|m| (p.x, m)))
            .collect();
        let failed: Vec<String> = sw
            .points
            .iter()
            .filter(|p| !p.failures.is_empty())
            .map(|p| {
                format!(
                    "{} ({} of {} seeds failed)",
                    p.x,
                    p.failures.len(),
                    p.failures.len() + p.pic_mean_mm.len()
                )
            })
            .collect();
        let mut s = format!("{}: ", sw.title);
        if let (Some(first), Some(last)) = (ok.first(), ok.last()) {
            let _ = write!(
                s,
                "ba's point-in-camera error goes from {:.2} mm at {} to {:.2} mm at {}.",
                first.1, first.0, last.1, last.0
            );
        }
        if !failed.is_empty() {
            let _ = write!(s, " Failed at {}.", failed.join(", "));
        }
        if let (Some(first), Some(last)) = (ok.first(), ok.last())
            && sw.name == "kinematic_error"
            && (0.5..=2.0).contains(&(last.1 / first.1.max(1e-12)))
        {
            s.push_str(" The error hardly depends on how large the kinematic error is: ba estimates it rather than assuming it small.");
        }
        if sw.name == "placements"
            && let (Some(one), Some(rest)) = (
                sw.points.iter().find(|p| p.x == 1.0),
                sw.points.iter().rfind(|p| p.x > 1.0),
            )
        {
            let u = |p: &SweepPoint| p.unidentifiable.iter().max().copied().unwrap_or(0);
            if one.mean_mm.is_some() {
                let _ = write!(
                    s,
                    " With one placement the solver fixed {} parameters as unidentifiable ({} with {} placements): {}",
                    u(one),
                    u(rest),
                    rest.x,
                    if u(one) > u(rest) {
                        "the rest is identified from the views alone, with a larger error."
                    } else {
                        "a single board still constrains every parameter the wrist camera can see, only less well."
                    }
                );
            }
        }
        out.push(s);
    }
    out
}

/// `a` against `b` with a 10 % band of "about equal".
fn compare(a: f64, b: f64) -> &'static str {
    if a > 1.1 * b {
        "worse than"
    } else if a < b / 1.1 {
        "better than"
    } else {
        "about equal to"
    }
}

fn fmt_time(ms: f64) -> String {
    if ms >= 60_000.0 {
        format!("{:.1} min", ms / 60_000.0)
    } else if ms >= 1000.0 {
        format!("{:.1} s", ms / 1000.0)
    } else {
        format!("{ms:.0} ms")
    }
}

fn pm(mean: f64, std: f64) -> String {
    format!("{mean:.2} ± {std:.2}")
}

/// The cells of one table row: (header, ours, paper) triples flattened into columns.
fn row_cells(r: &ExperimentResults, spec: &TableSpec, row: &TableRow) -> Vec<String> {
    let a = r.method(row.method).map(|m| &m.aggregate);
    let p = row.paper;
    let dash = || "—".to_string();
    let mut cells = vec![row.label.clone(), format!("`{}`", row.method)];
    match a.filter(|a| a.ok > 0) {
        Some(a) => {
            cells.push(pm(a.err2d_mean, a.err2d_std));
            cells.push(p.map_or_else(dash, |p| pm(p.err2d_px.0, p.err2d_px.1)));
            cells.push(pm(a.err3d_mean, a.err3d_std));
            cells.push(p.map_or_else(dash, |p| pm(p.err3d_mm.0, p.err3d_mm.1)));
            cells.push(format!("{:.2}", a.err2d_rmse));
            cells.push(p.map_or_else(dash, |p| format!("{:.2}", p.rmse2d_px)));
            cells.push(format!("{:.2}", a.err3d_rmse));
            cells.push(p.map_or_else(dash, |p| format!("{:.2}", p.rmse3d_mm)));
            cells.push(format!("{:.2} / {:.2}", a.err2d_seed_std, a.err3d_seed_std));
            cells.push(format!("{:.2} / {:.2}", a.pic_mean, a.pic_max));
            cells.push(format!("{:.2} / {:.2}", a.pic_same_mean, a.pic_same_max));
            if spec.show_time {
                cells.push(fmt_time(a.time_ms_mean));
                cells.push(p.and_then(|p| p.time).unwrap_or("—").to_string());
            }
            if a.failed > 0 {
                cells[0].push_str(&format!(
                    " ({} of {} seeds failed)",
                    a.failed,
                    a.failed + a.ok
                ));
            }
        }
        None => {
            let why = r
                .method(row.method)
                .and_then(|m| m.runs.iter().find_map(|x| x.error.clone()))
                .unwrap_or_else(|| "not run".into());
            cells.push(format!("failed: {why}"));
            let n = if spec.show_time { 13 } else { 11 };
            while cells.len() < n {
                cells.push(dash());
            }
        }
    }
    cells
}

fn table_header(spec: &TableSpec) -> Vec<&'static str> {
    let mut h = vec![
        "case",
        "method",
        "2D err px (ours)",
        "2D err px (paper)",
        "3D err mm (ours)",
        "3D err mm (paper)",
        "2D RMSE (ours)",
        "2D RMSE (paper)",
        "3D RMSE (ours)",
        "3D RMSE (paper)",
        "seed spread 2D px / 3D mm",
        "true point-in-camera mm mean / max",
        "same placement mm mean / max",
    ];
    if spec.show_time {
        h.push("time (ours)");
        h.push("time (paper)");
    }
    h
}

const VALIDATION_INTRO: &str = "At every placement: locate the board from one view with the calibration, move the tool centre (Franka Hand TCP, 103.4 mm along the flange axis) 50 mm above the board origin along its normal with a collision-checked IK solution, then measure the true tool centre against the true board. The distance from the normal line is gauge-free; the distance from the target also holds the along-axis error of the flange's d, which a wrist camera cannot see.";

/// Rows of the validation table: hand-eye only, the paper's full method, ba.
fn validation_rows(r: &ExperimentResults) -> Vec<Vec<String>> {
    [
        (
            "hand-eye",
            "hand-eye only: the gripper centre lands off to one side",
        ),
        (
            "paper-full",
            "whole calibration: on the line, front and side views",
        ),
        ("ba", "—"),
    ]
    .iter()
    .filter_map(|(m, paper)| {
        let a = &r.method(m)?.aggregate;
        Some(vec![
            m.to_string(),
            format!(
                "{:.3} / {:.3}",
                a.validation_normal_mean, a.validation_normal_max
            ),
            format!("{:.3}", a.validation_target_mean),
            format!("{} / {}", a.validation_moves, a.validation_failed),
            paper.to_string(),
        ])
    })
    .collect()
}

/// A figure in markdown: a relative image link and its caption, or why it is missing.
fn md_figure(f: &Figure) -> String {
    match &f.png {
        Ok(_) => format!("![{}]({})\n\n*{}*\n", f.title, f.file, f.caption),
        Err(why) => format!("*{} ({}): not drawn: {why}*\n", f.title, f.file),
    }
}

/// A figure in HTML: the PNG as a base64 data URI, so the page stays one file.
fn html_figure(f: &Figure) -> String {
    use base64::Engine as _;
    match &f.png {
        Ok(png) => format!(
            "<figure><img alt=\"{}\" width=\"{}\" height=\"{}\" src=\"data:image/png;base64,{}\"><figcaption>{}</figcaption></figure>\n",
            esc(&f.title),
            f.size.0,
            f.size.1,
            base64::engine::general_purpose::STANDARD.encode(png),
            esc(&f.caption)
        ),
        Err(why) => format!(
            "<p><em>{} ({}): not drawn: {}</em></p>\n",
            esc(&f.title),
            esc(&f.file),
            esc(why)
        ),
    }
}

fn figures_in<'a>(
    figures: &'a [Figure],
    section: &'a FigureSection,
) -> impl Iterator<Item = &'a Figure> {
    figures.iter().filter(move |f| f.section == *section)
}

/// Rows of the solve-time table: images, poses per placement, one cell per method.
fn solve_time_rows(r: &ExperimentResults) -> Vec<Vec<String>> {
    let mut keys: Vec<(usize, usize)> = r
        .solve_times
        .iter()
        .map(|t| (t.images, t.poses_per_placement))
        .collect();
    keys.dedup();
    keys.iter()
        .map(|&(images, poses)| {
            let mut row = vec![images.to_string(), poses.to_string()];
            for m in TIMING_METHODS {
                let t = r.solve_times.iter().find(|t| {
                    t.method == m.name() && t.images == images && t.poses_per_placement == poses
                });
                row.push(match t {
                    Some(t) => match (t.time_ms, &t.error) {
                        (Some(ms), _) => fmt_time(ms),
                        (None, e) => format!("failed: {}", e.as_deref().unwrap_or("?")),
                    },
                    None => "—".into(),
                });
            }
            row
        })
        .collect()
}

fn solve_time_header() -> Vec<String> {
    let mut h = vec!["training images".to_string(), "poses per placement".into()];
    h.extend(TIMING_METHODS.iter().map(|m| m.name().to_string()));
    h
}

const SOLVE_TIME_HEADING: &str = "Solve time against the number of images";

/// The report as markdown, with relative links to the figures' PNGs.
pub fn render_markdown(r: &ExperimentResults, figures: &[Figure]) -> String {
    let mut s = String::new();
    let o = &r.options;
    let _ = writeln!(
        s,
        "# armcal experiments: the paper's tables on a simulated cell\n"
    );
    let _ = writeln!(
        s,
        "Cell: Panda, D435-like camera (1920x1080), 7x5 board, {} placements x {} training poses, {} test poses per placement, {} px corner noise; laser tracker {} poses. Seeds {:?}{}. armcal {}, {} threads, {:.1} s in all.\n",
        o.placements,
        o.poses,
        o.test_poses,
        o.noise_px,
        o.tracker_poses,
        r.seeds,
        if o.quick { " (--quick)" } else { "" },
        r.armcal_version,
        r.threads,
        r.elapsed_s
    );
    let _ = writeln!(
        s,
        "Errors are the paper's metric on the test captures (every ordered pair at the same placement; mean ± std over corners, averaged over seeds). \"Seed spread\" is the standard deviation over seeds of the per-seed mean. The true point-in-camera error (the point 0.5 m in front of the camera at one test capture, expressed in the camera at another, calibrated vs true model) is what only simulation can give: mean over seeds of the mean, and the largest over all seeds.\n"
    );
    for spec in &r.tables {
        let _ = writeln!(s, "## {}\n", spec.title);
        let h = table_header(spec);
        let _ = writeln!(s, "| {} |", h.join(" | "));
        let _ = writeln!(s, "|{}", "---|".repeat(h.len()));
        for row in &spec.rows {
            let _ = writeln!(s, "| {} |", row_cells(r, spec, row).join(" | "));
        }
        s.push('\n');
    }
    if figures.iter().any(|f| f.section == FigureSection::Captures) {
        let _ = writeln!(s, "## Figures of one session\n");
        for f in figures_in(figures, &FigureSection::Captures) {
            let _ = writeln!(s, "{}", md_figure(f));
        }
    }
    let _ = writeln!(
        s,
        "## Sensitivity sweeps (ba, true point-in-camera error)\n"
    );
    for sw in &r.sweeps {
        let _ = writeln!(s, "### {}\n", sw.title);
        let _ = writeln!(
            s,
            "| {} | mean mm | std over seeds mm | max mm | unidentifiable fixed | seeds ok | failures |",
            sw.x_label
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for p in &sw.points {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |",
                p.x,
                p.mean_mm.map_or("—".into(), |v| format!("{v:.3}")),
                p.std_mm.map_or("—".into(), |v| format!("{v:.3}")),
                if p.pic_max_mm.is_empty() {
                    "—".into()
                } else {
                    format!("{:.3}", p.pic_max_mm.iter().cloned().fold(0.0, f64::max))
                },
                p.unidentifiable
                    .iter()
                    .map(|u| u.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                p.pic_mean_mm.len(),
                if p.failures.is_empty() {
                    "—".into()
                } else {
                    p.failures.join("; ").replace('|', "/")
                }
            );
        }
        s.push('\n');
        for f in figures_in(figures, &FigureSection::Sweep(sw.name)) {
            let _ = writeln!(s, "{}", md_figure(f));
        }
    }
    if !r.solve_times.is_empty() {
        let _ = writeln!(s, "## {SOLVE_TIME_HEADING}\n");
        let h = solve_time_header();
        let _ = writeln!(s, "| {} |", h.join(" | "));
        let _ = writeln!(s, "|{}", "---|".repeat(h.len()));
        for row in solve_time_rows(r) {
            let cells: Vec<String> = row.iter().map(|c| c.replace('|', "/")).collect();
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
        s.push('\n');
        for f in figures_in(figures, &FigureSection::SolveTime) {
            let _ = writeln!(s, "{}", md_figure(f));
        }
    }
    let _ = writeln!(s, "## Validation move (paper Fig. 7)\n");
    let _ = writeln!(s, "{}\n", VALIDATION_INTRO);
    let _ = writeln!(
        s,
        "| method | from normal line mm mean / max (ours) | from target mm mean (ours) | moves made / not made | paper |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for row in validation_rows(r) {
        let _ = writeln!(s, "| {} |", row.join(" | "));
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "## Honesty of the covariance (ba)\n");
    let _ = writeln!(s, "| seed | observed RMS mm | predicted RMS mm | ratio |");
    let _ = writeln!(s, "|---|---|---|---|");
    for (seed, o, p) in &r.honesty.per_seed {
        let _ = writeln!(s, "| {seed} | {o:.3} | {p:.3} | {:.2} |", o / p);
    }
    let _ = writeln!(
        s,
        "\nObserved / predicted RMS over all seeds: {}; mean of per-seed ratios: {}.\n",
        r.honesty
            .ratio_of_rms
            .map_or("—".into(), |v| format!("{v:.2}")),
        r.honesty
            .mean_ratio
            .map_or("—".into(), |v| format!("{v:.2}"))
    );
    if let Some(c) = &r.planner_curve {
        let _ = writeln!(
            s,
            "## Pose planner: observability-driven vs random selection\n\nOne board placement, {} simulated worlds, candidates from one pool; true point-in-camera RMSE (mm) of ba on held-out poses.\n\n```\n{}```\n",
            c.trials,
            crate::planner::experiment::format_curve(c)
        );
    }
    let _ = writeln!(s, "## Not yet\n");
    for n in &r.not_yet {
        let _ = writeln!(s, "- {n}");
    }
    let _ = writeln!(s, "\n## Reading\n");
    for p in &r.reading {
        let _ = writeln!(s, "- {p}");
    }
    s
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The report as one self-contained HTML page (inline CSS, the figures as PNG data
/// URIs, no scripts).
pub fn render_html(r: &ExperimentResults, figures: &[Figure]) -> String {
    let md = render_markdown(r, &[]);
    let mut s = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>armcal experiments</title><style>\
body{font-family:system-ui,sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:13px}th,td{border:1px solid #ccc;padding:3px 6px;text-align:right}\
td:first-child,th:first-child{text-align:left}th{background:#f3f3f3}td.paper{background:#fff8e6}\
.sweeps{display:flex;flex-wrap:wrap;gap:1em}.sweep{flex:0 0 680px}code{background:#f3f3f3;padding:0 3px}\
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #ddd}figcaption{font-size:13px;color:#444;max-width:1000px}\
</style></head><body>\n",
    );
    // Headline and intro paragraphs come from the markdown (first paragraphs).
    let mut paras = md.split("\n\n");
    if let Some(h) = paras.next() {
        let _ = writeln!(s, "<h1>{}</h1>", esc(h.trim_start_matches("# ")));
    }
    for _ in 0..2 {
        if let Some(p) = paras.next() {
            let _ = writeln!(s, "<p>{}</p>", esc(p));
        }
    }
    for spec in &r.tables {
        let _ = writeln!(s, "<h2>{}</h2><table><tr>", esc(&spec.title));
        for h in table_header(spec) {
            let _ = write!(s, "<th>{}</th>", esc(h));
        }
        s.push_str("</tr>\n");
        for row in &spec.rows {
            s.push_str("<tr>");
            for (i, c) in row_cells(r, spec, row).iter().enumerate() {
                let paper = matches!(i, 3 | 5 | 7 | 9 | 14);
                let c = c.trim_matches('`');
                let _ = write!(
                    s,
                    "<td{}>{}</td>",
                    if paper { " class=\"paper\"" } else { "" },
                    esc(c)
                );
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</table>\n");
    }
    if figures.iter().any(|f| f.section == FigureSection::Captures) {
        s.push_str("<h2>Figures of one session</h2>\n");
        for f in figures_in(figures, &FigureSection::Captures) {
            s.push_str(&html_figure(f));
        }
    }
    let _ = writeln!(
        s,
        "<h2>Sensitivity sweeps (ba, true point-in-camera error)</h2><p>Mean ± std over seeds; a red cross marks a point where a seed failed (the error is in the table).</p><div class=\"sweeps\">"
    );
    for sw in &r.sweeps {
        let _ = writeln!(
            s,
            "<div class=\"sweep\"><h3>{}</h3>{}<table><tr><th>{}</th><th>mean mm</th><th>std mm</th><th>unidentifiable fixed</th><th>failures</th></tr>",
            esc(sw.title),
            figures_in(figures, &FigureSection::Sweep(sw.name))
                .map(html_figure)
                .collect::<String>(),
            esc(sw.x_label)
        );
        for p in &sw.points {
            let _ = writeln!(
                s,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                p.x,
                p.mean_mm.map_or("—".into(), |v| format!("{v:.3}")),
                p.std_mm.map_or("—".into(), |v| format!("{v:.3}")),
                p.unidentifiable
                    .iter()
                    .map(|u| u.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                esc(&p.failures.join("; "))
            );
        }
        s.push_str("</table></div>\n");
    }
    s.push_str("</div>\n");
    if !r.solve_times.is_empty() {
        let _ = write!(s, "<h2>{SOLVE_TIME_HEADING}</h2><table><tr>");
        for h in solve_time_header() {
            let _ = write!(s, "<th>{}</th>", esc(&h));
        }
        s.push_str("</tr>\n");
        for row in solve_time_rows(r) {
            s.push_str("<tr>");
            for c in row {
                let _ = write!(s, "<td>{}</td>", esc(&c));
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</table>\n");
        for f in figures_in(figures, &FigureSection::SolveTime) {
            s.push_str(&html_figure(f));
        }
    }
    s.push_str("<h2>Validation move (paper Fig. 7)</h2>");
    let _ = writeln!(
        s,
        "<p>{}</p><table><tr><th>method</th><th>from normal line mm mean / max (ours)</th><th>from target mm mean (ours)</th><th>moves made / not made</th><th>paper</th></tr>",
        esc(VALIDATION_INTRO)
    );
    for row in validation_rows(r) {
        s.push_str("<tr>");
        for c in row {
            let _ = write!(s, "<td>{}</td>", esc(&c));
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n<div>");
    s.push_str("</div>\n<h2>Honesty of the covariance (ba)</h2><table><tr><th>seed</th><th>observed RMS mm</th><th>predicted RMS mm</th><th>ratio</th></tr>\n");
    for (seed, o, p) in &r.honesty.per_seed {
        let _ = writeln!(
            s,
            "<tr><td>{seed}</td><td>{o:.3}</td><td>{p:.3}</td><td>{:.2}</td></tr>",
            o / p
        );
    }
    let _ = writeln!(
        s,
        "</table><p>Observed / predicted RMS over all seeds: {}; mean of per-seed ratios: {}.</p>",
        r.honesty
            .ratio_of_rms
            .map_or("—".into(), |v| format!("{v:.2}")),
        r.honesty
            .mean_ratio
            .map_or("—".into(), |v| format!("{v:.2}"))
    );
    if let Some(c) = &r.planner_curve {
        let _ = writeln!(
            s,
            "<h2>Pose planner: observability-driven vs random selection</h2><pre>{}</pre>",
            esc(&crate::planner::experiment::format_curve(c))
        );
    }
    s.push_str("<h2>Not yet</h2><ul>");
    for n in &r.not_yet {
        let _ = write!(s, "<li>{}</li>", esc(n));
    }
    s.push_str("</ul>\n<h2>Reading</h2><ul>");
    for p in &r.reading {
        let _ = write!(s, "<li>{}</li>", esc(p));
    }
    s.push_str("</ul>\n</body></html>\n");
    s
}

fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), ExperimentError> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| ExperimentError::Io { path: p, source }
    };
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))
}

/// `results.json`: the contract keys (`table1`..`table4`, `validation`; see the
/// experiments issue) first, then everything measured under `details`.
pub fn results_json(r: &ExperimentResults) -> Result<serde_json::Value, ExperimentError> {
    use serde_json::{Value, json};
    let m = |name: &str| -> Value {
        let Some(a) = r.method(name).map(|m| &m.aggregate) else {
            return Value::Null;
        };
        json!({
            "err2d_px": {"mean": a.err2d_mean, "std": a.err2d_std, "rmse": a.err2d_rmse},
            "err3d_mm": {"mean": a.err3d_mean, "std": a.err3d_std, "rmse": a.err3d_rmse},
            "point_in_camera_mm": {"mean": a.pic_mean, "max": a.pic_max},
            "seconds": a.time_ms_mean / 1e3,
            "runs_ok": a.ok,
            "runs_failed": a.failed,
        })
    };
    let v = |name: &str| -> Value {
        let Some(a) = r.method(name).map(|m| &m.aggregate) else {
            return Value::Null;
        };
        json!({
            "from_normal_mm": {"mean": a.validation_normal_mean, "max": a.validation_normal_max},
            "from_target_mm": {"mean": a.validation_target_mean},
            "moves": a.validation_moves,
            "failed": a.validation_failed,
        })
    };
    Ok(json!({
        "table1": {"hand_eye_only": m("hand-eye"), "whole": m("paper-full"), "ba": m("ba")},
        "table2": {"rgbd": m("rgbd"), "rgb": m("paper-full")},
        "table3": {"tracker": m("tracker"), "proposed": m("paper-full")},
        "table4": {
            "small": m("paper-small"),
            "medium": m("paper-medium"),
            "full": m("paper-full"),
            "ba": m("ba"),
        },
        "validation": {
            "standoff_mm": VALIDATION_STANDOFF_M * 1e3,
            "hand_eye_only": v("hand-eye"),
            "whole": v("paper-full"),
            "ba": v("ba"),
        },
        "details": serde_json::to_value(r)?,
    }))
}

/// Writes `report.md`, `report.html`, `results.json` and the figures (`plots/*.png`)
/// into `dir` (created if missing) and returns the figures. Each file is written under
/// a temporary name and renamed into place, so a reader never sees a half-written
/// file.
pub fn write_report(
    results: &ExperimentResults,
    dir: &Path,
) -> Result<Vec<Figure>, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let json = serde_json::to_vec_pretty(&results_json(results)?)?;
    write_atomic(dir, "results.json", &json)?;
    let figures = write_figures(results, dir)?;
    write_atomic(
        dir,
        "report.md",
        render_markdown(results, &figures).as_bytes(),
    )?;
    write_atomic(
        dir,
        "report.html",
        render_html(results, &figures).as_bytes(),
    )?;
    Ok(figures)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny configuration end to end: every table heading and the paper's numbers in
    /// both report files, and ba far more accurate than hand-eye only (the kinematic
    /// error of the default cell is several mm at the camera; ba removes most of it).
    #[test]
    fn tiny_run_writes_complete_report() {
        let opts = ExperimentOptions {
            seeds: 1,
            first_seed: 3,
            placements: 6,
            poses: 4,
            test_poses: 3,
            tracker_poses: 30,
            sweep_seeds: 1,
            sweep_test_poses: 2,
            sweeps: SweepOptions {
                noise_px: vec![0.1, 1.0],
                kinematic_scale: vec![0.5, 2.0],
                placements: vec![2, 4],
                poses: vec![3, 5],
            },
            quick: true,
            planner_trials: 0,
            timing_poses: vec![2, 3],
            ..ExperimentOptions::default()
        };
        let r = run_experiments(&opts, &|_| {}).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let figures = write_report(&r, dir.path()).unwrap();
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("results.json")).unwrap())
                .unwrap();
        assert!(json["details"]["methods"].as_array().unwrap().len() == MAIN_METHODS.len());
        for (table, keys) in [
            ("table1", &["hand_eye_only", "whole", "ba"][..]),
            ("table2", &["rgbd", "rgb"][..]),
            ("table3", &["tracker", "proposed"][..]),
            ("table4", &["small", "medium", "full", "ba"][..]),
        ] {
            for k in keys {
                let m = &json[table][k];
                for f in ["err2d_px", "err3d_mm"] {
                    for g in ["mean", "std", "rmse"] {
                        assert!(m[f][g].is_f64(), "{table}.{k}.{f}.{g}");
                    }
                }
                assert!(m["point_in_camera_mm"]["max"].is_f64() && m["seconds"].is_f64());
            }
        }
        // The validation move: the full calibration on the normal line, hand-eye off it.
        let val = &json["validation"];
        let whole = val["whole"]["from_normal_mm"]["max"].as_f64().unwrap();
        let he = val["hand_eye_only"]["from_normal_mm"]["mean"]
            .as_f64()
            .unwrap();
        assert!(val["whole"]["moves"].as_u64().unwrap() >= 4, "{val}");
        assert!(whole < 0.5 && he > 2.0 * whole, "{val}");
        for text in [&md, &html] {
            for spec in &r.tables {
                assert!(text.contains(&esc(&spec.title)), "missing {}", spec.title);
            }
            for heading in [
                "Sweep: corner noise",
                "Honesty of the covariance",
                "Validation move (paper Fig. 7)",
                "Not yet",
                "Reading",
            ] {
                assert!(text.contains(heading), "missing {heading}");
            }
            for row in [
                PAPER_HAND_EYE,
                PAPER_FULL,
                PAPER_RGBD,
                PAPER_TRACKER,
                PAPER_SMALL,
                PAPER_MEDIUM,
            ] {
                assert!(
                    text.contains(&pm(row.err2d_px.0, row.err2d_px.1)),
                    "{}",
                    row.case
                );
                assert!(
                    text.contains(&pm(row.err3d_mm.0, row.err3d_mm.1)),
                    "{}",
                    row.case
                );
            }
            for t in ["~3 min", "~30 min", "~10 h"] {
                assert!(text.contains(t));
            }
        }
        assert!(!html.contains("<script"));
        // Per-capture data of the first seed for every figure method.
        for m in FIGURE_METHODS {
            let d = r
                .figures
                .method(m)
                .unwrap_or_else(|| panic!("no figure data for {m}"));
            assert_eq!(d.images.len(), opts.placements * opts.test_poses, "{m}");
            assert_eq!(d.lifted.len(), d.images.len(), "{m}");
        }
        assert_eq!(
            r.solve_times.len(),
            opts.timing_poses.len() * TIMING_METHODS.len()
        );
        assert!(
            r.solve_times.iter().all(|t| t.time_ms.is_some()),
            "{:?}",
            r.solve_times
        );
        assert_eq!(
            json["details"]["solve_times"].as_array().map(|a| a.len()),
            Some(r.solve_times.len())
        );
        // Every PNG: present, decodable, of its chart's size, not blank; linked from the
        // markdown and embedded in the HTML.
        use crate::experiments::plots::{
            ERROR_BAR_CHART_SIZE, HISTOGRAM_CHART_SIZE, LINE_CHART_SIZE, SCATTER3D_CHART_SIZE,
        };
        let expected = [
            ("per_image_2d_error.png", ERROR_BAR_CHART_SIZE),
            ("error_histogram_2d.png", HISTOGRAM_CHART_SIZE),
            ("error_histogram_3d.png", HISTOGRAM_CHART_SIZE),
            ("fig5_corners_3d.png", SCATTER3D_CHART_SIZE),
            ("fig5_corners_3d_placement1.png", SCATTER3D_CHART_SIZE),
            ("solve_time.png", LINE_CHART_SIZE),
            ("sweep_noise.png", LINE_CHART_SIZE),
            ("sweep_kinematic_error.png", LINE_CHART_SIZE),
            ("sweep_placements.png", LINE_CHART_SIZE),
            ("sweep_poses.png", LINE_CHART_SIZE),
        ];
        assert_eq!(figures.len(), expected.len());
        let pngs_on_disk = std::fs::read_dir(dir.path().join("plots"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .map(|e| e.file_name().to_string_lossy().ends_with(".png"))
                    .unwrap_or(false)
            })
            .count();
        assert_eq!(pngs_on_disk, expected.len(), "stray or temporary files");
        for (name, size) in expected {
            let file = format!("plots/{name}");
            let f = figures.iter().find(|f| f.file == file).unwrap();
            assert!(f.png.is_ok(), "{file}: {:?}", f.png.as_ref().err());
            let img = image::open(dir.path().join(&file))
                .unwrap_or_else(|e| panic!("{file}: {e}"))
                .to_rgb8();
            assert_eq!(img.dimensions(), size, "{file}");
            assert_eq!(f.size, size, "{file}");
            let mut colours = std::collections::HashSet::new();
            let mut ink = 0usize;
            for p in img.pixels() {
                colours.insert(p.0);
                if p.0 != crate::experiments::plots::BACKGROUND {
                    ink += 1;
                }
            }
            let ink = ink as f64 / (size.0 * size.1) as f64;
            assert!(
                colours.len() > 30 && ink > 0.01,
                "{file}: {} colours, {ink:.4} of pixels drawn",
                colours.len()
            );
            assert!(
                md.contains(&format!("]({file})")),
                "report.md does not link {file}"
            );
        }
        assert_eq!(
            html.matches("src=\"data:image/png;base64,").count(),
            expected.len()
        );
        let ba = r.method("ba").unwrap().aggregate.clone();
        let he = r.method("hand-eye").unwrap().aggregate.clone();
        assert_eq!((ba.ok, he.ok), (1, 1));
        assert!(
            he.pic_mean > 5.0 * ba.pic_mean,
            "hand-eye {} mm vs ba {} mm",
            he.pic_mean,
            ba.pic_mean
        );
    }
}
