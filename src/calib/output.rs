//! `calibration.json`: the result of a solve in the vocabulary of `truth.json`, so any
//! tool can compare it with a truth or another calibration. `docs/formats.md` describes
//! every key for users; keep it in step.

use super::method::Solution;
use super::state::ParamId;
use crate::camera_model::Intrinsics;
use crate::geometry::{pose_from_rows, pose_to_rows};
use crate::kinematics::gravity::Sag;
use crate::kinematics::{Mdh, MdhRow, NominalTable, RobotModel};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Format tag of `calibration.json`.
pub const CALIBRATION_FORMAT: &str = "armcal-calibration/1";

/// A parameter held fixed and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FixedParam {
    /// Parameter name.
    pub name: String,
    /// Reason.
    pub reason: String,
}

/// Residual summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualSummary {
    /// RMS reprojection error of the training corners, px.
    pub rms_px: f64,
    /// Corners rejected as outliers.
    pub outliers: usize,
}

/// What the data were off by beyond what the calibrated model explains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct NoiseReport {
    /// Corner noise, px (per image axis).
    pub pixel_px: f64,
    /// The robot's pose error per capture, translation, mm (per axis); `None` when the
    /// solve took the poses as exact.
    pub robot_mm: Option<f64>,
    /// The robot's pose error per capture, rotation, degrees (per axis).
    pub robot_deg: Option<f64>,
    /// Whether the robot's levels were estimated from the data (else given).
    pub estimated: bool,
}

/// `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Always [`CALIBRATION_FORMAT`].
    pub format: String,
    /// Robot model name.
    pub robot: String,
    /// Method name.
    pub method: String,
    /// Calibrated absolute MDH rows (joints, then flange).
    pub mdh: Vec<MdhRow>,
    /// The nominal table the solve started from when it was not the model file's
    /// (`robot.nominal`, a dataset's `nominal`); offsets are reported against it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal: Option<NominalTable>,
    /// `t_ee_cam`, row-major 4x4, metres.
    pub hand_eye: [[f64; 4]; 4],
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// `t_base_board` per placement, where estimated.
    pub boards: Vec<[[f64; 4]; 4]>,
    /// Parameters held fixed, with reasons.
    pub fixed: Vec<FixedParam>,
    /// Standard deviation per free parameter (metres, radians, pixels).
    pub std: BTreeMap<String, f64>,
    /// Residual summary.
    pub residuals: ResidualSummary,
    /// Noise levels of the solve (methods that model them; older files have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseReport>,
    /// Whether the data agreed with the model: verdict, reasons, held-out fit and the
    /// captures whose robot pose stood out (older files have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_check: Option<super::model_check::ModelCheck>,
    /// Joint compliance under gravity, rad/Nm, one per joint, where the solve estimated
    /// it: the arm stands at `q + c ⊙ τ(q)` where its encoders read `q`, with `τ` the
    /// joints' static gravity torques from the robot model's link masses and `payload`
    /// (absent: a rigid arm).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub compliance: Vec<f64>,
    /// The payload the gravity torques were computed with (with `compliance` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload: Option<crate::kinematics::gravity::Payload>,
    /// armcal version that wrote it.
    #[serde(default)]
    pub armcal_version: String,
    /// Extra report (timings, skipped captures, correlations, outliers).
    #[serde(default)]
    pub report: serde_json::Value,
}

/// Why a calibration file is unusable.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// Wrong format or shape.
    #[error("not a usable calibration: {0}")]
    Invalid(String),
}

/// The estimated robot pose error of every training capture that has one:
/// `{id, mm, deg, translation_mm: [x, y, z], rotation_deg: [x, y, z]}` (flange frame).
fn pose_errors(sol: &Solution) -> serde_json::Value {
    let round = |x: f64| (x * 1e4).round() / 1e4;
    let rows: Vec<serde_json::Value> = sol
        .problem
        .observations
        .iter()
        .zip(&sol.state.pose_errors)
        .filter(|(o, _)| o.split == super::problem::Split::Train)
        .map(|(o, xi)| {
            let t = xi.fixed_rows::<3>(0) * 1e3;
            let r = xi.fixed_rows::<3>(3).map(f64::to_degrees);
            serde_json::json!({
                "id": o.id,
                "mm": round(t.norm()),
                "deg": round(r.norm()),
                "translation_mm": [round(t[0]), round(t[1]), round(t[2])],
                "rotation_deg": [round(r[0]), round(r[1]), round(r[2])],
            })
        })
        .collect();
    serde_json::Value::Array(rows)
}

