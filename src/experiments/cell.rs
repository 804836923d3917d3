//! The simulated cell of the experiments, at the corner level (no rendering, for
//! speed): sessions of true corners plus Gaussian noise ([`corner_problem`], and on an
//! arm with a real arm's error sources [`imperfect_corner_problem`]), the two
//! inputs the corner-level simulation does not make (depth images and laser-tracker
//! measurements, [`CellOptions::simulate`]), the approach validation move
//! ([`validation_moves`]), and the comparisons of a solution with the ground truth.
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

use crate::calib::{
    CameraArm, DepthImage, Observation, Problem, Solution, TrackerMeasurement,
    predicted_point_in_camera_rms_mm, truth_metrics,
};
use crate::dataset::Split;
use crate::geometry::Pose;
use crate::kinematics::fk;
use crate::sim::{ArmImperfections, ArmSession, DepthModel, World, WorldError, WorldOptions};
use crate::validation::{
    ApproachOffsets, approach_offsets, board_in_camera, camera_measured_offsets, locate_board,
    plan_approach,
};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::Arc;

/// A simulated session at the corner level: true corners plus Gaussian noise.
pub fn corner_problem(
    opts: &WorldOptions,
    seed: u64,
    poses: usize,
    test_poses: usize,
    noise_px: f64,
) -> Result<(World, Problem), WorldError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let world = World::new(opts, &mut rng)?;
    let noise =
        Normal::new(0.0, noise_px.max(0.0)).map_err(|e| WorldError::Options(e.to_string()))?;
    let mut observations = Vec::new();
    for p in 0..world.boards.len() {
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..poses + test_poses {
            let q = world.sample_view(p, prev.as_deref(), &mut rng)?;
            prev = Some(q.clone());
            let truth = world.project_corners(&q, p)?.unwrap_or_default();
            let corners = truth
                .iter()
                .map(|c| [c[0] + noise.sample(&mut rng), c[1] + noise.sample(&mut rng)])
                .collect();
            observations.push(Observation {
                id: format!("p{p}-{k:03}"),
                placement: p,
                split: if k < poses { Split::Train } else { Split::Test },
                joints: Some(q),
                flange_pose: None,
                corners,
                depth: None,
                reversed: false,
            });
        }
    }
    let problem = Problem {
        model: world.model.clone(),
        board: world.board,
        image: world.image,
        observations,
        placements: world.boards.len(),
        object_points: world.board.object_points(),
        tracker: Vec::new(),
        payload: Default::default(),
    };
    Ok((world, problem))
}

/// A corner-level session on an arm with a real arm's error sources: the corners are
/// projected from each capture's true flange pose at the exposure while the problem
/// carries the joints the controller reported. Returns the world, the problem and, per
/// observation, that true `t_base_ee` (for [`crate::calib::truth_metrics_at`]). The world and the
/// poses are those of [`corner_problem`] with the same seed; the arm's draws come from
/// a stream of their own.
pub fn imperfect_corner_problem(
    opts: &WorldOptions,
    seed: u64,
    poses: usize,
    test_poses: usize,
    noise_px: f64,
    arm: &ArmImperfections,
) -> Result<(World, Problem, Vec<Option<Pose>>), WorldError> {
    /// Seconds between captures (a move, settling, the exposure).
    const CAPTURE_INTERVAL_S: f64 = 8.0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let world = World::new(opts, &mut rng)?;
    let mut arm_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1a2b_3c4d_5e6f_7081);
    let arm = arm.draw(&world.model, &mut arm_rng)?;
    let mut session = ArmSession::new(&arm, &world.model.home);
    let noise =
        Normal::new(0.0, noise_px.max(0.0)).map_err(|e| WorldError::Options(e.to_string()))?;
    let (mut observations, mut true_poses) = (Vec::new(), Vec::new());
    for p in 0..world.boards.len() {
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..poses + test_poses {
            let q = world.sample_view(p, prev.as_deref(), &mut rng)?;
            prev = Some(q.clone());
            let t = observations.len() as f64 * CAPTURE_INTERVAL_S;
            let shot = session.capture(&world.true_mdh, &q, t, &mut arm_rng)?;
            let Some(truth) = world.project_corners_at(&shot.t_base_ee, p) else {
                continue;
            };
            let corners = truth
                .iter()
                .map(|c| [c[0] + noise.sample(&mut rng), c[1] + noise.sample(&mut rng)])
                .collect();
            observations.push(Observation {
                id: format!("p{p}-{k:03}"),
                placement: p,
                split: if k < poses { Split::Train } else { Split::Test },
                joints: Some(shot.reported),
                flange_pose: None,
                corners,
                depth: None,
                reversed: false,
            });
            true_poses.push(Some(shot.t_base_ee));
        }
    }
    let problem = Problem {
        model: world.model.clone(),
        board: world.board,
        image: world.image,
        observations,
        placements: world.boards.len(),
        object_points: world.board.object_points(),
        tracker: Vec::new(),
        payload: arm
            .options
            .compliance
            .as_ref()
            .map(|c| c.payload)
            .unwrap_or_default(),
    };
    Ok((world, problem, true_poses))
}

