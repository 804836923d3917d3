//! `armcal sim dataset`: a simulated session written in the dataset format.

use super::imperfect::{ArmImperfections, ArmSession, PoseError, SOURCES};
use super::render::{DepthModel, RenderOptions, render_board, render_depth};
use super::world::{World, WorldError, WorldOptions, project_points};
use crate::dataset::{
    Capture, CaptureTruth, DATASET_FORMAT, Dataset, DatasetError, Split, StagedDir, TrackerTruth,
    Truth,
};
use crate::geometry::pose_to_rows;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimDatasetOptions {
    /// World (robot, placements, camera).
    pub world: WorldOptions,
    /// Seed of everything.
    pub seed: u64,
    /// Training poses per placement.
    pub poses: usize,
    /// Test poses per placement.
    pub test_poses: usize,
    /// If set, also write simulated corners (truth + Gaussian noise of this σ, px).
    pub corner_noise_px: Option<f64>,
    /// Write depth images (D435 error model).
    pub depth: bool,
    /// Laser-tracker measurements to simulate (0 = none).
    pub tracker_poses: usize,
    /// Image look.
    pub render: RenderOptions,
    /// Error sources of the arm ([`ArmImperfections::ideal`]: none).
    pub arm: ArmImperfections,
    /// Seconds from one capture to the next in the simulated session (its clock drives
    /// the links' warm-up).
    pub capture_interval_s: f64,
}

impl Default for SimDatasetOptions {
    /// The ideal cell: an exact arm and the renderer's default look.
    fn default() -> Self {
        Self {
            world: WorldOptions::default(),
            seed: 0,
            poses: 7,
            test_poses: 10,
            corner_noise_px: None,
            depth: false,
            tracker_poses: 0,
            render: RenderOptions::default(),
            arm: ArmImperfections::ideal(),
            capture_interval_s: 8.0,
        }
    }
}

/// Stream of the arm's random draws, apart from the world's: an ideal and an imperfect
/// dataset of one seed share the world and the arm poses.
const ARM_STREAM: u64 = 0xa3e1_5eed_0000_0007;

/// Errors of dataset simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// World problem.
    #[error(transparent)]
    World(#[from] WorldError),
    /// Writing problem.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Image encoding failure.
    #[error("encoding {what}: {reason}")]
    Encode {
        /// File.
        what: String,
        /// Cause.
        reason: String,
    },
    /// Bad option.
    #[error("{0}")]
    Options(String),
}

fn png<P: image::PixelWithColorType, C: std::ops::Deref<Target = [P::Subpixel]>>(
    img: &image::ImageBuffer<P, C>,
    what: &str,
) -> Result<Vec<u8>, SimError>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| SimError::Encode {
            what: what.into(),
            reason: e.to_string(),
        })?;
    Ok(buf.into_inner())
}