/// Reprojection residuals per capture (train and test) under the solution, and the
/// camera pose each capture implies, for the dashboard's charts and 3D view:
/// `{id, placement, split, rms_px, max_px, residuals_px: [|r| per corner], t_base_cam}`.
/// `rms_px` is per axis like [`ResidualSummary::rms_px`]; corners rejected as outliers
/// are left out; values are rounded to 1e-4 px (1e-6 m) to keep the report small.
fn per_image(sol: &Solution) -> serde_json::Value {
    let problem = &sol.problem;
    if sol.state.boards.len() < problem.placements {
        return serde_json::json!([]);
    }
    let round = |x: f64, scale: f64| (x * scale).round() / scale;
    let all: Vec<usize> = (0..problem.observations.len()).collect();
    let mask: Vec<Vec<bool>> = all
        .iter()
        .map(|&o| {
            sol.mask
                .get(o)
                .cloned()
                .unwrap_or_else(|| vec![true; problem.object_points.len()])
        })
        .collect();
    let layout = &sol.layout;
    let (_, res) = super::problem::ba_evaluate(
        problem,
        &all,
        &sol.state,
        layout,
        super::problem::Loss::None,
        &mask,
        false,
    );
    let rows: Vec<serde_json::Value> = problem
        .observations
        .iter()
        .zip(&res)
        .enumerate()
        .map(|(o, (ob, r))| {
            let norms: Vec<f64> = r.iter().flatten().map(|v| v.norm()).collect();
            let sq: f64 = norms.iter().map(|n| n * n).sum();
            let rms = if norms.is_empty() {
                None
            } else {
                Some(round((sq / (2 * norms.len()) as f64).sqrt(), 1e4))
            };
            let max = norms
                .iter()
                .copied()
                .fold(None, |m: Option<f64>, n| Some(m.map_or(n, |m| m.max(n))));
            let t_base_cam = pose_to_rows(&(problem.t_base_ee(&sol.state, o) * sol.state.t_ee_cam))
                .map(|row| row.map(|v| round(v, 1e6)));
            serde_json::json!({
                "id": ob.id,
                "placement": ob.placement,
                "split": ob.split,
                "rms_px": rms,
                "max_px": max.map(|m| round(m, 1e4)),
                "residuals_px": norms.iter().map(|n| round(*n, 1e4)).collect::<Vec<_>>(),
                "t_base_cam": t_base_cam,
            })
        })
        .collect();
    serde_json::Value::Array(rows)
}

impl Calibration {
    /// From a solution.
    pub fn from_solution(sol: &Solution) -> Self {
        let mut std = BTreeMap::new();
        if let Some(cov) = &sol.covariance {
            for p in sol.layout.free() {
                if let Some(c) = p.column
                    && !matches!(p.id, ParamId::Image(..))
                {
                    std.insert(p.name.clone(), cov.std(c));
                }
            }
        }
        let fixed = sol
            .layout
            .params
            .iter()
            .filter(|p| !matches!(p.id, ParamId::Image(..)))
            .filter_map(|p| {
                p.fixed_reason.as_ref().map(|r| FixedParam {
                    name: p.name.clone(),
                    reason: r.clone(),
                })
            })
            .collect();
        let workspace: Vec<Vec<f64>> = sol
            .problem
            .observations
            .iter()
            .filter_map(|o| o.joints.clone())
            .collect();
        let predicted = super::uncertainty::predicted_point_in_camera(sol, &workspace);
        let report = serde_json::json!({
            "timings_ms": sol.timings,
            "skipped": sol.skipped,
            "outliers": sol.outliers,
            "unidentifiable": sol.unidentifiable,
            "correlations": sol.correlations,
            "initial_rms_px": sol.rms_px.0,
            "iterations": sol.lm.map(|l| l.iterations),
            "reversed_corner_order": sol.problem.observations.iter().filter(|o| o.reversed).map(|o| o.id.clone()).collect::<Vec<_>>(),
            // Covariance-predicted RMS error (mm) of a point 0.5 m in front of the camera
            // carried between any two of the captured arm poses (the workspace sample):
            // the total, and its parts from the calibration's uncertainty and from the
            // arm's own pose error at the two poses.
            "predicted_point_in_camera_rms_mm": predicted.map(|p| p.calibration_mm.hypot(p.robot_mm)),
            "predicted_point_in_camera_parts_mm": predicted,
            "per_image": per_image(sol),
            "pose_errors": pose_errors(sol),
        });
        Calibration {
            format: CALIBRATION_FORMAT.into(),
            robot: sol.problem.model.name.clone(),
            method: sol.method.name().into(),
            mdh: sol.state.mdh.rows.clone(),
            nominal: None,
            hand_eye: pose_to_rows(&sol.state.t_ee_cam),
            intrinsics: sol.state.intrinsics,
            boards: sol.state.boards.iter().map(pose_to_rows).collect(),
            fixed,
            std,
            residuals: ResidualSummary {
                rms_px: sol.rms_px.1,
                outliers: sol.outliers.len(),
            },
            noise: sol.noise.map(|n| NoiseReport {
                pixel_px: n.pixel_px,
                robot_mm: n.robot.map(|r| r.mm()),
                robot_deg: n.robot.map(|r| r.deg()),
                estimated: sol.noise_estimated,
            }),
            model_check: sol.model_check.clone(),
            compliance: sol.state.compliance.clone(),
            payload: (!sol.state.compliance.is_empty()).then_some(sol.problem.payload),
            armcal_version: env!("CARGO_PKG_VERSION").into(),
            report,
        }
    }

