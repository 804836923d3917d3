//! Stored calibrations as the API shows them: the parameter table in display units,
//! exports in other tools' formats, the comparison of two calibrations, rollback and
//! the validations of a calibration.
//!
//! Exports and comparisons load only built-in robot models, so a robot name stored in
//! a calibration can never make the daemon read a file.

use super::{CalibrationSummary, Service, ServiceError};
use crate::calib::Calibration;
use crate::export::{self, DriftOptions, DriftSummary, ExportError, ExportFormat};
use crate::export::{HandEyeDiff, ParamDiff};
use crate::kinematics::{RobotModel, builtin_models};
use crate::store::{CalibrationId, CalibrationRecord, Validation};
use crate::target::ImageSize;
use serde::Serialize;
use utoipa::ToSchema;

/// Most drift samples one comparison may ask for (each is two forward kinematics).
pub const MAX_DRIFT_SAMPLES: usize = 20_000;

/// One kinematic parameter of a calibration, in display units.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ParameterRow {
    /// `joint3.d`, ...
    pub name: String,
    /// `mm` or `deg`.
    pub unit: &'static str,
    /// The model's nominal value.
    pub nominal: f64,
    /// The calibrated value.
    pub calibrated: f64,
    /// `calibrated - nominal`.
    pub delta: f64,
    /// Standard deviation, when estimated.
    pub std: Option<f64>,
    /// Why the parameter was held fixed, if it was.
    pub fixed: Option<String>,
}

/// The kinematic parameter table of a calibration: nominal, calibrated, delta, std,
/// fixed and why, lengths in mm and angles in degrees. Empty when the calibration's
/// robot model does not load.
pub fn parameter_table(c: &Calibration) -> Vec<ParameterRow> {
    let Ok(model) = RobotModel::load_with(&c.robot, c.nominal.as_ref()) else {
        return Vec::new();
    };
    let nominal = &model.nominal;
    let mut rows = Vec::new();
    for (row, kind) in nominal.parameters() {
        let Some(cal) = c.mdh.get(row) else {
            continue;
        };
        let name = format!("{}.{}", nominal.row_name(row), kind.name());
        let (n, v) = (nominal.rows[row].get(kind), cal.get(kind));
        let (unit, scale) = if kind.is_angle() {
            ("deg", 180.0 / std::f64::consts::PI)
        } else {
            ("mm", 1e3)
        };
        let fixed = c
            .fixed
            .iter()
            .find(|f| f.name == name)
            .map(|f| f.reason.clone());
        let std = c.std.get(&name).map(|s| s * scale);
        rows.push(ParameterRow {
            name,
            unit,
            nominal: n * scale,
            calibrated: v * scale,
            delta: (v - n) * scale,
            std,
            fixed,
        });
    }
    rows
}

/// A calibration with its parameter table and the whole calibration document.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct CalibrationDetail {
    /// The short form.
    #[serde(flatten)]
    pub summary: CalibrationSummary,
    /// Kinematic parameters in display units.
    pub parameters: Vec<ParameterRow>,
    /// The calibration as `armcal solve` writes it (`calibration.json`).
    #[schema(value_type = Object)]
    pub calibration: Calibration,
}

/// A calibration exported in a tool's format.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportFile {
    /// The format.
    pub format: ExportFormat,
    /// Download file name (`camera_info-panda-v3.yaml`, ...).
    pub file_name: String,
    /// The file.
    pub text: String,
}

impl ExportFile {
    /// MIME type of the file.
    pub fn content_type(&self) -> &'static str {
        self.format.content_type()
    }
}

/// `b - a` of every parameter.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct DiffParameters {
    /// MDH parameters the model uses.
    pub kinematics: Vec<ParamDiff>,
    /// Change of the hand-eye transform.
    pub hand_eye: HandEyeDiff,
    /// Intrinsics.
    pub intrinsics: Vec<ParamDiff>,
}

/// How the prediction drift was sampled.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct DriftSampling {
    /// Samples drawn.
    pub samples: usize,
    /// Seed of the sampler.
    pub seed: u64,
    /// Depth range of the points in the camera frame, metres.
    pub depth_m: [f64; 2],
    /// Largest tangent of the points' angle off the optical axis.
    pub max_tan: f64,
    /// What a sample is.
    pub description: &'static str,
}

