//! The solve pipeline shared by all methods: initialise, lay out parameters, fix
//! what the data cannot identify, optimise with a robust loss, reject outliers,
//! re-check identifiability at the solution, and compute the covariance.

use super::covariance::Covariance;
use super::identify::{Unidentifiable, find_unidentifiable};
use super::init::{InitError, initialize, refine_intrinsics_from_images};
use super::lm::minimize;
use super::method::{Method, Outlier, Solution, SolveError, SolveOptions, Timings};
use super::model_check::{
    ModelCheck, POSE_DROP_P, POSE_FLAG_P, PoseOutlier, chi2_sf, held_out_fit, pose_statistics,
    verdict,
};
use super::noise::variance_components;
use super::pose_error::{NoiseLevels, RobotNoise, RobotSigma, prior_weight};
use super::problem::{Loss, Problem, Skipped, ba_evaluate, ba_evaluate_with};
use super::state::{Blocks, Layout, State};
use nalgebra::Vector6;
use std::cell::RefCell;
use std::time::Instant;

fn matches_name(pattern: &str, name: &str) -> bool {
    match pattern.strip_suffix('*') {
        Some(prefix) => name.starts_with(prefix),
        None => pattern == name,
    }
}

fn rms(res: &super::problem::Residuals) -> f64 {
    let (s, n) = res
        .iter()
        .flatten()
        .flatten()
        .fold((0.0, 0usize), |a, r| (a.0 + r.norm_squared(), a.1 + 2));
    if n == 0 { 0.0 } else { (s / n as f64).sqrt() }
}

