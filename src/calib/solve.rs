//! The solve pipeline shared by all methods: initialise, lay out parameters, fix
//! what the data cannot identify, optimise with a robust loss, reject outliers,
//! re-check identifiability at the solution, and compute the covariance.
//!
//! About 620 lines of code; the rest of the file is its unit tests.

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
    // that the robot's pose errors do not pull them before those errors are estimated;
    // the closed-form hand-eye never refines them, so it gets them too (making it the
    // two-step method: camera calibration from the images, then AX = XB). (Exact-pose
    // solves keep their start, and with it the golden optimum.)
    if (opts.robot_noise.models_pose_error() || matches!(method, Method::HandEyeClosedForm(_)))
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
        compliance: opts.compliance
            && method == Method::Ba
            && problem.model.inertials.is_some()
            && problem.has_joints(),
        ..Blocks::BA
    };
    let mut layout = Layout::new(&state.mdh, problem.placements, 0, blocks, &|_| None);
    if blocks.compliance {
        state.compliance = vec![0.0; state.mdh.joints()];
    }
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
        // A compliance the data do not show (within COMPLIANCE_MIN_T standard deviations
        // of a rigid joint) costs accuracy on a stiff arm for nothing: fixed rigid, and
        // the rest solved again.
        if let Some(cov) = &covariance {
            let mut weak = insignificant_compliances(&layout, &state, cov);
            // As with identifiability, a parameter the user frees stays free.
            weak.retain(|(idx, _, _)| {
                !opts
                    .free
                    .iter()
                    .any(|f| matches_name(f, &layout.params[*idx].name))
            });
            if !weak.is_empty() {
                for (idx, j, reason) in weak {
                    if let Some(c) = state.compliance.get_mut(j) {
                        *c = 0.0;
                    }
                    layout.fix(idx, reason);
                }
                layout.reindex();
                continue 'solve;
            }
        }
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

/// A free joint compliance whose estimate lies within this many standard deviations of
/// zero is not significant (a Wald test at about the 0.3 % level per joint).
pub const COMPLIANCE_MIN_T: f64 = 3.0;