/// The drift and how many parameters changed.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct DiffSummary {
    /// Prediction drift, mm.
    pub prediction_drift: DriftSummary,
    /// Parameters with a non-zero difference.
    pub changed_parameters: usize,
    /// How the drift was sampled.
    pub sampling: DriftSampling,
}

/// Two calibrations compared: per-parameter differences `b - a` and the prediction
/// drift ([`crate::export::diff`]).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = DiffResponse)]
pub struct CalibrationComparison {
    /// The first calibration.
    pub a: CalibrationSummary,
    /// The second calibration.
    pub b: CalibrationSummary,
    /// Robot model.
    pub robot: String,
    /// Parameter differences.
    pub parameters: DiffParameters,
    /// Drift summary.
    pub summary: DiffSummary,
}

/// A rollback: the calibration now active and the one that was.
#[derive(Debug, Clone)]
pub struct Rollback {
    /// The calibration active now.
    pub to: CalibrationRecord,
    /// The calibration that was active before.
    pub from: Option<CalibrationId>,
}

/// The built-in model a calibration names, with the calibration's nominal table.
fn builtin_model_for(c: &Calibration) -> Result<RobotModel, ServiceError> {
    if !builtin_models().contains(&c.robot.as_str()) {
        return Err(ServiceError::Invalid {
            what: format!("the calibration's robot model '{}'", c.robot),
            reason: format!(
                "not a built-in model ({}); export and compare it offline",
                builtin_models().join(", ")
            ),
        });
    }
    RobotModel::load_with(&c.robot, c.nominal.as_ref())
        .map_err(|e| ServiceError::Internal(format!("loading built-in model {}: {e}", c.robot)))
}

impl Service {
    /// A stored calibration with its parameter table.
    pub async fn calibration_detail(
        &self,
        id: CalibrationId,
    ) -> Result<CalibrationDetail, ServiceError> {
        let c = self.store().get_calibration(id).await?;
        Ok(CalibrationDetail {
            summary: CalibrationSummary::from(&c),
            parameters: parameter_table(&c.calibration),
            calibration: c.calibration,
        })
    }

    /// Every stored calibration, short form.
    pub async fn calibration_summaries(&self) -> Result<Vec<CalibrationSummary>, ServiceError> {
        let list = self.store().list_calibrations(None).await?;
        Ok(list.iter().map(CalibrationSummary::from).collect())
    }

    /// Calibration `id` in `format`. The camera formats (ros, opencv) need the image
    /// size the intrinsics belong to: `image` if given, else the calibration's session
    /// camera, else the cell's camera.
    pub async fn export_calibration(
        &self,
        id: CalibrationId,
        format: ExportFormat,
        image: Option<ImageSize>,
    ) -> Result<ExportFile, ServiceError> {
        let rec = self.store().get_calibration(id).await?;
        let model = builtin_model_for(&rec.calibration)?;
        if format == ExportFormat::Ur && !export::ur::is_ur(&model.name) {
            return Err(ExportError::NotUr {
                robot: model.name.clone(),
            }
            .into());
        }
        let image = match (format, image) {
            (ExportFormat::Ros | ExportFormat::OpenCv, Some(size)) => size,
            (ExportFormat::Ros | ExportFormat::OpenCv, None) => match rec.session {
                Some(s) => self.store().get_session(s).await?.camera,
                None => {
                    let cam = self.cell().await?.camera;
                    ImageSize {
                        width: cam.width,
                        height: cam.height,
                    }
                }
            },
            // Not used by the other formats.
            _ => ImageSize {
                width: 1,
                height: 1,
            },
        };
        let text = export::export(format, &rec.calibration, &model, image)?;
        Ok(ExportFile {
            format,
            file_name: format.file_name(&rec.robot, rec.version),
            text,
        })
    }

