//! Simulation experiment: true point-in-camera error against the number of poses, for
//! random selection and for observability-driven selection from the same candidates.
//!
//! Per trial: a random [`World`] with one board placement; the planner samples a pool
//! of feasible candidates under the nominal estimates (the first-round situation),
//! keeping those whose true view also shows the whole board; a held-out set of them is
//! the test split. The greedy D-optimal order (at the nominal estimate) and a random
//! order of the rest are cut at each pose count; the corners seen there (truth plus
//! Gaussian noise, the same noise for the same pose in both orders) are calibrated by
//! [`Method::Ba`] and scored by [`truth_metrics`]' point-in-camera RMSE on the test
//! split (mm).

use super::observability::{InformationModel, greedy_select};
use super::plan::{PlanError, PlanRequest, prepare, sample_candidates};
use crate::calib::{CameraArm, Method, Problem, SolveOptions, solve, truth_metrics};
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, Split};
use crate::sim::{World, WorldError, WorldOptions};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// A usable candidate: joints, predicted corners, noisy true corners.
type Usable = (Vec<f64>, Vec<[f64; 2]>, Vec<[f64; 2]>);

/// Settings of the experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveOptions {
    /// Robot model name.
    pub robot: String,
    /// Independent simulated worlds.
    pub trials: usize,
    /// Seed of trial 0 (trial k uses `seed + k`).
    pub seed: u64,
    /// Pose counts to evaluate, increasing.
    pub counts: Vec<usize>,
    /// Candidate pool to select from (at least the largest count).
    pub pool: usize,
    /// Held-out test poses.
    pub test_poses: usize,
    /// Corner noise, pixels (standard deviation per coordinate).
    pub noise_px: f64,
}

impl Default for CurveOptions {
    fn default() -> Self {
        Self {
            robot: "panda".into(),
            trials: 10,
            seed: 1,
            counts: vec![5, 6, 8, 10, 12, 16, 20, 25, 30],
            pool: 60,
            test_poses: 15,
            noise_px: 0.5,
        }
    }
}

/// Errors of the experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Bad settings.
    #[error("experiment option {option}: {reason}")]
    Options {
        /// Field.
        option: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// World creation.
    #[error(transparent)]
    World(#[from] WorldError),
    /// Planning.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Too few candidates with a truly complete view.
    #[error("trial {trial}: only {found} usable candidates, {needed} needed")]
    TooFewCandidates {
        /// Trial.
        trial: usize,
        /// Found.
        found: usize,
        /// Needed.
        needed: usize,
    },
}

/// One point of the curves.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Training poses.
    pub poses: usize,
    /// Mean over trials of the point-in-camera RMSE with random selection, mm.
    pub random_mm: f64,
    /// The same with observability-driven selection, mm.
    pub observability_mm: f64,
    /// Median over trials, random, mm.
    pub random_median_mm: f64,
    /// Median over trials, observability, mm.
    pub observability_median_mm: f64,
    /// Per-trial values, random, mm (NaN where the solve failed).
    pub random_trials_mm: Vec<f64>,
    /// Per-trial values, observability, mm.
    pub observability_trials_mm: Vec<f64>,
    /// Random poses needed for this point's median observability error (linear
    /// interpolation on the median random curve; `None` if random never gets there).
    pub random_poses_for_same_error: Option<f64>,
}

/// The experiment's result.
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// Robot.
    pub robot: String,
    /// Trials run.
    pub trials: usize,
    /// Mean point-in-camera RMSE of the nominal model, mm.
    pub nominal_mm: f64,
    /// Points, by increasing pose count.
    pub points: Vec<CurvePoint>,
}

fn median(v: &[f64]) -> f64 {
    let mut ok: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if ok.is_empty() {
        return f64::NAN;
    }
    ok.sort_by(f64::total_cmp);
    let m = ok.len() / 2;
    if ok.len() % 2 == 1 {
        ok[m]
    } else {
        0.5 * (ok[m - 1] + ok[m])
    }
}

fn mean(v: &[f64]) -> f64 {
    let ok: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if ok.is_empty() {
        f64::NAN
    } else {
        ok.iter().sum::<f64>() / ok.len() as f64
    }
}

/// Pose count at which a decreasing curve `(n, e)` reaches `target` (interpolated).
fn poses_for(curve: &[(usize, f64)], target: f64) -> Option<f64> {
    if let Some(&(n, e)) = curve.first()
        && e <= target
    {
        return Some(n as f64);
    }
    curve.windows(2).find_map(|w| {
        let ((n0, e0), (n1, e1)) = (w[0], w[1]);
        (e1 <= target && e0 > target)
            .then(|| n0 as f64 + (n1 - n0) as f64 * (e0 - target) / (e0 - e1))
    })
}

