//! The runner: simulates the sessions, solves them with each method configuration and
//! measures the solutions against the truth, returning plain [`super::results`]. It
//! writes nothing and formats no report.
//!
//! Every method solves the same simulated session per seed. The paper's metric
//! ([`crate::calib::paper_metric`]) is computed on the test captures; so are the true
//! errors only simulation can give ([`crate::calib::truth_metrics`]: point-in-camera
//! error over all ordered test pairs and over pairs at the same placement). Solve times
//! are wall-clock of initialisation + solve; the main cell's solves run one at a time
//! (the paper-style solver itself uses every core), the sweeps run in parallel. A
//! solve-time sweep times its methods one solve at a time on sessions of the main
//! cell's placements with more and more poses per placement.
//!
//! [`run_cell`] is the unit: one cell, its seeds, a list of method configurations. A
//! second cell is a second call with other [`CellOptions`]; a method variant is one
//! more [`MethodConfig`].
//!
//! A failed solve is recorded with its error, never dropped; a cell that cannot be
//! simulated is fatal.

use super::cell::{CellOptions, honesty, solved_model, true_model, validation_moves};
use super::fmt;
use super::options::{ExperimentOptions, MethodConfig, Methods, OptionsError, validate_cell};
use super::paper;
use super::results::{
    Aggregate, ExperimentResults, FigureData, HonestyResult, MethodDetail, MethodResult,
    RunMetrics, RunRecord, SolveTimePoint, Sweep, SweepPoint, ValidationMetrics,
};
use crate::calib::{
    PaperMetricDetail, Problem, Solution, paper_metric_detail, solve, truth_metrics,
};
use crate::planner::experiment::{
    CurveOptions, ExperimentError as PlannerError, observability_curve,
};
use crate::sim::{World, WorldError};
use rayon::prelude::*;
use std::time::Instant;

