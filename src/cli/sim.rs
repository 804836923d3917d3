//! `armcal sim ...`: simulated datasets with ground truth.

use super::hint;
use armcal::dataset::Truth;
use armcal::kinematics::RobotModel;
use armcal::sim::{
    ArmImperfections, RenderOptions, SimDatasetOptions, WorldOptions, write_dataset,
};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum SimCommand {
    /// Write a simulated dataset (images, joints, truth.json).
    Dataset(DatasetArgs),
}

#[derive(Args)]
pub struct DatasetArgs {
    /// Output directory (must not exist or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Robot model name (panda, ur5e, ur10e) or model file.
    #[arg(long, default_value = "panda")]
    robot: String,
    /// Board placements around the robot.
    #[arg(long, default_value_t = 6)]
    placements: usize,
    /// Training poses per placement.
    #[arg(long, default_value_t = 7)]
    poses: usize,
    /// Held-out test poses per placement.
    #[arg(long, default_value_t = 10)]
    test_poses: usize,
    /// Also write simulated corners (true projection + Gaussian noise σ, pixels).
    #[arg(long)]
    noise_px: Option<f64>,
    /// Write aligned depth images (D435 error model).
    #[arg(long)]
    depth: bool,
    /// Simulate this many laser-tracker measurements (tracker.csv).
    #[arg(long, default_value_t = 0)]
    tracker_poses: usize,
    /// An exact arm and clean images. Without it the arm has a real arm's error sources
    /// (compliance under gravity, lost motion, encoder noise, residual motion at the
    /// exposure, thermal growth; truth.json records them) and frames D435-like noise.
    #[arg(long)]
    ideal: bool,
    /// Print a JSON summary instead of a progress bar.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::Dataset(a) => dataset(a),
    }
}

fn dataset(a: DatasetArgs) -> anyhow::Result<()> {
    if a.placements == 0 {
        return Err(hint(
            anyhow::anyhow!("--placements must be at least 1"),
            "pass --placements 6 for the paper's setup",
        ));
    }
    let (arm, render) = if a.ideal {
        (ArmImperfections::ideal(), RenderOptions::default())
    } else {
        let model = RobotModel::load(&a.robot)
            .map_err(|e| hint(e, "pass --robot panda, ur5e, ur10e or a model file"))?;
        (ArmImperfections::realistic(&model), RenderOptions::d435())
    };
    let opts = SimDatasetOptions {
        world: WorldOptions {
            robot: a.robot.clone(),
            placements: a.placements,
            ..Default::default()
        },
        arm,
        render,
        seed: a.seed,
        poses: a.poses,
        test_poses: a.test_poses,
        corner_noise_px: a.noise_px,
        depth: a.depth,
        tracker_poses: a.tracker_poses,
        ..Default::default()
    };
    let total = (a.poses + a.test_poses) * a.placements;
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} rendering {pos}/{len} images [{bar:30}] {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let (world, ds) = write_dataset(&a.out, &opts, &|done, _| bar.set_position(done as u64))
        .map_err(|e| {
            hint(
                e,
                "check --out, the counts and the robot name (armcal sim dataset --help)",
            )
        })?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    // The per-source flange errors the simulator recorded (absent for an ideal arm).
    let errors = Truth::load(&a.out)?
        .and_then(|t| t.arm_errors)
        .and_then(|e| e.get("flange_error_rms").cloned());
    if a.json {
        let v = serde_json::json!({
            "out": a.out, "robot": world.model.name, "captures": ds.captures.len(),
            "placements": world.boards.len(), "seconds": secs, "ideal": a.ideal,
            "flange_error_rms": errors,
        });
        println!("{v}");
    } else {
        println!(
            "wrote {} captures ({} placements, robot {}) to {} in {secs:.1} s",
            ds.captures.len(),
            world.boards.len(),
            world.model.name,
            a.out.display()
        );
        if let Some(e) = errors {
            let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "real arm (--ideal for an exact one): true flange pose vs reported joints {:.3} mm, {:.4}° RMS",
                f(&e["total"], "translation_mm"),
                f(&e["total"], "rotation_deg")
            );
            if let Some(by) = e["by_source"].as_object() {
                for (name, v) in by {
                    println!(
                        "  {name:12} {:.3} mm, {:.4}°",
                        f(v, "translation_mm"),
                        f(v, "rotation_deg")
                    );
                }
            }
        }
    }
    Ok(())
}
