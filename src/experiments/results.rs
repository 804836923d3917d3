//! What the experiments measured, as plain data: written by the runner
//! ([`super::run`]), read by the figures and the report, serialised into
//! `results.json` (its `details`).

use super::cell::{CellOptions, ValidationSample};
use super::options::ExperimentOptions;
use crate::calib::{PaperMetricDetail, Stats};
use serde::Serialize;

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
    /// The approach validation move ([`super::paper::STANDOFF_M`]) at every placement
    /// with this calibration (main cell only; not run in the sweeps).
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
    /// The metrics of one calibration's moves.
    pub fn of(samples: &[ValidationSample]) -> Self {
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
    /// Over the successful runs of `runs`; zeros if there are none.
    pub fn of(runs: &[RunRecord]) -> Self {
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

/// One method configuration's runs on the main cell.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// Name of the configuration ([`super::MethodConfig::name`]: `ba`, `paper-full`, ...).
    pub method: String,
    /// One record per seed.
    pub runs: Vec<RunRecord>,
    /// Over the seeds.
    pub aggregate: Aggregate,
}

/// One point of a sweep: the true point-in-camera error of the sweep's method over the
/// seeds.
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

impl SweepPoint {
    /// The point at `x` from each seed's run: its numbers or why it failed.
    pub fn of(x: f64, runs: &[(u64, &Result<RunMetrics, String>)]) -> Self {
        let mut pt = SweepPoint {
            x,
            pic_mean_mm: vec![],
            pic_max_mm: vec![],
            unidentifiable: vec![],
            mean_mm: None,
            std_mm: None,
            failures: vec![],
        };
        for (seed, r) in runs {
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
    }
}

/// A sensitivity sweep.
#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    /// Short name (`noise`, `kinematic_error`, `placements`, `poses`).
    pub name: &'static str,
    /// Heading.
    pub title: &'static str,
    /// Axis label of the swept value.
    pub x_label: String,
    /// Name of the method configuration solved at every point (not in `results.json`,
    /// whose format predates it).
    #[serde(skip)]
    pub method: String,
    /// Points in sweep order.
    pub points: Vec<SweepPoint>,
}

/// Covariance honesty of one method configuration over the seeds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct HonestyResult {
    /// Name of the configuration (not in `results.json`, whose format predates it).
    #[serde(skip)]
    pub method: String,
    /// Per seed: (seed, observed RMS point-in-camera error mm, predicted RMS mm).
    pub per_seed: Vec<(u64, f64, f64)>,
    /// Observed RMS over all seeds / predicted RMS over all seeds.
    pub ratio_of_rms: Option<f64>,
    /// Mean of the per-seed ratios.
    pub mean_ratio: Option<f64>,
}

impl HonestyResult {
    /// The summary of per-seed `(seed, observed, predicted)` rows of `method`.
    pub fn of(method: &str, rows: Vec<(u64, f64, f64)>) -> Self {
        if rows.is_empty() {
            return HonestyResult {
                method: method.to_string(),
                ..HonestyResult::default()
            };
        }
        let n = rows.len() as f64;
        let obs = (rows.iter().map(|r| r.1 * r.1).sum::<f64>() / n).sqrt();
        let pred = (rows.iter().map(|r| r.2 * r.2).sum::<f64>() / n).sqrt();
        let mean_ratio = rows.iter().map(|r| r.1 / r.2).sum::<f64>() / n;
        HonestyResult {
            method: method.to_string(),
            per_seed: rows,
            ratio_of_rms: (pred > 0.0).then(|| obs / pred),
            mean_ratio: mean_ratio.is_finite().then_some(mean_ratio),
        }
    }
}

/// One solve of the solve-time sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SolveTimePoint {
    /// Name of the method configuration.
    pub method: String,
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
    /// Name of the method configuration.
    pub method: String,
    /// The paper's metric with its per-capture errors and lifted corners.
    pub detail: PaperMetricDetail,
}

/// What the figures need beyond the aggregates (not written to `results.json`: tens of
/// thousands of per-corner values).
#[derive(Debug, Clone, Default)]
pub struct FigureData {
    /// The seed the per-capture data are of (the first seed).
    pub seed: Option<u64>,
    /// Per main-cell method whose solve succeeded on that seed, in run order.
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
    /// The main cell the methods were solved on, which the sweeps and the solve-time
    /// sweep vary (not in `results.json`, whose format predates it; for the default
    /// cell it is `options.main_cell()`).
    #[serde(skip)]
    pub cell: CellOptions,
    /// Seeds of the main cell.
    pub seeds: Vec<u64>,
    /// Worker threads available.
    pub threads: usize,
    /// Wall-clock of the whole run, s.
    pub elapsed_s: f64,
    /// Per method configuration of the main cell, in run order.
    pub methods: Vec<MethodResult>,
    /// The sweeps.
    pub sweeps: Vec<Sweep>,
    /// Solve time against the number of training images.
    pub solve_times: Vec<SolveTimePoint>,
    /// Per-capture data for the figures.
    #[serde(skip)]
    pub figures: FigureData,
    /// Covariance honesty of [`super::Methods::honesty`].
    pub honesty: HonestyResult,
    /// The planner's curve: true point-in-camera error against the number of poses for
    /// random and observability-driven selection (issue: pose planner).
    pub planner_curve: Option<crate::planner::experiment::Curve>,
}

impl ExperimentResults {
    /// A method's result by contract name.
    pub fn method(&self, name: &str) -> Option<&MethodResult> {
        self.methods.iter().find(|m| m.method == name)
    }

    /// The methods of the solve-time sweep, in the order they were timed.
    pub fn timed_methods(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for t in &self.solve_times {
            if !out.contains(&t.method.as_str()) {
                out.push(&t.method);
            }
        }
        out
    }
}