/// Solves a problem with a method.
pub fn solve(
    mut problem: Problem,
    method: Method,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Solution, SolveError> {
    if method.needs_joints() && !problem.has_joints() {
        return Err(SolveError::Unsupported(format!(
            "method '{}' calibrates kinematics and needs joint angles, but this dataset has flange poses only: use hand-eye or hand-eye-closed-form",
            method.name()
        )));
    }
    if matches!(
        method,
        Method::PaperSmall | Method::PaperMedium | Method::PaperFull | Method::Rgbd
    ) {
        return super::paper::solve_paper(problem, method, opts, progress);
    }
    if method == Method::Tracker {
        if problem.tracker.is_empty() {
            return Err(SolveError::Unsupported(
                "method 'tracker' needs laser-tracker measurements (tracker.csv in the dataset)"
                    .into(),
            ));
        }
        let ts = super::tracker::calibrate_from_tracker(
            &problem.model.nominal,
            &problem.tracker,
            &opts.lm,
            opts.identifiability_tolerance,
        )
        .map_err(|e| SolveError::Unsupported(e.to_string()))?;
        let with_kinematics = SolveOptions {
            kinematics: Some(ts.mdh.clone()),
            ..opts.clone()
        };
        let mut sol = solve(problem, Method::HandEye, &with_kinematics, progress)?;
        sol.method = Method::Tracker;
        for p in &mut sol.layout.params {
            if matches!(p.id, super::state::ParamId::Kin(..)) {
                p.fixed_reason = Some(format!(
                    "from the laser-tracker calibration ({} measurements, RMS {:.3} mm)",
                    sol.problem.tracker.len(),
                    ts.rms_mm
                ));
            }
        }
        sol.unidentifiable.extend(ts.unidentifiable);
        return Ok(sol);
    }
    let t0 = Instant::now();
    let (mut state, mut skipped) = initialize(
        &mut problem,
        opts.nominal_intrinsics,
        opts.nominal_hand_eye,
        opts.kinematics.as_ref(),
    )?;
    // With pose errors modelled, the starting intrinsics come from the images alone, so
    // that the robot's pose errors do not pull them before those errors are estimated.
    // (Exact-pose solves keep their start, and with it the golden optimum.)
    if opts.robot_noise.models_pose_error()
        && opts.nominal_intrinsics.is_none()
        && !problem.train().is_empty()
    {
        refine_intrinsics_from_images(&problem, &mut state);
    }
    let init_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let train = problem.train();
    if train.is_empty() {
        return Err(SolveError::Unsupported(
            "no usable training captures".into(),
        ));
    }
    let n_corners = problem.object_points.len();
    let mut mask = vec![vec![true; n_corners]; problem.observations.len()];
    if let Method::HandEyeClosedForm(variant) = method {
        state.t_ee_cam = super::init::closed_form_hand_eye(&problem, &state, variant)
            .map_err(InitError::from)?;
        let layout = Layout::new(&state.mdh, problem.placements, 0, Blocks::NONE, &|_| None);
        let (_, res) = ba_evaluate(&problem, &train, &state, &layout, Loss::None, &mask, false);
        let r = rms(&res);
        return Ok(Solution {
            method,
            state,
            layout,
            problem,
            mask,
            skipped,
            outliers: vec![],
            unidentifiable: vec![],
            covariance: None,
            rms_px: (r, r),
            lm: None,
            timings: Timings {
                init_ms,
                solve_ms: t1.elapsed().as_secs_f64() * 1e3,
            },
            correlations: vec![],
            noise: None,
            noise_estimated: false,
            model_check: None,
        });
    }
    let blocks = Blocks {
        kinematics: method == Method::Ba,
        ..Blocks::BA
    };
    let mut layout = Layout::new(&state.mdh, problem.placements, 0, blocks, &|_| None);
    for pat in opts.fix.iter().chain(&opts.free) {
        if !layout.params.iter().any(|p| matches_name(pat, &p.name)) {
            return Err(SolveError::UnknownParameter(pat.clone()));
        }
    }
    for p in &mut layout.params {
        if p.fixed_reason.is_none() && opts.fix.iter().any(|f| matches_name(f, &p.name)) {
            p.fixed_reason = Some("fixed by the user".into());
        }
    }
    layout.reindex();
    let mut unidentifiable = Vec::new();
    // Fixes what the normal matrix `jtj` (over the layout's current free columns)
    // shows unidentifiable; true if it fixed anything.
    let fix_unidentifiable =
        |layout: &mut Layout, jtj: &nalgebra::DMatrix<f64>, found: &mut Vec<Unidentifiable>| {
            let bad = find_unidentifiable(jtj, layout, opts.identifiability_tolerance);
            let mut any = false;
            for (idx, u) in bad {
                // A user may insist on freeing a parameter; it then stays free (and its
                // standard deviation shows what that costs).
                if opts.free.iter().any(|f| matches_name(f, &u.name)) {
                    continue;
                }
                layout.fix(idx, u.reason.clone());
                found.push(u);
                any = true;
            }
            layout.reindex();
            any
        };
    // One unweighted evaluation with the Jacobian serves the identifiability check and
    // the initial RMS (residuals do not depend on the loss).
    let (lin0, res0) = ba_evaluate(&problem, &train, &state, &layout, Loss::None, &mask, true);
    let rms0 = rms(&res0);
    fix_unidentifiable(&mut layout, &lin0.jtj, &mut unidentifiable);
    // Pose errors per capture (errors in variables), for the methods whose objective
    // is this likelihood; the paper's methods keep their own.
    let pose_errors = opts.robot_noise.models_pose_error();
    let mut noise = NoiseLevels {
        pixel_px: opts.pixel_sigma_px,
        robot: match opts.robot_noise {
            RobotNoise::Exact => None,
            RobotNoise::Fixed(s) => Some(s),
            // A starting guess; the variance-component iteration below moves it.
            RobotNoise::Estimate { .. } => Some(RobotSigma::from_mm_deg(0.3, 0.03)),
        },
    };
    if pose_errors {
        state.pose_errors = vec![Vector6::zeros(); problem.observations.len()];
    }
    let prior = |n: &NoiseLevels| n.robot.map(|r| prior_weight(&r, n.pixel_px));
    let intrinsics_prior = IntrinsicsPrior {
        prior: opts.intrinsics_prior.zip(opts.nominal_intrinsics),
    };
    // Rounds of optimisation, outlier rejection, identifiability and (when estimated)
    // noise levels: three with exact poses, more while the noise estimate moves.
    let max_rounds = if matches!(opts.robot_noise, RobotNoise::Estimate { .. }) {
        MAX_NOISE_ROUNDS
    } else {
        3
    };
    let mut report;
    let mut outliers = Vec::new();
    let mut pose_outliers: Vec<PoseOutlier> = Vec::new();
    let mut train = train;
    // The whole solve, again after leaving out a capture whose robot pose is off far
    // beyond the others (see `model_check`).
    let (res, eval_s, covariance) = 'solve: loop {
        let mut round = 0;
        let (lin, res, eval_s) = loop {
            let w = prior(&noise);
            // The eliminated pose-error blocks of the last linearisation: `apply` turns a
            // global step into each capture's pose-error step with them.
            let schur = RefCell::new(Vec::new());
            let lin = |s: &State| {
                let mut e = ba_evaluate_with(
                    &problem,
                    &train,
                    s,
                    &layout,
                    opts.loss,
                    &mask,
                    true,
                    w.as_ref(),
                );
                *schur.borrow_mut() = e.schur;
                intrinsics_prior.add(&mut e.lin, s, &layout, noise.pixel_px);
                e.lin
            };
            let cost = |s: &State| {
                ba_evaluate_with(
                    &problem,
                    &train,
                    s,
                    &layout,
                    opts.loss,
                    &mask,
                    false,
                    w.as_ref(),
                )
                .lin
                .cost
                    + intrinsics_prior.cost(s, noise.pixel_px)
            };
            let apply = |s: &State, d: &nalgebra::DVector<f64>| {
                let mut next = layout.apply(s, d);
                for b in schur.borrow().iter() {
                    next.pose_errors[b.observation] += b.step(d);
                }
                next
            };
            let (s, rep) = minimize(state.clone(), &lin, &cost, &apply, &opts.lm, progress);
            if !rep.final_cost.is_finite() || !s.intrinsics.to_array().iter().all(|v| v.is_finite())
            {
                return Err(SolveError::Diverged(format!("cost {}", rep.final_cost)));
            }
            state = s;
            report = rep;
            // Unweighted normal equations and residuals at the solution: the outlier test,
            // the identifiability re-check, the noise estimate and, if none of them
            // changes anything, the covariance.
            let mut eval_s = ba_evaluate_with(
                &problem,
                &train,
                &state,
                &layout,
                Loss::None,
                &mask,
                true,
                w.as_ref(),
            );
            intrinsics_prior.add(&mut eval_s.lin, &state, &layout, noise.pixel_px);
            if round + 1 == max_rounds {
                break (eval_s.lin.clone(), eval_s.residuals.clone(), eval_s);
            }
            round += 1;
            let mut noise_moved = false;
            if let (RobotNoise::Estimate { floor }, Some(w)) = (opts.robot_noise, w.as_ref()) {
                let (sq, coords) = pixel_sums(&eval_s.residuals);
                if let Some(vc) = variance_components(
                    &eval_s.lin.jtj,
                    &eval_s.schur,
                    w,
                    &state.pose_errors,
                    sq,
                    coords,
                ) {
                    let next = with_floor(vc.levels, floor);
                    noise_moved = relative_change(&noise, &next) > NOISE_TOLERANCE;
                    noise = next;
                }
            }
            // Outliers: residuals beyond k robust sigmas.
            let res = &eval_s.residuals;
            let mut norms: Vec<f64> = res.iter().flatten().flatten().map(|r| r.norm()).collect();
            norms.sort_by(f64::total_cmp);
            let median = norms.get(norms.len() / 2).copied().unwrap_or(0.0);
            // The median of a 2D Gaussian residual's norm is 1.1774 σ (Rayleigh).
            let threshold = (opts.outlier_sigma * median / 1.1774).max(opts.outlier_min_px);
            let mut changed = false;
            for &o in &train {
                for (k, r) in res[o].iter().enumerate() {
                    if let Some(r) = r
                        && r.norm() > threshold
                    {
                        mask[o][k] = false;
                        changed = true;
                        outliers.push(Outlier {
                            capture: problem.observations[o].id.clone(),
                            corner: k,
                            residual_px: r.norm(),
                        });
                    }
                }
            }
            let newly_unidentifiable = if changed {
                // The mask changed: identifiability is judged on the corners that remain.
                let (lin_m, _) =
                    ba_evaluate(&problem, &train, &state, &layout, Loss::None, &mask, true);
                fix_unidentifiable(&mut layout, &lin_m.jtj, &mut unidentifiable)
            } else {
                fix_unidentifiable(&mut layout, &eval_s.lin.jtj, &mut unidentifiable)
            };
            if !changed && !newly_unidentifiable && !noise_moved {
                break (eval_s.lin.clone(), eval_s.residuals.clone(), eval_s);
            }
        };
        // With pose errors the residual sum of the variance factor includes the prior's
        // part: E[Σ|r|² + Σ ξᵀPξ] = σ_px² (2 corners − free globals).
        let m = res.iter().flatten().flatten().count() * 2;
        let sq: f64 = res
            .iter()
            .flatten()
            .flatten()
            .map(|r| r.norm_squared())
            .sum::<f64>()
            + 2.0 * eval_s.prior_cost;
        let covariance = Covariance::new(&lin.jtj, sq, m);
        if let (true, Some(cov), Some(r)) = (pose_errors, &covariance, noise.robot)
            && pose_outliers.len() < MAX_POSE_DROPS
        {
            let stats = pose_statistics(&state.pose_errors, &eval_s.schur, cov, &r, noise.pixel_px);
            let tested = stats.len() as f64;
            if let Some(&(o, t, mm, deg)) = stats.iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
                let p = (chi2_sf(t, 6.0) * tested).min(1.0);
                let placement = problem.observations[o].placement;
                let left_in_placement = train
                    .iter()
                    .filter(|&&i| problem.observations[i].placement == placement)
                    .count();
                if p < POSE_DROP_P && left_in_placement > 2 {
                    let id = problem.observations[o].id.clone();
                    skipped.push(Skipped {
                    id: id.clone(),
                    reason: format!(
                        "its robot pose is off by {mm:.2} mm / {deg:.3}° where the others are off by about {:.2} mm / {:.3}° (p = {p:.1e}): a frame taken while the arm still moved, or a wrong joint reading",
                        r.mm(),
                        r.deg()
                    ),
                });
                    pose_outliers.push(PoseOutlier {
                        capture: id,
                        mm,
                        deg,
                        statistic: t,
                        p_value: p,
                        left_out: true,
                    });
                    remove_observation(&mut problem, &mut state, &mut mask, o);
                    train = problem.train();
                    continue 'solve;
                }
            }
        }
        break 'solve (res, eval_s, covariance);
    };
    // Captures whose pose stands out without being left out.
    if let (true, Some(cov), Some(r)) = (pose_errors, &covariance, noise.robot) {
        let stats = pose_statistics(&state.pose_errors, &eval_s.schur, cov, &r, noise.pixel_px);
        let tested = stats.len() as f64;
        for (o, t, mm, deg) in stats {
            let p = (chi2_sf(t, 6.0) * tested).min(1.0);
            if p < POSE_FLAG_P {
                pose_outliers.push(PoseOutlier {
                    capture: problem.observations[o].id.clone(),
                    mm,
                    deg,
                    statistic: t,
                    p_value: p,
                    left_out: false,
                });
            }
        }
    }
    let correlations = covariance
        .as_ref()
        .map(|c| c.strongest(&layout, 5))
        .unwrap_or_default();
    let rms1 = rms(&res);
    // The pixel noise the solution implies (the variance factor), as reported.
    if let Some(c) = &covariance {
        noise.pixel_px = c.sigma2.sqrt();
    }
    let train_captures = train.len();
    let mut sol = Solution {
        method,
        state,
        layout,
        problem,
        mask,
        skipped,
        outliers,
        unidentifiable,
        covariance,
        rms_px: (rms0, rms1),
        lm: Some(report),
        timings: Timings {
            init_ms,
            solve_ms: 0.0,
        },
        correlations,
        noise: Some(noise),
        noise_estimated: matches!(opts.robot_noise, RobotNoise::Estimate { .. }),
        model_check: None,
    };
    let held_out = held_out_fit(
        &sol.problem,
        &sol.state,
        &sol.layout,
        sol.covariance.as_ref(),
        sol.noise,
    );
    let (v, reasons) = verdict(
        held_out.as_ref(),
        &pose_outliers,
        sol.noise.as_ref(),
        train_captures,
    );
    sol.model_check = Some(ModelCheck {
        verdict: v,
        reasons,
        held_out,
        pose_outliers,
    });
    sol.timings.solve_ms = t1.elapsed().as_secs_f64() * 1e3;
    Ok(sol)
}

