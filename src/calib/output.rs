//! `calibration.json` (DESIGN section 5): the result of a solve in the vocabulary of
//! `truth.json`, so any tool can compare it with a truth or another calibration.

use super::solve::Solution;
use super::state::ParamId;
use crate::camera_model::Intrinsics;
use crate::geometry::{pose_from_rows, pose_to_rows};
use crate::kinematics::{Mdh, MdhRow};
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
            // carried between any two of the captured arm poses (the workspace sample).
            "predicted_point_in_camera_rms_mm": super::uncertainty::predicted_point_in_camera_rms_mm(
                sol,
                &sol.problem.observations.iter().filter_map(|o| o.joints.clone()).collect::<Vec<_>>(),
            ),
        });
        Calibration {
            format: CALIBRATION_FORMAT.into(),
            robot: sol.problem.model.name.clone(),
            method: sol.method.name().into(),
            mdh: sol.state.mdh.rows.clone(),
            hand_eye: pose_to_rows(&sol.state.t_ee_cam),
            intrinsics: sol.state.intrinsics,
            boards: sol.state.boards.iter().map(pose_to_rows).collect(),
            fixed,
            std,
            residuals: ResidualSummary {
                rms_px: sol.rms_px.1,
                outliers: sol.outliers.len(),
            },
            armcal_version: env!("CARGO_PKG_VERSION").into(),
            report,
        }
    }

    /// The parts that predict observations (kinematics, hand-eye, intrinsics), checked
    /// against a model's MDH table as [`Calibration::mdh_for`] does.
    pub fn camera_arm(&self, nominal: &Mdh) -> Result<super::CameraArm, CalibrationError> {
        Ok(super::CameraArm {
            mdh: self.mdh_for(nominal)?,
            t_ee_cam: pose_from_rows(&self.hand_eye)
                .map_err(|e| CalibrationError::Invalid(format!("hand_eye: {e}")))?,
            intrinsics: self.intrinsics,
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