/// A simulated cell and the session taken in it: what a second cell (another robot,
/// other error magnitudes, other noise) changes.
#[derive(Debug, Clone)]
pub struct CellOptions {
    /// The world: robot, board placements, true kinematic error, board, image.
    pub world: WorldOptions,
    /// Training poses per placement.
    pub poses: usize,
    /// Test poses per placement.
    pub test_poses: usize,
    /// Corner noise σ, px.
    pub noise_px: f64,
    /// Laser-tracker measurements added to the session (0 = none).
    pub tracker_poses: usize,
    /// Depth noise of the training images' depth images; `None` = no depth images.
    pub depth: Option<DepthModel>,
}

impl CellOptions {
    /// The session of `seed` (see [`corner_problem`]), with depth images and tracker
    /// measurements as asked. These come from a separate random stream, so they do not
    /// change the session itself: the same seed gives the same corners with or without.
    pub fn simulate(&self, seed: u64) -> Result<(World, Problem), WorldError> {
        let (world, mut problem) = corner_problem(
            &self.world,
            seed,
            self.poses,
            self.test_poses,
            self.noise_px,
        )?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_d397_7a3c_11e5);
        if let Some(model) = &self.depth {
            add_depth(&world, model, &mut problem, &mut rng)?;
        }
        if self.tracker_poses > 0 {
            problem.tracker = simulate_tracker(&world, self.tracker_poses, &mut rng)?;
        }
        Ok((world, problem))
    }
}

/// Adds a synthetic depth image to every training observation (see the module docs).
fn add_depth(
    world: &World,
    model: &DepthModel,
    problem: &mut Problem,
    rng: &mut ChaCha8Rng,
) -> Result<(), WorldError> {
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
        let mut img = DepthImage::new(w, h);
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

/// The world's true camera-arm model.
pub fn true_model(world: &World) -> CameraArm {
    let mut mdh = world.model.nominal.clone();
    mdh.rows = world.true_mdh.rows.clone();
    CameraArm {
        mdh,
        t_ee_cam: world.t_ee_cam,
        intrinsics: world.intrinsics,
        sag: None,
    }
}

/// A solution's camera-arm model.
pub fn solved_model(sol: &Solution) -> CameraArm {
    CameraArm {
        mdh: sol.state.mdh.clone(),
        t_ee_cam: sol.state.t_ee_cam,
        intrinsics: sol.state.intrinsics,
        sag: sol.sag(),
    }
}

/// Observed RMS of the true point-in-camera error over the test pairs (mm) and the
/// covariance-predicted RMS over the same pairs (mm).
pub fn honesty(world: &World, sol: &Solution) -> Option<(f64, f64)> {
    let tm = truth_metrics(&sol.problem, &solved_model(sol), &true_model(world));
    let test: Vec<Vec<f64>> = sol
        .problem
        .test()
        .iter()
        .filter_map(|&o| sol.problem.observations[o].joints.clone())
        .collect();
    let predicted = predicted_point_in_camera_rms_mm(sol, &test)?;
    Some((tm.point_in_camera_mm.rmse, predicted))
}

/// Tool centre of the simulated cell in the flange frame (Franka Hand's TCP), metres.
pub const SIM_TOOL_IN_EE: [f64; 3] = [0.0, 0.0, 0.1034];

/// One simulated validation move (paper Fig. 7) at one placement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ValidationSample {
    /// Placement approached.
    pub placement: usize,
    /// True offsets of the tool centre at the end pose; `None` if the move failed.
    pub truth: Option<ApproachOffsets>,
    /// Offsets as the camera sees them at the end pose, where it sees the whole board.
    pub camera: Option<ApproachOffsets>,
    /// Why the move could not be made.
    pub error: Option<String>,
}