    /// Compares calibrations `a` and `b` of one robot (`opts.samples` at most
    /// [`MAX_DRIFT_SAMPLES`]); the drift sampling runs off the async workers.
    pub async fn compare_calibrations(
        &self,
        a: CalibrationId,
        b: CalibrationId,
        opts: DriftOptions,
    ) -> Result<CalibrationComparison, ServiceError> {
        if opts.samples == 0 || opts.samples > MAX_DRIFT_SAMPLES {
            return Err(ExportError::Options(format!(
                "samples must be 1..={MAX_DRIFT_SAMPLES}, got {}",
                opts.samples
            ))
            .into());
        }
        let a = self.store().get_calibration(a).await?;
        let b = self.store().get_calibration(b).await?;
        let model = builtin_model_for(&a.calibration)?;
        let (ca, cb) = (a.calibration.clone(), b.calibration.clone());
        let d = tokio::task::spawn_blocking(move || export::diff(&model, &ca, &cb, &opts))
            .await
            .map_err(|e| ServiceError::Internal(format!("diff task: {e}")))??;
        let changed = d
            .kinematics
            .iter()
            .chain(&d.intrinsics)
            .filter(|p| p.delta != 0.0)
            .count();
        Ok(CalibrationComparison {
            a: CalibrationSummary::from(&a),
            b: CalibrationSummary::from(&b),
            robot: d.robot,
            parameters: DiffParameters {
                kinematics: d.kinematics,
                hand_eye: d.hand_eye,
                intrinsics: d.intrinsics,
            },
            summary: DiffSummary {
                prediction_drift: d.drift,
                changed_parameters: changed,
                sampling: DriftSampling {
                    samples: opts.samples,
                    seed: opts.seed,
                    depth_m: [opts.min_depth_m, opts.max_depth_m],
                    max_tan: opts.max_tan,
                    description: "per sample: a joint vector uniform within the limits and a point in the camera frame at that depth; drift = distance in mm between the point's base-frame positions under a and b",
                },
            },
        })
    }

    /// Activates the version before the active calibration of `robot` (default: the
    /// cell's robot).
    pub async fn rollback_calibration(
        &self,
        robot: Option<&str>,
    ) -> Result<Rollback, ServiceError> {
        let robot = robot.unwrap_or_else(|| self.robot_name());
        let from = self.store().active_calibration(robot).await?.map(|c| c.id);
        let to = self.store().rollback_calibration(robot).await?;
        Ok(Rollback { to, from })
    }

    /// Validations of calibration `calibration` (default: the active one; none without
    /// an active calibration), oldest first.
    pub async fn validations_of(
        &self,
        calibration: Option<CalibrationId>,
    ) -> Result<Vec<Validation>, ServiceError> {
        let store = self.store();
        let calibration = match calibration {
            Some(c) => c,
            None => match store.active_calibration(self.robot_name()).await? {
                Some(c) => c.id,
                None => return Ok(Vec::new()),
            },
        };
        Ok(store.list_validations(calibration).await?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{CALIBRATION_FORMAT, ResidualSummary};

    /// The table is in display units and names each parameter as the solver does.
    #[test]
    fn the_parameter_table_is_in_mm_and_degrees() {
        let model = RobotModel::load("panda").unwrap();
        let mut mdh = model.nominal.rows.clone();
        mdh[2].d += 0.001;
        mdh[1].theta += 0.01_f64.to_radians();
        let cal = Calibration {
            format: CALIBRATION_FORMAT.into(),
            robot: "panda".into(),
            method: "ba".into(),
            mdh,
            nominal: None,
            hand_eye: crate::geometry::pose_to_rows(&crate::geometry::Pose::identity()),
            intrinsics: crate::camera_model::Intrinsics {
                fx: 580.0,
                fy: 580.0,
                cx: 400.0,
                cy: 225.0,
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            boards: vec![],
            fixed: vec![],
            std: [("joint3.d".to_string(), 1e-4)].into_iter().collect(),
            residuals: ResidualSummary {
                rms_px: 0.2,
                outliers: 0,
            },
            noise: None,
            model_check: None,
            compliance: Vec::new(),
            payload: None,
            armcal_version: "test".into(),
            report: serde_json::Value::Null,
        };
        let rows = parameter_table(&cal);
        let d3 = rows.iter().find(|r| r.name == "joint3.d").unwrap();
        assert_eq!(d3.unit, "mm");
        assert!((d3.delta - 1.0).abs() < 1e-9, "{d3:?}");
        assert!((d3.std.unwrap() - 0.1).abs() < 1e-12, "{d3:?}");
        let t2 = rows.iter().find(|r| r.name == "joint2.theta").unwrap();
        assert_eq!(t2.unit, "deg");
        assert!((t2.delta - 0.01).abs() < 1e-9, "{t2:?}");
        assert_eq!(rows.iter().filter(|r| r.delta.abs() > 1e-12).count(), 2);
    }
}