/// Simulates a session and writes `dataset.json`, images, optional depth and
/// `tracker.csv`, and `truth.json` to `out` atomically. `progress(done, total)` is
/// called after each image.
pub fn write_dataset(
    out: &Path,
    opts: &SimDatasetOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<(World, Dataset), SimError> {
    if opts.poses == 0 {
        return Err(SimError::Options("--poses must be at least 1".into()));
    }
    if let Some(s) = opts.corner_noise_px
        && (!(s >= 0.0) || !s.is_finite())
    {
        return Err(SimError::Options(format!(
            "--noise-px must be a non-negative number, got {s}"
        )));
    }
    if !(opts.capture_interval_s >= 0.0 && opts.capture_interval_s.is_finite()) {
        return Err(SimError::Options(format!(
            "capture interval {} s must be finite and >= 0",
            opts.capture_interval_s
        )));
    }
    let staged = StagedDir::new(out)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let world = World::new(&opts.world, &mut rng)?;
    let mut arm_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ ARM_STREAM);
    let arm = opts
        .arm
        .draw(&world.model, &mut arm_rng)
        .map_err(WorldError::from)?;
    let mut session = ArmSession::new(&arm, &world.model.home);
    let mut truths = Vec::new();
    let mut sums = vec![(0.0, 0.0); SOURCES.len() + 1];
    let mut captures = Vec::new();
    let per_placement = opts.poses + opts.test_poses;
    let total = per_placement * world.boards.len();
    let mut done = 0;
    for p in 0..world.boards.len() {
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..per_placement {
            let q = world.sample_view(p, prev.as_deref(), &mut rng)?;
            prev = Some(q.clone());
            let shot = session
                .capture(
                    &world.true_mdh,
                    &q,
                    done as f64 * opts.capture_interval_s,
                    &mut arm_rng,
                )
                .map_err(WorldError::from)?;
            let split = if k < opts.poses {
                Split::Train
            } else {
                Split::Test
            };
            let id = format!("p{p}-{k:03}");
            let image = format!("images/{id}.png");
            // Per-image RNG: pixels do not depend on the order of rendering.
            let mut img_rng = ChaCha8Rng::seed_from_u64(
                opts.seed ^ (0x9e37_79b9_7f4a_7c15u64.wrapping_mul(done as u64 + 1)),
            );
            let t_cam_board = (shot.t_base_ee * world.t_ee_cam).inverse() * world.boards[p];
            let img = render_board(
                &world.intrinsics,
                world.image,
                &world.board,
                &t_cam_board,
                &opts.render,
                &mut img_rng,
            );
            staged.write(&image, &png(&img, &image)?)?;
            let depth = if opts.depth {
                let name = format!("depth/{id}.png");
                let d = render_depth(
                    &world.intrinsics,
                    world.image,
                    &world.board,
                    &t_cam_board,
                    &DepthModel::default(),
                    &mut img_rng,
                );
                staged.write(&name, &png(&d, &name)?)?;
                Some(name)
            } else {
                None
            };
            let corners = match opts.corner_noise_px {
                Some(sigma) => {
                    let truth = project_points(
                        &world.intrinsics,
                        &t_cam_board,
                        &world.board.object_points(),
                    )
                    .unwrap_or_default();
                    let n =
                        Normal::new(0.0, sigma).map_err(|e| SimError::Options(e.to_string()))?;
                    Some(
                        truth
                            .iter()
                            .map(|c| [c[0] + n.sample(&mut img_rng), c[1] + n.sample(&mut img_rng)])
                            .collect(),
                    )
                }
                None => None,
            };
            if !arm.is_ideal() {
                let model = crate::kinematics::fk(&world.true_mdh, &shot.reported)
                    .map_err(WorldError::from)?;
                let errors = shot
                    .by_source
                    .iter()
                    .map(|(_, e)| *e)
                    .chain([PoseError::between(&model, &shot.t_base_ee)]);
                for (sum, e) in sums.iter_mut().zip(errors) {
                    sum.0 += e.translation_m.powi(2);
                    sum.1 += e.rotation_rad.powi(2);
                }
                truths.push(CaptureTruth {
                    id: id.clone(),
                    t_base_ee: pose_to_rows(&shot.t_base_ee),
                    joints: shot.link.clone(),
                    temperature_rise_k: shot.temperature_rise_k,
                });
            }
            captures.push(Capture {
                id,
                placement: p,
                split,
                joints: Some(shot.reported),
                flange_pose: None,
                image,
                depth,
                corners,
            });
            done += 1;
            progress(done, total);
        }
    }
    let tracker = if opts.tracker_poses > 0 {
        Some(write_tracker(
            &staged,
            &world,
            opts.tracker_poses,
            &mut rng,
        )?)
    } else {
        None
    };
    let arm_errors = if arm.is_ideal() {
        None
    } else {
        let count = done.max(1) as f64;
        let rms = |(t, r): (f64, f64)| {
            serde_json::json!({
                "translation_mm": (t / count).sqrt() * 1e3,
                "rotation_deg": (r / count).sqrt().to_degrees(),
            })
        };
        let mut by_source = serde_json::Map::new();
        for (name, sum) in SOURCES.iter().zip(&sums) {
            by_source.insert((*name).into(), rms(*sum));
        }
        Some(serde_json::json!({
            "arm": arm,
            "capture_interval_s": opts.capture_interval_s,
            "flange_error_rms": {
                "by_source": by_source,
                "total": rms(sums[SOURCES.len()]),
            },
        }))
    };
    let dataset = Dataset {
        format: DATASET_FORMAT.into(),
        robot: world.model.name.clone(),
        board: world.board,
        camera: world.image,
        nominal: None,
        payload: arm.options.compliance.as_ref().map(|c| c.payload),
        captures,
    };
    let truth = Truth {
        robot: world.model.name.clone(),
        mdh: world.true_mdh.rows.clone(),
        hand_eye: pose_to_rows(&world.t_ee_cam),
        intrinsics: world.intrinsics,
        boards: world.boards.iter().map(pose_to_rows).collect(),
        board: world.board,
        tracker,
        arm_errors,
        captures: truths,
    };
    staged.write_json("dataset.json", &dataset)?;
    staged.write_json("truth.json", &truth)?;
    let _: PathBuf = staged.commit()?;
    Ok((world, dataset))
}