/// The approach validation move at every placement of a simulated cell, planned with
/// `cal` and executed on the true kinematics: locate the board from one random view
/// (corners with Gaussian noise `noise_px`), plan a collision-checked move putting the
/// tool centre `standoff_m` above its origin along the normal, and measure where the
/// tool centre really ended up relative to the true board.
pub fn validation_moves(
    world: &World,
    cal: &CameraArm,
    seed: u64,
    noise_px: f64,
    standoff_m: f64,
) -> Vec<ValidationSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7a11_da7e_5c30_0001);
    let noise = Normal::new(0.0, noise_px.max(0.0)).ok();
    let tool = Vector3::from(SIM_TOOL_IN_EE);
    let checker = crate::validation::approach_checker(&world.model, world.table_z);
    let noisy = |c: Vec<[f64; 2]>, rng: &mut ChaCha8Rng| -> Vec<[f64; 2]> {
        c.into_iter()
            .map(|p| match &noise {
                Some(n) => [p[0] + n.sample(rng), p[1] + n.sample(rng)],
                None => p,
            })
            .collect()
    };
    (0..world.boards.len())
        .map(|p| {
            let mut sample = ValidationSample {
                placement: p,
                truth: None,
                camera: None,
                error: None,
            };
            let run = (|| -> Result<(Option<ApproachOffsets>, ApproachOffsets), String> {
                let q0 = world
                    .sample_view(p, None, &mut rng)
                    .map_err(|e| e.to_string())?;
                let corners = world
                    .project_corners(&q0, p)
                    .map_err(|e| e.to_string())?
                    .ok_or("the seed view does not show the board")?;
                let corners = noisy(corners, &mut rng);
                let board =
                    locate_board(cal, &world.board, &q0, &corners).map_err(|e| e.to_string())?;
                let plan = plan_approach(
                    &world.model,
                    cal,
                    &board,
                    &q0,
                    &tool,
                    standoff_m,
                    checker.as_ref(),
                )
                .map_err(|e| e.to_string())?;
                let t_base_ee = fk(&world.true_mdh, &plan.joints).map_err(|e| e.to_string())?;
                let reached = t_base_ee * Point3::from(tool);
                let truth = approach_offsets(&world.boards[p], standoff_m, &reached.coords);
                let camera = match world.project_corners(&plan.joints, p) {
                    Ok(Some(c)) => {
                        let c = noisy(c, &mut rng);
                        board_in_camera(cal, &world.board, &c)
                            .ok()
                            .map(|t| camera_measured_offsets(cal, &t, &tool, standoff_m))
                    }
                    _ => None,
                };
                Ok((camera, truth))
            })();
            match run {
                Ok((camera, truth)) => {
                    sample.truth = Some(truth);
                    sample.camera = camera;
                }
                Err(e) => sample.error = Some(e),
            }
            sample
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{Method, SolveOptions, solve};
    use crate::experiments::paper::STANDOFF_M;

    /// Recovery of a seeded truth within a few reported σ, and the covariance-predicted
    /// point-in-camera error agreeing with the observed one (one seed: a loose factor 2
    /// here; the 20-seed ratio is a benchmark).
    #[test]
    fn ba_recovers_truth_within_reported_uncertainty() {
        let (world, problem) = corner_problem(&WorldOptions::default(), 7, 7, 5, 0.2).unwrap();
        let sol = solve(
            problem,
            Method::Ba,
            &SolveOptions::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let (observed, predicted) = honesty(&world, &sol).unwrap();
        assert!(observed < 3.0, "point-in-camera RMS {observed} mm");
        assert!(
            observed / predicted > 0.5 && observed / predicted < 2.0,
            "observed {observed} predicted {predicted}"
        );
        // Intrinsics are gauge-free: each within 4 reported σ.
        let cov = sol.covariance.as_ref().unwrap();
        for (k, name) in crate::camera_model::INTRINSIC_NAMES.iter().enumerate() {
            let c = sol.layout.intr_cols[k].unwrap();
            let err = sol.state.intrinsics.to_array()[k] - world.intrinsics.to_array()[k];
            assert!(
                err.abs() < 4.0 * cov.std(c),
                "{name}: error {err} vs σ {}",
                cov.std(c)
            );
        }
        // Hand-eye is far worse with nominal kinematics.
        let (_, problem) = corner_problem(&WorldOptions::default(), 7, 7, 5, 0.2).unwrap();
        let he = solve(
            problem,
            Method::HandEye,
            &SolveOptions::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let he_err = truth_metrics(&he.problem, &solved_model(&he), &true_model(&world))
            .point_in_camera_mm
            .mean;
        let ba_err = truth_metrics(&sol.problem, &solved_model(&sol), &true_model(&world))
            .point_in_camera_mm
            .mean;
        assert!(
            he_err > 5.0 * ba_err,
            "hand-eye {he_err} mm vs ba {ba_err} mm"
        );
    }

    /// The paper's Fig. 7 in simulation: with the full calibration the tool centre
    /// lands within 0.5 mm of the board's normal line at every placement; with
    /// hand-eye calibration on nominal kinematics it misses by millimetres.
    #[test]
    fn validation_move_full_calibration_on_the_normal_line() {
        let (world, problem) = corner_problem(&WorldOptions::default(), 11, 7, 3, 0.2).unwrap();
        let opts = SolveOptions::default();
        let ba = solve(problem.clone(), Method::Ba, &opts, &mut |_, _| {}).unwrap();
        let he = solve(problem, Method::HandEye, &opts, &mut |_, _| {}).unwrap();
        let worst = |sol: &Solution| {
            let runs = validation_moves(&world, &solved_model(sol), 11, 0.2, STANDOFF_M);
            // A board near the edge of the reach may have no straight-down approach;
            // that is reported, not hidden.
            let done: Vec<ApproachOffsets> = runs.iter().filter_map(|r| r.truth).collect();
            assert!(done.len() >= 4, "{runs:?}");
            for t in &done {
                assert!((t.height_mm - STANDOFF_M * 1e3).abs() < 5.0, "{t:?}");
            }
            done.iter().map(|t| t.from_normal_mm).fold(0.0f64, f64::max)
        };
        let (ba_worst, he_worst) = (worst(&ba), worst(&he));
        assert!(
            ba_worst < 0.5,
            "ba worst {ba_worst} mm from the normal line"
        );
        assert!(
            he_worst > 2.0 * ba_worst && he_worst > 1.0,
            "hand-eye {he_worst} mm vs ba {ba_worst} mm"
        );
    }
}
