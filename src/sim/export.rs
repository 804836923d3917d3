//! `armcal sim dataset`: a simulated session written in the dataset format.

use super::render::{DepthModel, RenderOptions, render_board, render_depth};
use super::world::{World, WorldError, WorldOptions};
use crate::dataset::{
    Capture, DATASET_FORMAT, Dataset, DatasetError, Split, StagedDir, TrackerTruth, Truth,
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
}

impl Default for SimDatasetOptions {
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
        }
    }
}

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
    let staged = StagedDir::new(out)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let world = World::new(&opts.world, &mut rng)?;
    let mut captures = Vec::new();
    let per_placement = opts.poses + opts.test_poses;
    let total = per_placement * world.boards.len();
    let mut done = 0;
    for p in 0..world.boards.len() {
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..per_placement {
            let q = world.sample_view(p, prev.as_deref(), &mut rng)?;
            prev = Some(q.clone());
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
            let t_cam_board = world.t_base_cam(&q)?.inverse() * world.boards[p];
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
                    let truth = world.project_corners(&q, p)?.unwrap_or_default();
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
            captures.push(Capture {
                id,
                placement: p,
                split,
                joints: Some(q),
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
    let dataset = Dataset {
        format: DATASET_FORMAT.into(),
        robot: world.model.name.clone(),
        board: world.board,
        camera: world.image,
        nominal: None,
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