/// A request for one placement of a simulated world under the nominal estimates (what
/// a first planning round knows): nominal kinematics, hand-eye and intrinsics, the true
/// board pose standing in for its estimate.
pub fn request_for_world(
    world: &World,
    placement: usize,
    count: usize,
) -> Result<PlanRequest, PlanError> {
    let mut req = PlanRequest::nominal(&world.model.name, world.boards[placement], count)?;
    req.model = world.model.clone();
    req.estimate.mdh = world.model.nominal.clone();
    req.estimate.t_ee_cam = world.t_ee_cam_nominal;
    req.estimate.intrinsics = world.intrinsics_nominal;
    req.image = world.image;
    req.board = world.board;
    req.environment.table_z = Some(world.table_z);
    Ok(req)
}

/// Runs the experiment (seconds to minutes in release: one BA solve per count, order
/// and trial).
pub fn observability_curve(opts: &CurveOptions) -> Result<Curve, ExperimentError> {
    let max_count = opts.counts.iter().copied().max().unwrap_or(0);
    if opts.counts.is_empty() || opts.counts.iter().any(|&c| c < 4) {
        return Err(ExperimentError::Options {
            option: "counts",
            reason: "need at least one count, each at least 4 (hand-eye initialisation)".into(),
        });
    }
    if opts.pool < max_count || opts.trials == 0 || opts.test_poses < 2 {
        return Err(ExperimentError::Options {
            option: "pool",
            reason: format!(
                "pool {} must cover the largest count {max_count}, with at least 1 trial and 2 test poses",
                opts.pool
            ),
        });
    }
    let mut random = vec![Vec::new(); opts.counts.len()];
    let mut observ = vec![Vec::new(); opts.counts.len()];
    let mut nominal = Vec::new();
    for trial in 0..opts.trials {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed.wrapping_add(trial as u64));
        let world = World::new(
            &WorldOptions {
                robot: opts.robot.clone(),
                placements: 1,
                ..WorldOptions::default()
            },
            &mut rng,
        )?;
        let req = request_for_world(&world, 0, max_count)?;
        let prepared = prepare(&req)?;
        let want = opts.pool + opts.test_poses;
        let (cands, _, _) = sample_candidates(&prepared, want * 3 / 2, want * 60, &mut rng);
        let (w, h) = (world.image.width as f64, world.image.height as f64);
        // Keep candidates whose true view shows the whole board, with their noisy corners.
        let noise = |rng: &mut ChaCha8Rng| -> f64 {
            // Box-Muller: one standard normal draw.
            let u1: f64 = rng.random_range(f64::EPSILON..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut usable: Vec<Usable> = Vec::new();
        for c in cands {
            let Ok(Some(px)) = world.project_corners(&c.joints, 0) else {
                continue;
            };
            if px
                .iter()
                .all(|p| p[0] >= 0.0 && p[0] <= w - 1.0 && p[1] >= 0.0 && p[1] <= h - 1.0)
            {
                let noisy = px
                    .iter()
                    .map(|p| {
                        [
                            p[0] + opts.noise_px * noise(&mut rng),
                            p[1] + opts.noise_px * noise(&mut rng),
                        ]
                    })
                    .collect();
                usable.push((c.joints, c.view.corners_px, noisy));
            }
            if usable.len() == want {
                break;
            }
        }
        if usable.len() < want {
            return Err(ExperimentError::TooFewCandidates {
                trial,
                found: usable.len(),
                needed: want,
            });
        }
        usable.shuffle(&mut rng);
        let test: Vec<_> = usable.split_off(opts.pool);
        let im = InformationModel::new(
            &world.model,
            &world.model.nominal,
            &world.t_ee_cam_nominal,
            &world.intrinsics_nominal,
            world.board,
            world.image,
            &world.boards[0],
            &req.options.prior,
        );
        let views: Vec<_> = usable.iter().map(|u| (u.0.clone(), u.1.clone())).collect();
        let infos = im.information(&views);
        let greedy: Vec<usize> = greedy_select(&infos, None, max_count, &|_, _| true)
            .into_iter()
            .map(|g| g.0)
            .collect();
        let shuffled: Vec<usize> = (0..usable.len()).collect(); // already shuffled
        let truth = CameraArm {
            mdh: world.true_mdh.clone(),
            t_ee_cam: world.t_ee_cam,
            intrinsics: world.intrinsics,
            sag: None,
        };
        let run = |train: &[usize]| -> f64 {
            let mut captures = Vec::new();
            let mut corners = Vec::new();
            let rows = train
                .iter()
                .map(|&i| (&usable[i], Split::Train))
                .chain(test.iter().map(|t| (t, Split::Test)));
            for (k, (u, split)) in rows.enumerate() {
                captures.push(Capture {
                    id: format!("c{k}"),
                    placement: 0,
                    split,
                    joints: Some(u.0.clone()),
                    flange_pose: None,
                    image: format!("c{k}.png"),
                    depth: None,
                    corners: Some(u.2.clone()),
                });
                corners.push(Some(u.2.clone()));
            }
            let ds = Dataset {
                format: DATASET_FORMAT.into(),
                robot: world.model.name.clone(),
                board: world.board,
                camera: world.image,
                nominal: None,
                payload: None,
                captures,
            };
            let (problem, _) = Problem::from_dataset(&ds, world.model.clone(), corners);
            let so = SolveOptions {
                nominal_intrinsics: Some(world.intrinsics_nominal),
                nominal_hand_eye: Some(world.t_ee_cam_nominal),
                ..SolveOptions::default()
            };
            match solve(problem, Method::Ba, &so, &mut |_, _| {}) {
                Ok(sol) => {
                    let est = CameraArm {
                        mdh: sol.state.mdh.clone(),
                        t_ee_cam: sol.state.t_ee_cam,
                        intrinsics: sol.state.intrinsics,
                        sag: sol.sag(),
                    };
                    truth_metrics(&sol.problem, &est, &truth)
                        .point_in_camera_mm
                        .rmse
                }
                Err(_) => f64::NAN,
            }
        };
        for (k, &n) in opts.counts.iter().enumerate() {
            random[k].push(run(&shuffled[..n]));
            observ[k].push(run(&greedy[..n.min(greedy.len())]));
        }
        // Nominal model on the same test split.
        let ds_problem = {
            let captures: Vec<Capture> = test
                .iter()
                .enumerate()
                .map(|(k, t)| Capture {
                    id: format!("t{k}"),
                    placement: 0,
                    split: if k < 2 { Split::Train } else { Split::Test },
                    joints: Some(t.0.clone()),
                    flange_pose: None,
                    image: format!("t{k}.png"),
                    depth: None,
                    corners: Some(t.2.clone()),
                })
                .collect();
            let corners = captures.iter().map(|c| c.corners.clone()).collect();
            let ds = Dataset {
                format: DATASET_FORMAT.into(),
                robot: world.model.name.clone(),
                board: world.board,
                camera: world.image,
                nominal: None,
                payload: None,
                captures,
            };
            Problem::from_dataset(&ds, world.model.clone(), corners).0
        };
        let nom = CameraArm {
            mdh: world.model.nominal.clone(),
            t_ee_cam: world.t_ee_cam_nominal,
            intrinsics: world.intrinsics_nominal,
            sag: None,
        };
        nominal.push(
            truth_metrics(&ds_problem, &nom, &truth)
                .point_in_camera_mm
                .rmse,
        );
    }
    let random_curve: Vec<(usize, f64)> = opts
        .counts
        .iter()
        .zip(&random)
        .map(|(&n, v)| (n, median(v)))
        .collect();
    let points = opts
        .counts
        .iter()
        .enumerate()
        .map(|(k, &n)| {
            let o = median(&observ[k]);
            CurvePoint {
                poses: n,
                random_mm: mean(&random[k]),
                observability_mm: mean(&observ[k]),
                random_median_mm: random_curve[k].1,
                observability_median_mm: o,
                random_trials_mm: random[k].clone(),
                observability_trials_mm: observ[k].clone(),
                random_poses_for_same_error: poses_for(&random_curve, o),
            }
        })
        .collect();
    Ok(Curve {
        robot: opts.robot.clone(),
        trials: opts.trials,
        nominal_mm: mean(&nominal),
        points,
    })
}

/// The curve as a text table.
pub fn format_curve(c: &Curve) -> String {
    let mut s = format!(
        "point-in-camera RMSE (mm) over {} trials, robot {}; nominal model {:.3} mm\nposes  random mean/median  observability mean/median  random poses for same median error\n",
        c.trials, c.robot, c.nominal_mm
    );
    for p in &c.points {
        s.push_str(&format!(
            "{:5}  {:8.3} {:8.3}  {:12.3} {:12.3}  {}\n",
            p.poses,
            p.random_mm,
            p.random_median_mm,
            p.observability_mm,
            p.observability_median_mm,
            p.random_poses_for_same_error
                .map_or_else(|| "> max".to_string(), |n| format!("{n:.1}"))
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_the_pose_count() {
        let c = [(5, 4.0), (10, 2.0), (20, 1.0)];
        assert_eq!(poses_for(&c, 5.0), Some(5.0));
        assert_eq!(poses_for(&c, 3.0), Some(7.5));
        assert_eq!(poses_for(&c, 1.5), Some(15.0));
        assert_eq!(poses_for(&c, 0.5), None);
    }

    #[test]
    fn rejects_bad_settings() {
        let o = CurveOptions {
            counts: vec![3],
            ..CurveOptions::default()
        };
        assert!(matches!(
            observability_curve(&o),
            Err(ExperimentError::Options {
                option: "counts",
                ..
            })
        ));
    }
}