/// Free compliance parameters that are not significant at the solution: `(layout
/// index, joint, reason)`.
fn insignificant_compliances(
    layout: &Layout,
    state: &State,
    cov: &Covariance,
) -> Vec<(usize, usize, String)> {
    layout
        .params
        .iter()
        .enumerate()
        .filter_map(|(idx, p)| {
            let (super::state::ParamId::Compliance(j), Some(c)) = (p.id, p.column) else {
                return None;
            };
            let value = state.compliance.get(j).copied().unwrap_or(0.0);
            let std = cov.std(c);
            let t = value.abs() / std.max(1e-300);
            (t < COMPLIANCE_MIN_T).then(|| {
                (
                    idx,
                    j,
                    format!(
                        "held rigid: the data show no significant compliance ({:.1} ± {:.1} µrad/Nm, under {COMPLIANCE_MIN_T} standard deviations from 0)",
                        value * 1e6,
                        std * 1e6
                    ),
                )
            })
        })
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{ParamId, ParamInfo};
    use crate::experiments::corner_problem;
    use crate::kinematics::Mdh;
    use crate::sim::WorldOptions;

    /// The default simulated Panda cell (seed 1): true corners plus 0.2 px noise, 7
    /// training poses per placement, no test poses.
    fn problem() -> Problem {
        corner_problem(&WorldOptions::default(), 1, 7, 0, 0.2)
            .expect("simulate the cell")
            .1
    }

    fn ba(problem: Problem, opts: &SolveOptions) -> Result<Solution, SolveError> {
        solve(problem, Method::Ba, opts, &mut |_, _| {})
    }

    fn param<'a>(sol: &'a Solution, name: &str) -> &'a ParamInfo {
        sol.layout
            .params
            .iter()
            .find(|p| p.name == name)
            .unwrap_or_else(|| panic!("no parameter {name}"))
    }

    /// Kinematic parameter `name`'s value in `mdh`.
    fn kin(sol: &Solution, mdh: &Mdh, name: &str) -> f64 {
        match param(sol, name).id {
            ParamId::Kin(row, kind) => mdh.rows[row].get(kind),
            other => panic!("{name} is not kinematic: {other:?}"),
        }
    }

    #[test]
    fn fixed_parameters_stay_at_their_start_and_say_why() {
        let p = problem();
        let nominal = p.model.nominal.clone();
        let clean = ba(p.clone(), &SolveOptions::default()).expect("ba");
        let opts = SolveOptions {
            fix: vec!["joint3.d".into(), "joint4.*".into()],
            ..SolveOptions::default()
        };
        let sol = ba(p, &opts).expect("ba with --fix");
        let mut named: Vec<String> = sol
            .layout
            .params
            .iter()
            .filter(|p| p.name.starts_with("joint4."))
            .map(|p| p.name.clone())
            .collect();
        assert!(named.len() >= 4, "joint4.* matched {named:?}");
        named.push("joint3.d".into());
        for name in &named {
            let info = param(&sol, name);
            assert_eq!(
                info.fixed_reason.as_deref(),
                Some("fixed by the user"),
                "{name}"
            );
            assert_eq!(info.column, None, "{name} has a column");
            assert_eq!(
                kin(&sol, &sol.state.mdh, name),
                kin(&sol, &nominal, name),
                "{name} moved from its start"
            );
            // Free, the data moves it: holding it is the option's doing.
            assert_ne!(
                kin(&clean, &clean.state.mdh, name),
                kin(&clean, &nominal, name),
                "{name} does not move when free"
            );
        }
        // A parameter the patterns do not name stays free and moves.
        let other = param(&sol, "joint3.theta");
        assert!(other.fixed_reason.is_none() && other.column.is_some());
        assert_ne!(
            kin(&sol, &sol.state.mdh, "joint3.theta"),
            kin(&sol, &nominal, "joint3.theta")
        );
    }

    #[test]
    fn a_named_free_parameter_stays_free_although_unidentifiable() {
        let p = problem();
        let clean = ba(p.clone(), &SolveOptions::default()).expect("ba");
        let name = "joint7.theta";
        assert!(
            clean.unidentifiable.iter().any(|u| u.name == name),
            "{name} must be one the check fixes"
        );
        assert!(param(&clean, name).fixed_reason.is_some());
        let opts = SolveOptions {
            free: vec![name.into()],
            ..SolveOptions::default()
        };
        let sol = ba(p, &opts).expect("ba with --free");
        let info = param(&sol, name);
        assert!(
            info.fixed_reason.is_none() && info.column.is_some(),
            "{info:?}"
        );
        assert!(!sol.unidentifiable.iter().any(|u| u.name == name));
        // The check still fixes the others it found.
        for u in clean.unidentifiable.iter().filter(|u| u.name != name) {
            assert!(
                param(&sol, &u.name).fixed_reason.is_some(),
                "{} became free",
                u.name
            );
        }
        // A redundant direction changes no prediction: the fit is as good.
        assert!(
            (sol.rms_px.1 - clean.rms_px.1).abs() < 1e-3,
            "{} vs {} px",
            sol.rms_px.1,
            clean.rms_px.1
        );
    }

    #[test]
    fn unknown_parameter_names_are_refused() {
        let p = problem();
        for (fix, free, unknown) in [
            (vec!["joint3.d", "joint9.d"], vec![], "joint9.d"),
            (vec!["camera.*"], vec![], "camera.*"),
            (vec![], vec!["hand_eye.tx", "handeye.tx"], "handeye.tx"),
        ] {
            let opts = SolveOptions {
                fix: fix.iter().map(|s| s.to_string()).collect(),
                free: free.iter().map(|s| s.to_string()).collect(),
                ..SolveOptions::default()
            };
            match ba(p.clone(), &opts) {
                Err(SolveError::UnknownParameter(name)) => assert_eq!(name, unknown),
                other => panic!("{fix:?} {free:?}: {:?}", other.map(|s| s.rms_px)),
            }
        }
    }

    /// Worst difference of two solutions: intrinsics (px, or unitless for distortion),
    /// hand-eye translation (mm).
    fn difference(a: &Solution, b: &Solution) -> (f64, f64) {
        let (ka, kb) = (a.state.intrinsics.to_array(), b.state.intrinsics.to_array());
        let intr = ka
            .iter()
            .zip(&kb)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        let he = (a.state.t_ee_cam.translation.vector - b.state.t_ee_cam.translation.vector).norm()
            * 1e3;
        (intr, he)
    }

    #[test]
    fn ba_recovers_a_known_joint_compliance() {
        // The cell's corners projected from an arm whose joints sag by exactly the
        // model's c ⊙ τ(q): with --compliance, ba finds c on every joint gravity loads
        // and fits the corners to their noise; rigid, it cannot.
        let (world, mut p) =
            corner_problem(&WorldOptions::default(), 1, 7, 0, 0.0).expect("simulate");
        p.payload = crate::kinematics::gravity::Payload {
            mass_kg: 1.2,
            com_m: [0.03, -0.01, 0.07],
        };
        // About 2e4 Nm/rad on the big joints, 5e3 on the wrist.
        let truth = [0.0, 5e-5, 6e-5, 5e-5, 2e-4, 2e-4, 2e-4];
        for o in 0..p.observations.len() {
            let q = p.observations[o].joints.clone().expect("joints");
            let t = crate::kinematics::fk(&world.true_mdh, &p.deflected_joints(&q, &truth))
                .expect("fk");
            p.observations[o].corners = world
                .project_corners_at(&t, p.observations[o].placement)
                .expect("in view");
        }
        let rigid = ba(p.clone(), &SolveOptions::default()).expect("rigid ba");
        let opts = SolveOptions {
            compliance: true,
            ..SolveOptions::default()
        };
        let sol = ba(p, &opts).expect("ba with compliance");
        assert_eq!(sol.state.compliance.len(), 7);
        // Joint 1 turns about the vertical: gravity never loads it.
        let j1 = param(&sol, "joint1.compliance");
        assert!(j1.column.is_none(), "joint 1: {:?}", j1.fixed_reason);
        for (j, want) in truth.iter().enumerate().skip(1) {
            let got = sol.state.compliance[j];
            assert!(
                (got - want).abs() < 0.02 * want,
                "joint {}: {got:e} rad/Nm, truth {want:e}",
                j + 1
            );
        }
        assert!(sol.rms_px.1 < 1e-3, "with compliance {} px", sol.rms_px.1);
        assert!(
            rigid.rms_px.1 > 20.0 * sol.rms_px.1.max(1e-4),
            "rigid {} px",
            rigid.rms_px.1
        );
        // calibration.json carries it, and the payload it was computed with.
        let cal = super::super::Calibration::from_solution(&sol);
        assert_eq!(cal.compliance, sol.state.compliance);
        assert_eq!(cal.payload.map(|p| p.mass_kg), Some(1.2));
    }

    #[test]
    fn a_rigid_arm_keeps_its_rigid_optimum_with_compliance_on() {
        // On the exact arm no compliance is significant: every joint is held rigid with
        // the reason, and the solve lands where the rigid solve does.
        let p = problem();
        let rigid = ba(p.clone(), &SolveOptions::default()).expect("rigid ba");
        let opts = SolveOptions {
            compliance: true,
            ..SolveOptions::default()
        };
        let sol = ba(p, &opts).expect("ba with compliance");
        for j in 2..=7 {
            let info = param(&sol, &format!("joint{j}.compliance"));
            assert!(
                info.fixed_reason
                    .as_deref()
                    .is_some_and(|r| r.starts_with("held rigid")),
                "joint {j}: {:?}",
                info.fixed_reason
            );
        }
        assert!(sol.state.compliance.iter().all(|c| *c == 0.0));
        let (intr, he) = difference(&sol, &rigid);
        // Different paths to the same optimum: equal to the optimiser's tolerance.
        assert!(
            intr < 1e-3 && he < 1e-3,
            "intrinsics {intr}, hand-eye {he} mm"
        );
    }

    #[test]
    fn outlier_rounds_reject_corrupted_corners_and_keep_the_solution() {
        let p = problem();
        let clean = ba(p.clone(), &SolveOptions::default()).expect("ba");
        assert!(clean.outliers.is_empty(), "{:?}", clean.outliers);
        // A few corners far off, as a mis-detected corner or a reflection gives.
        let mut bad = p;
        let corrupt = [(0, 5), (3, 17), (10, 30), (21, 0), (33, 34)];
        for (i, &(o, k)) in corrupt.iter().enumerate() {
            let c = &mut bad.observations[o].corners[k];
            c[0] += 12.0 + 4.0 * i as f64;
            c[1] -= 9.0;
        }
        let mut want: Vec<(String, usize)> = corrupt
            .iter()
            .map(|&(o, k)| (bad.observations[o].id.clone(), k))
            .collect();
        want.sort();
        let sol = ba(bad.clone(), &SolveOptions::default()).expect("ba");
        let mut got: Vec<(String, usize)> = sol
            .outliers
            .iter()
            .map(|o| (o.capture.clone(), o.corner))
            .collect();
        got.sort();
        assert_eq!(got, want, "rejected corners");
        assert!(sol.outliers.iter().all(|o| o.residual_px > 5.0));
        for o in &sol.outliers {
            let i = sol
                .problem
                .observations
                .iter()
                .position(|ob| ob.id == o.capture)
                .expect("the outlier's capture");
            assert!(
                !sol.mask[i][o.corner],
                "{} corner {} still used",
                o.capture, o.corner
            );
        }
        let (intr, he) = difference(&sol, &clean);
        // Without the rejection (plain least squares) the same corners pull it away.
        let plain = SolveOptions {
            loss: Loss::None,
            outlier_sigma: f64::INFINITY,
            ..SolveOptions::default()
        };
        let pulled = ba(bad, &plain).expect("ba without rejection");
        assert!(pulled.outliers.is_empty());
        let (intr_p, he_p) = difference(&pulled, &clean);
        // Rejected, the five corners leave the estimate where the clean data put it, up
        // to what losing five of ~1500 corners changes; kept, they move it far more.
        let seen = format!("rejected: {intr} px, {he} mm; kept: {intr_p} px, {he_p} mm");
        assert!(intr < 0.15 && he < 0.02, "{seen}");
        assert!(intr_p > 3.0 * intr, "{seen}");
        assert!(
            (sol.rms_px.1 - clean.rms_px.1).abs() < 0.01,
            "{} vs {} px",
            sol.rms_px.1,
            clean.rms_px.1
        );
    }
}
