//! `armcal evaluate`: the paper's metric on the test split, plus true errors when the
//! dataset has a truth.json.

use super::common::load_problem;
use super::hint;
use armcal::calib::{Calibration, CameraArm, paper_metric, truth_metrics_at};
use armcal::dataset::Truth;
use armcal::geometry::pose_from_rows;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct EvaluateArgs {
    /// Dataset directory.
    dataset: PathBuf,
    /// calibration.json to evaluate.
    #[arg(long)]
    calibration: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: EvaluateArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.calibration).map_err(|e| {
        hint(
            anyhow::anyhow!("{}: {e}", a.calibration.display()),
            "pass a calibration.json written by armcal solve --out",
        )
    })?;
    let cal: Calibration = serde_json::from_str(&text).map_err(|e| {
        hint(
            anyhow::anyhow!("{}: {e}", a.calibration.display()),
            "the file must be armcal-calibration/1 JSON (docs/formats.md)",
        )
    })?;
    let loaded = load_problem(&a.dataset, false)?;
    let problem = &loaded.problem;
    if cal.robot != problem.model.name {
        return Err(hint(
            anyhow::anyhow!(
                "calibration is for robot '{}', the dataset is '{}'",
                cal.robot,
                problem.model.name
            ),
            "evaluate a calibration on data from the same robot",
        ));
    }
    let model = cal
        .camera_arm(&problem.model)
        .map_err(|e| hint(e, "re-solve to get a valid calibration"))?;
    if problem.test().is_empty() {
        return Err(hint(
            anyhow::anyhow!("the dataset has no usable test captures"),
            "capture held-out poses with split \"test\"",
        ));
    }
    let test = paper_metric(problem, &model);
    let mut out = serde_json::json!({ "test": test, "skipped": loaded.skipped });
    if let Some(truth) = Truth::load(&loaded.dir)? {
        let mut mdh = problem.model.nominal.clone();
        mdh.rows = truth.mdh.clone();
        let true_model = CameraArm {
            mdh,
            t_ee_cam: pose_from_rows(&truth.hand_eye)?,
            intrinsics: truth.intrinsics,
            // The truth's own sag is in its recorded true flange poses.
            sag: None,
        };
        // An imperfect simulated arm records its true flange poses: the truth's camera
        // sits there, not at the true kinematics of the reported joints.
        let mut at = Vec::with_capacity(problem.observations.len());
        for o in &problem.observations {
            at.push(match truth.captures.iter().find(|c| c.id == o.id) {
                Some(c) => Some(pose_from_rows(&c.t_base_ee)?),
                None => None,
            });
        }
        out["truth"] = serde_json::to_value(truth_metrics_at(problem, &model, &true_model, &at))?;
        out["truth"]["true_flange_poses"] = at.iter().filter(|p| p.is_some()).count().into();
        out["test_under_true_model"] = serde_json::to_value(paper_metric(problem, &true_model))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "test split: {} captures, {} ordered pairs",
        test.captures, test.pairs
    );
    println!(
        "  2D error {:.3} ± {:.3} px (RMSE {:.3})",
        test.err2d_px.mean, test.err2d_px.std, test.err2d_px.rmse
    );
    println!(
        "  3D error {:.3} ± {:.3} mm (RMSE {:.3})",
        test.err3d_mm.mean, test.err3d_mm.std, test.err3d_mm.rmse
    );
    if let Some(t) = out.get("truth") {
        println!("truth (simulation):");
        println!(
            "  point-in-camera error: mean {:.3} mm, max {:.3} mm (same placement: mean {:.3}, max {:.3})",
            t["point_in_camera_mm"]["mean"].as_f64().unwrap_or(f64::NAN),
            t["point_in_camera_mm"]["max"].as_f64().unwrap_or(f64::NAN),
            t["point_in_camera_same_placement_mm"]["mean"]
                .as_f64()
                .unwrap_or(f64::NAN),
            t["point_in_camera_same_placement_mm"]["max"]
                .as_f64()
                .unwrap_or(f64::NAN)
        );
        if let Some(n) = t["true_flange_poses"].as_u64().filter(|n| *n > 0) {
            println!(
                "  (RMSE {:.3} mm, against the true flange poses of {n} captures)",
                t["point_in_camera_mm"]["rmse"].as_f64().unwrap_or(f64::NAN)
            );
        }
        println!(
            "  hand-eye (gauge-aligned): {:.3} mm, {:.4}°",
            t["hand_eye"]["translation_mm"].as_f64().unwrap_or(f64::NAN),
            t["hand_eye"]["rotation_deg"].as_f64().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