/// Why the experiments could not be run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Options out of range.
    #[error(transparent)]
    Options(#[from] OptionsError),
    /// The planner's curve could not be computed.
    #[error("planner curve")]
    Planner(#[source] PlannerError),
    /// A cell could not be simulated for a seed.
    #[error("seed {seed}: simulating the cell failed")]
    Simulate {
        /// The seed.
        seed: u64,
        /// The cause.
        #[source]
        source: WorldError,
    },
}

/// One cell's runs: per method configuration, and what the figures and the honesty
/// table need beyond the aggregates.
#[derive(Debug, Clone)]
pub struct CellResults {
    /// Per method configuration, in the order given.
    pub methods: Vec<MethodResult>,
    /// The covariance honesty of the configuration asked for, if one was.
    pub honesty: Option<HonestyResult>,
    /// Capture-by-capture results of the first seed.
    pub figures: FigureData,
}

/// The numbers of one solution, and the paper's metric capture by capture.
/// `validate`: `(seed, corner noise px)` to also run the validation moves.
fn metrics(
    world: &World,
    sol: &Solution,
    time_ms: f64,
    validate: Option<(u64, f64)>,
) -> (RunMetrics, PaperMetricDetail) {
    let model = solved_model(sol);
    let validation = validate.map(|(seed, noise_px)| {
        ValidationMetrics::of(&validation_moves(
            world,
            &model,
            seed,
            noise_px,
            paper::STANDOFF_M,
        ))
    });
    let detail = paper_metric_detail(&sol.problem, &model);
    let tm = truth_metrics(&sol.problem, &model, &true_model(world));
    let m = RunMetrics {
        err2d_px: detail.metric.err2d_px,
        err3d_mm: detail.metric.err3d_mm,
        point_in_camera_mm: tm.point_in_camera_mm,
        point_in_camera_same_placement_mm: tm.point_in_camera_same_placement_mm,
        train_rms_px: sol.rms_px.1,
        time_ms,
        train_captures: sol.problem.train().len(),
        unidentifiable: sol.unidentifiable.len(),
        validation,
    };
    (m, detail)
}

fn solve_timed(problem: Problem, config: &MethodConfig) -> (Result<Solution, String>, f64) {
    let t = Instant::now();
    let r = solve(problem, config.method, &config.solve, &mut |_, _| {}).map_err(|e| e.to_string());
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

/// Simulates `cell` for every seed (in parallel), then solves each session with every
/// configuration of `methods`, one solve at a time so that times are not inflated by
/// each other (the paper-style solver uses every core itself), and runs the validation
/// move with each solution. `honesty_of` names the configuration whose covariance
/// honesty is measured.
pub fn run_cell(
    cell: &CellOptions,
    seeds: &[u64],
    methods: &[MethodConfig],
    honesty_of: Option<&str>,
    progress: &dyn Fn(&str),
) -> Result<CellResults, RunError> {
    progress(&format!("simulating {} seeds", seeds.len()));
    let cells = par_with_progress(
        seeds.to_vec(),
        |seed| {
            (
                cell.simulate(seed)
                    .map_err(|source| RunError::Simulate { seed, source }),
                format!("seed {seed}: cell simulated"),
            )
        },
        progress,
    )
    .into_iter()
    .collect::<Result<Vec<_>, _>>()?;
    let mut runs: Vec<Vec<RunRecord>> = vec![Vec::new(); methods.len()];
    let mut honesty_rows = Vec::new();
    let mut figures = FigureData {
        seed: seeds.first().copied(),
        methods: Vec::new(),
    };
    for (&seed, (world, problem)) in seeds.iter().zip(&cells) {
        for (k, config) in methods.iter().enumerate() {
            let (sol, ms) = solve_timed(problem.clone(), config);
            let rec = match sol {
                Ok(sol) => {
                    let (m, detail) = metrics(world, &sol, ms, Some((seed, cell.noise_px)));
                    progress(&format!(
                        "seed {seed}: {:<12} 2D {:.3} px, 3D {:.3} mm, point-in-camera {:.3} mm, {:.0} ms",
                        config.name,
                        m.err2d_px.mean,
                        m.err3d_mm.mean,
                        m.point_in_camera_mm.mean,
                        ms
                    ));
                    if honesty_of == Some(config.name.as_str())
                        && let Some((observed, predicted)) = honesty(world, &sol)
                    {
                        honesty_rows.push((seed, observed, predicted));
                    }
                    if Some(seed) == figures.seed {
                        figures.methods.push(MethodDetail {
                            method: config.name.clone(),
                            detail,
                        });
                    }
                    RunRecord {
                        seed,
                        metrics: Some(m),
                        error: None,
                    }
                }
                Err(e) => {
                    progress(&format!("seed {seed}: {:<12} failed: {e}", config.name));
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
    Ok(CellResults {
        methods: methods
            .iter()
            .zip(runs)
            .map(|(m, runs)| MethodResult {
                method: m.name.clone(),
                aggregate: Aggregate::of(&runs),
                runs,
            })
            .collect(),
        honesty: honesty_of.map(|name| HonestyResult::of(name, honesty_rows)),
        figures,
    })
}

/// Which sweep a job belongs to.
#[derive(Debug, Clone, Copy)]
enum SweepKind {
    Noise,
    Kinematic,
    Placements,
    Poses,
}

/// The cell of one sweep point: `base` with the swept value set to `x`.
fn sweep_cell(base: &CellOptions, kind: SweepKind, x: f64) -> CellOptions {
    let mut cell = base.clone();
    match kind {
        SweepKind::Noise => cell.noise_px = x,
        SweepKind::Kinematic => {
            cell.world.length_sigma *= x;
            cell.world.twist_sigma *= x;
            cell.world.zero_sigma *= x;
        }
        SweepKind::Placements => cell.world.placements = x as usize,
        SweepKind::Poses => cell.poses = x as usize,
    }
    cell
}

/// The sensitivity sweeps, each varying one thing of `cell` (without depth images or
/// tracker measurements, which `method` does not use), solved with `method` for the
/// first `opts.sweep_seeds` seeds, in parallel.
fn run_sweeps(
    opts: &ExperimentOptions,
    cell: &CellOptions,
    method: &MethodConfig,
    progress: &dyn Fn(&str),
) -> Vec<Sweep> {
    let s = &opts.sweeps;
    let base = CellOptions {
        test_poses: opts.sweep_test_poses,
        tracker_poses: 0,
        depth: None,
        ..cell.clone()
    };
    let w = &base.world;
    let defs: Vec<(SweepKind, &'static str, &'static str, String, Vec<f64>)> = vec![
        (
            SweepKind::Noise,
            "noise",
            "Sweep: corner noise",
            "corner noise σ (px)".into(),
            s.noise_px.clone(),
        ),
        (
            SweepKind::Kinematic,
            "kinematic_error",
            "Sweep: kinematic error magnitude",
            format!(
                "× default length/twist/zero sigmas ({} mm, {}°, {}°)",
                fmt::setting(w.length_sigma * 1e3),
                fmt::setting(w.twist_sigma.to_degrees()),
                fmt::setting(w.zero_sigma.to_degrees())
            ),
            s.kinematic_scale.clone(),
        ),
        (
            SweepKind::Placements,
            "placements",
            "Sweep: number of placements",
            "board placements".into(),
            s.placements.iter().map(|&p| p as f64).collect(),
        ),
        (
            SweepKind::Poses,
            "poses",
            "Sweep: poses per placement",
            "training poses per placement".into(),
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
            let r = sweep_cell(&base, defs[d].0, x)
                .simulate(seed)
                .map_err(|e| e.to_string())
                .and_then(|(world, problem)| {
                    let (sol, ms) = solve_timed(problem, method);
                    Ok(metrics(&world, &sol?, ms, None).0)
                });
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            let msg = match &r {
                Ok(m) => format!(
                    "sweep {n}/{total}: {} = {x} seed {seed}: {} point-in-camera {:.3} mm",
                    defs[d].1, method.name, m.point_in_camera_mm.mean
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
    defs.into_iter()
        .enumerate()
        .map(|(d, (_, name, title, x_label, xs))| Sweep {
            name,
            title,
            x_label,
            method: method.name.clone(),
            points: xs
                .iter()
                .enumerate()
                .map(|(p, &x)| {
                    let runs: Vec<(u64, &Result<RunMetrics, String>)> = results
                        .iter()
                        .filter(|r| r.0 == d && r.1 == p)
                        .map(|r| (r.2, &r.3))
                        .collect();
                    SweepPoint::of(x, &runs)
                })
                .collect(),
        })
        .collect()
}

/// The solve-time sweep: for each of `opts.timing_poses`, a session of `cell` with that
/// many training poses per placement (first seed), solved by each of `methods` one at
/// a time.
fn run_solve_times(
    opts: &ExperimentOptions,
    cell: &CellOptions,
    methods: &[MethodConfig],
    progress: &dyn Fn(&str),
) -> Vec<SolveTimePoint> {
    let mut out = Vec::new();
    for &poses in &opts.timing_poses {
        // Two test poses per placement: only the solve is timed.
        let session = CellOptions {
            poses,
            test_poses: 2,
            tracker_poses: 0,
            depth: None,
            ..cell.clone()
        }
        .simulate(opts.first_seed);
        for config in methods {
            let mut point = SolveTimePoint {
                method: config.name.clone(),
                poses_per_placement: poses,
                images: cell.world.placements * poses,
                time_ms: None,
                error: None,
            };
            match &session {
                Ok((_, problem)) => {
                    point.images = problem.train().len();
                    match solve_timed(problem.clone(), config) {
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
                    fmt::time(*ms)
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

/// Runs the experiments on `cell` (the main cell, usually
/// [`ExperimentOptions::main_cell`]): every seed and configuration of `methods.main`
/// with the covariance honesty of `methods.honesty`, then the sweeps and the
/// solve-time sweep, each varying `cell`, and the planner's curve. `progress` gets one
/// line per finished step (it is called on the calling thread).
pub fn run_experiments(
    opts: &ExperimentOptions,
    cell: &CellOptions,
    methods: &Methods,
    progress: &dyn Fn(&str),
) -> Result<ExperimentResults, RunError> {
    opts.validate()?;
    validate_cell(cell)?;
    let t0 = Instant::now();
    let seeds = opts.seed_list();
    let main = run_cell(
        cell,
        &seeds,
        &methods.main,
        methods.honesty.as_deref(),
        progress,
    )?;
    let sweeps = run_sweeps(opts, cell, &methods.sweep, progress);
    let solve_times = run_solve_times(opts, cell, &methods.timing, progress);
    let planner_curve = if opts.planner_trials > 0 {
        progress("planner: observability-driven vs random pose selection");
        let curve_opts = CurveOptions {
            trials: opts.planner_trials,
            seed: opts.first_seed,
            counts: if opts.quick {
                vec![6, 10, 20]
            } else {
                CurveOptions::default().counts
            },
            ..Default::default()
        };
        Some(observability_curve(&curve_opts).map_err(RunError::Planner)?)
    } else {
        None
    };
    Ok(ExperimentResults {
        armcal_version: env!("CARGO_PKG_VERSION"),
        options: opts.clone(),
        cell: cell.clone(),
        seeds,
        threads: rayon::current_num_threads(),
        elapsed_s: t0.elapsed().as_secs_f64(),
        methods: main.methods,
        sweeps,
        solve_times,
        figures: main.figures,
        honesty: main.honesty.unwrap_or_default(),
        planner_curve,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::Method;
    use crate::experiments::options::SweepOptions;
    use crate::sim::WorldOptions;

    /// The runner solves the cell it is given, not the one the options describe: a
    /// small cell (2 placements x 3 poses, no depth, no tracker) where the options say
    /// 6 x 7, in the main runs, the sweeps and the solve-time sweep.
    #[test]
    fn runs_the_cell_it_is_given() {
        let opts = ExperimentOptions {
            seeds: 1,
            first_seed: 5,
            sweep_seeds: 1,
            sweep_test_poses: 2,
            sweeps: SweepOptions {
                noise_px: vec![0.3],
                kinematic_scale: vec![1.0],
                placements: vec![2],
                poses: vec![3],
            },
            planner_trials: 0,
            timing_poses: vec![4],
            ..ExperimentOptions::default()
        };
        let cell = CellOptions {
            world: WorldOptions {
                placements: 2,
                ..WorldOptions::default()
            },
            poses: 3,
            test_poses: 2,
            noise_px: 0.3,
            tracker_poses: 0,
            depth: None,
        };
        let ba = MethodConfig::standard(Method::Ba);
        let methods = Methods {
            main: vec![MethodConfig::standard(Method::HandEye), ba.clone()],
            honesty: None,
            sweep: ba.clone(),
            timing: vec![ba],
        };
        let r = run_experiments(&opts, &cell, &methods, &|_| {}).unwrap();
        assert_eq!(r.cell.world.placements, 2);
        assert_eq!(r.methods.len(), 2);
        for m in &r.methods {
            let run = &m.runs[0];
            let metrics = run.metrics.as_ref().unwrap_or_else(|| panic!("{run:?}"));
            // A solver may set aside a capture it cannot use; the options' cell would
            // give up to 6 x 7.
            let n = metrics.train_captures;
            assert!((2 * 3 - 2..=2 * 3).contains(&n), "{}: {n}", m.method);
        }
        // The solve-time sweep varies the poses of the given cell's 2 placements.
        assert_eq!(r.solve_times.len(), 1);
        assert_eq!(r.solve_times[0].images, 2 * 4, "{:?}", r.solve_times);
        // The noise sweep's one point is the given cell at 0.3 px: it solved.
        let noise = r.sweeps.iter().find(|s| s.name == "noise").unwrap();
        assert_eq!(noise.points[0].pic_mean_mm.len(), 1, "{:?}", noise.points);
        // Honesty not asked for: none measured.
        assert!(r.honesty.per_seed.is_empty() && r.honesty.method.is_empty());
        // A cell the runner cannot use is refused before anything runs.
        let bad = CellOptions {
            poses: 1,
            ..cell.clone()
        };
        assert!(matches!(
            run_experiments(&opts, &bad, &methods, &|_| {}),
            Err(RunError::Options(_))
        ));
    }
}