/// A Gaussian prior on the intrinsics (known intrinsics that may still move), as
/// pseudo-observations in the pixel-unit cost: `½ σ_px² Σ ((k − k₀)/σ_k)²`.
struct IntrinsicsPrior {
    prior: Option<([f64; 9], crate::camera_model::Intrinsics)>,
}

impl IntrinsicsPrior {
    fn terms(&self, s: &State, pixel_px: f64) -> Vec<(usize, f64, f64)> {
        let Some((sigma, k0)) = &self.prior else {
            return Vec::new();
        };
        let (k, k0) = (s.intrinsics.to_array(), k0.to_array());
        (0..9)
            .map(|i| (i, (pixel_px / sigma[i]).powi(2), k[i] - k0[i]))
            .collect()
    }
    fn cost(&self, s: &State, pixel_px: f64) -> f64 {
        self.terms(s, pixel_px)
            .iter()
            .map(|(_, w, d)| 0.5 * w * d * d)
            .sum()
    }
    fn add(&self, lin: &mut super::lm::Linearization, s: &State, layout: &Layout, pixel_px: f64) {
        for (i, w, d) in self.terms(s, pixel_px) {
            lin.cost += 0.5 * w * d * d;
            if let Some(c) = layout.intr_cols[i]
                && c < lin.jtr.len()
            {
                lin.jtj[(c, c)] += w;
                lin.jtr[c] += w * d;
            }
        }
    }
}