/// Simulates an AT960-like laser tracker: a marker on the flange measured in an unknown
/// tracker frame with noise ±(15 µm + 6 µm/m) (taken as 2σ).
fn write_tracker(
    staged: &StagedDir,
    world: &World,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<TrackerTruth, SimError> {
    let sim = world.simulate_tracker(count, rng)?;
    let n = world.model.joints();
    let header: Vec<String> = (1..=n)
        .map(|i| format!("q{i}"))
        .chain(["x_mm", "y_mm", "z_mm"].map(String::from))
        .collect();
    let mut text = header.join(",");
    text.push('\n');
    for (q, p) in &sim.measurements {
        let row: Vec<String> = q
            .iter()
            .map(|v| format!("{v}"))
            .chain((0..3).map(|i| format!("{}", p[i] * 1e3)))
            .collect();
        text.push_str(&row.join(","));
        text.push('\n');
    }
    staged.write("tracker.csv", text.as_bytes())?;
    let m = sim.marker_in_ee;
    Ok(TrackerTruth {
        t_tracker_base: pose_to_rows(&sim.t_tracker_base),
        marker_in_ee: [m.x, m.y, m.z],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose_from_rows;
    use crate::kinematics::RobotModel;
    use crate::target::ImageSize;

    fn small(arm: ArmImperfections) -> SimDatasetOptions {
        SimDatasetOptions {
            world: WorldOptions {
                placements: 2,
                image: ImageSize {
                    width: 320,
                    height: 240,
                },
                image_margin: 5.0,
                ..WorldOptions::default()
            },
            seed: 4,
            poses: 2,
            test_poses: 1,
            corner_noise_px: Some(0.0),
            arm,
            ..SimDatasetOptions::default()
        }
    }

    #[test]
    fn a_real_arm_records_its_true_poses_and_sources_beside_the_reported_joints() {
        let dir = tempfile::tempdir().unwrap();
        let model = RobotModel::load("panda").unwrap();
        let (world, real) = write_dataset(
            &dir.path().join("real"),
            &small(ArmImperfections::realistic(&model)),
            &|_, _| {},
        )
        .unwrap();
        let (_, ideal) = write_dataset(
            &dir.path().join("ideal"),
            &small(ArmImperfections::ideal()),
            &|_, _| {},
        )
        .unwrap();
        assert_eq!(ideal.payload, None);
        assert_eq!(real.payload, Some(crate::sim::sim_payload()));
        let truth = Truth::load(&dir.path().join("real")).unwrap().unwrap();
        assert_eq!(truth.captures.len(), real.captures.len());
        let errors = truth.arm_errors.as_ref().unwrap();
        for source in SOURCES {
            let mm = errors["flange_error_rms"]["by_source"][source]["translation_mm"]
                .as_f64()
                .unwrap();
            assert!(mm > 0.0 && mm < 2.0, "{source}: {mm} mm");
        }
        assert!(errors["arm"]["true_inertials"].is_array());
        let ideal_truth = Truth::load(&dir.path().join("ideal")).unwrap().unwrap();
        assert!(ideal_truth.arm_errors.is_none() && ideal_truth.captures.is_empty());
        for ((r, i), t) in real
            .captures
            .iter()
            .zip(&ideal.captures)
            .zip(&truth.captures)
        {
            assert_eq!(r.id, t.id);
            let (qr, qi) = (r.joints.as_ref().unwrap(), i.joints.as_ref().unwrap());
            // The same world and poses: the readings differ by the arm's errors only.
            let d = qr
                .iter()
                .zip(qi)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(d > 0.0 && d < 1e-3, "{}: {d} rad", r.id);
            // The true pose is the true kinematics of the link joints, not of the
            // readings, and the corners are its projections.
            let t_base_ee = pose_from_rows(&t.t_base_ee).unwrap();
            let kin = crate::kinematics::fk(&world.true_mdh, qr).unwrap();
            let off = (t_base_ee.translation.vector - kin.translation.vector).norm();
            assert!(off > 1e-6 && off < 3e-3, "{}: {off} m", r.id);
            let t_cam_board = (t_base_ee * world.t_ee_cam).inverse() * world.boards[r.placement];
            let px = project_points(
                &world.intrinsics,
                &t_cam_board,
                &world.board.object_points(),
            )
            .unwrap();
            // (To rounding: the pose went through its 4x4 rows.)
            for (a, b) in r.corners.as_ref().unwrap().iter().zip(&px) {
                assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
            }
        }
        // The links warm up over the session.
        let rise: Vec<f64> = truth
            .captures
            .iter()
            .map(|c| c.temperature_rise_k)
            .collect();
        assert!(rise.windows(2).all(|w| w[1] > w[0]) && rise[0] < 0.01);
    }
}