    /// The parts that predict observations (kinematics, hand-eye, intrinsics, the sag
    /// under gravity where compliance was estimated), checked against a model's MDH
    /// table as [`Calibration::mdh_for`] does.
    pub fn camera_arm(&self, model: &RobotModel) -> Result<super::CameraArm, CalibrationError> {
        let mdh = self.mdh_for(&model.nominal)?;
        let sag = if self.compliance.is_empty() {
            None
        } else {
            let Some(inertials) = model.inertials.clone() else {
                return Err(CalibrationError::Invalid(format!(
                    "the calibration has joint compliance, but robot model '{}' has no link masses to compute gravity torques with: add mass and com to its rows",
                    model.name
                )));
            };
            if self.compliance.len() != mdh.joints()
                || !self.compliance.iter().all(|c| c.is_finite())
            {
                return Err(CalibrationError::Invalid(format!(
                    "compliance has {} values, the robot has {} joints (all finite, rad/Nm)",
                    self.compliance.len(),
                    mdh.joints()
                )));
            }
            Some(Sag {
                compliance: self.compliance.clone(),
                nominal: model.nominal.clone(),
                inertials,
                payload: self.payload.unwrap_or_default(),
            })
        };
        Ok(super::CameraArm {
            mdh,
            t_ee_cam: pose_from_rows(&self.hand_eye)
                .map_err(|e| CalibrationError::Invalid(format!("hand_eye: {e}")))?,
            intrinsics: self.intrinsics,
            sag,
        })
    }

    /// Checks shape and finiteness against a model's MDH table; returns the MDH with the
    /// calibrated rows.
    pub fn mdh_for(&self, nominal: &Mdh) -> Result<Mdh, CalibrationError> {
        if self.format != CALIBRATION_FORMAT {
            return Err(CalibrationError::Invalid(format!(
                "format '{}', expected '{CALIBRATION_FORMAT}'",
                self.format
            )));
        }
        if self.mdh.len() != nominal.rows.len() {
            return Err(CalibrationError::Invalid(format!(
                "{} MDH rows, the robot model has {}",
                self.mdh.len(),
                nominal.rows.len()
            )));
        }
        let finite = self.mdh.iter().all(|r| {
            [r.a, r.alpha, r.d, r.theta, r.beta]
                .iter()
                .all(|v| v.is_finite())
        }) && self.intrinsics.to_array().iter().all(|v| v.is_finite());
        if !finite {
            return Err(CalibrationError::Invalid("non-finite values".into()));
        }
        pose_from_rows(&self.hand_eye)
            .map_err(|e| CalibrationError::Invalid(format!("hand_eye: {e}")))?;
        let mut mdh = nominal.clone();
        mdh.rows = self.mdh.clone();
        Ok(mdh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{Method, SolveOptions, solve};
    use crate::sim::WorldOptions;

    #[test]
    fn per_image_residuals_add_up_to_the_training_rms() {
        let (_, problem) =
            crate::experiments::corner_problem(&WorldOptions::default(), 3, 5, 2, 0.2).unwrap();
        let sol = solve(
            problem,
            Method::Ba,
            &SolveOptions::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let cal = Calibration::from_solution(&sol);
        let rows = cal.report["per_image"].as_array().unwrap();
        assert_eq!(rows.len(), sol.problem.observations.len());
        assert!(rows.iter().any(|r| r["split"] == "test"));
        let (mut sq, mut n) = (0.0, 0);
        for r in rows.iter().filter(|r| r["split"] == "train") {
            for v in r["residuals_px"].as_array().unwrap() {
                sq += v.as_f64().unwrap().powi(2);
                n += 1;
            }
        }
        let rms = (sq / (2 * n) as f64).sqrt();
        assert!(
            (rms - cal.residuals.rms_px).abs() < 1e-3,
            "{rms} vs {}",
            cal.residuals.rms_px
        );
        let t = &rows[0]["t_base_cam"];
        assert_eq!(t[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]), "{t}");
    }
}