/// Most captures a solve leaves out for their robot pose.
const MAX_POSE_DROPS: usize = 3;

/// Removes observation `o` from the problem and every per-observation vector.
fn remove_observation(
    problem: &mut Problem,
    state: &mut State,
    mask: &mut Vec<Vec<bool>>,
    o: usize,
) {
    problem.observations.remove(o);
    mask.remove(o);
    if o < state.pose_errors.len() {
        state.pose_errors.remove(o);
    }
    if o < state.image_poses.len() {
        state.image_poses.remove(o);
    }
}

/// Most rounds of a solve that estimates the noise levels (each a warm-started
/// optimisation; the iteration usually settles in 4-8).
const MAX_NOISE_ROUNDS: usize = 30;
/// Relative change of every noise level below which the estimate has settled.
const NOISE_TOLERANCE: f64 = 1e-3;

/// Sum of squared pixel residuals and the number of coordinates.
fn pixel_sums(res: &super::problem::Residuals) -> (f64, usize) {
    res.iter()
        .flatten()
        .flatten()
        .fold((0.0, 0), |a, r| (a.0 + r.norm_squared(), a.1 + 2))
}

fn with_floor(mut n: NoiseLevels, floor: RobotSigma) -> NoiseLevels {
    n.pixel_px = n.pixel_px.max(MIN_PIXEL_SIGMA_PX);
    if let Some(r) = &mut n.robot {
        r.translation_m = r.translation_m.max(floor.translation_m);
        r.rotation_rad = r.rotation_rad.max(floor.rotation_rad);
    }
    n
}

/// Smallest pixel noise an estimate may take (a perfect simulation's corners).
const MIN_PIXEL_SIGMA_PX: f64 = 1e-4;

fn relative_change(a: &NoiseLevels, b: &NoiseLevels) -> f64 {
    let rel = |x: f64, y: f64| ((x - y) / x.max(1e-300)).abs();
    let mut m = rel(a.pixel_px, b.pixel_px);
    if let (Some(x), Some(y)) = (a.robot, b.robot) {
        m = m
            .max(rel(x.translation_m, y.translation_m))
            .max(rel(x.rotation_rad, y.rotation_rad));
    }
    m
}
