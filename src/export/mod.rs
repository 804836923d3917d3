//! Exports of a [`Calibration`] to other tools' formats, parsers that read them back,
//! and comparisons between two calibrations. Pure: text in, text out, no IO.
//!
//! | format   | file                 | content                                             |
//! |----------|----------------------|-----------------------------------------------------|
//! | `json`   | `calibration.json`   | serde of [`Calibration`] (see `docs/formats.md`)     |
//! | `ros`    | `camera_info` YAML   | [`camera::ros_camera_info`]: K, plumb_bob D, R, P    |
//! | `opencv` | FileStorage YAML     | [`camera::opencv_yaml`]: K, D, `T_ee_cam`, size      |
//! | `urdf`   | URDF                 | [`urdf::urdf`]: calibrated joint origins, camera     |
//! | `ur`     | `calibration.conf`   | [`ur::ur_calibration_conf`]: standard-DH deltas (UR) |
//!
//! Numbers are written with [`fmt_f64`]: the shortest decimal that reads back to the
//! same `f64`, in YAML 1.1 float syntax (`1.3852e+3`, `0.0e+0`), so every read-back
//! is bit-exact and YAML 1.1 readers (PyYAML, yaml-cpp) see floats, not strings.
//!
//! Frames and units follow [`crate::geometry`]: metres, radians, pixels, `T_to_from`,
//! the camera frame is OpenCV's optical frame.

pub mod camera;
pub mod diff;
pub mod ur;
pub mod urdf;

pub use diff::{
    CalibrationDiff, DriftOptions, DriftSummary, HandEyeDiff, ParamDiff, diff, prediction_drift,
};

use crate::calib::{Calibration, CalibrationError};
use crate::camera_model::CameraModelError;
use crate::geometry::{GeometryError, Pose, pose_from_rows};
use crate::kinematics::{KinematicsError, Mdh, RobotModel};
use crate::target::ImageSize;

/// Errors of exports, parsers and comparisons.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The calibration does not fit its model or has non-finite values.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// Calibration and robot model name different robots.
    #[error("the calibration is for robot model '{calibration}', not '{model}'")]
    ModelMismatch {
        /// `Calibration::robot`.
        calibration: String,
        /// `RobotModel::name`.
        model: String,
    },
    /// Two calibrations of different robot models cannot be compared.
    #[error(
        "cannot compare calibrations of different robot models ('{a}' and '{b}'); compare versions of one robot"
    )]
    DifferentRobots {
        /// Model of the first.
        a: String,
        /// Model of the second.
        b: String,
    },
    /// The UR export asked for a robot that is not a Universal Robots arm.
    #[error(
        "the 'ur' format (calibration.conf) describes Universal Robots arms only; robot model '{robot}' is not one (its name does not start with 'ur'); use json, ros, opencv or urdf"
    )]
    NotUr {
        /// Model name.
        robot: String,
    },
    /// The model cannot be written in the requested format.
    #[error("robot model '{robot}' cannot be exported as {format}: {reason}")]
    Unsupported {
        /// Model name.
        robot: String,
        /// Format name.
        format: &'static str,
        /// Why.
        reason: String,
    },
    /// Bad intrinsics.
    #[error(transparent)]
    Intrinsics(#[from] CameraModelError),
    /// A bad hand-eye matrix.
    #[error("hand_eye: {0}")]
    HandEye(#[from] GeometryError),
    /// Kinematics failure (joint count).
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// JSON (de)serialisation.
    #[error("calibration.json: {0}")]
    Json(#[from] serde_json::Error),
    /// Options out of range.
    #[error("invalid options: {0}")]
    Options(String),
    /// A file that does not parse as the format.
    #[error("reading {format}: line {line}: {reason}")]
    Parse {
        /// Format name.
        format: &'static str,
        /// 1-based line (0 when not tied to a line).
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ExportFormat {
    /// `calibration.json`.
    Json,
    /// ROS `camera_info` YAML.
    Ros,
    /// OpenCV FileStorage YAML.
    OpenCv,
    /// URDF with calibrated joint origins.
    Urdf,
    /// UR `calibration.conf` (Universal Robots only).
    Ur,
}

impl ExportFormat {
    /// Every format, in documentation order.
    pub const ALL: [ExportFormat; 5] = [
        ExportFormat::Json,
        ExportFormat::Ros,
        ExportFormat::OpenCv,
        ExportFormat::Urdf,
        ExportFormat::Ur,
    ];

    /// Name used in `?format=`.
    pub fn name(self) -> &'static str {
        match self {
            ExportFormat::Json => "json",
            ExportFormat::Ros => "ros",
            ExportFormat::OpenCv => "opencv",
            ExportFormat::Urdf => "urdf",
            ExportFormat::Ur => "ur",
        }
    }

    /// Inverse of [`ExportFormat::name`] (case-insensitive).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(name.trim()))
    }

    /// MIME type of the file.
    pub fn content_type(self) -> &'static str {
        match self {
            ExportFormat::Json => "application/json",
            // RFC 9512 registers application/yaml; camera_info is plain YAML 1.1.
            ExportFormat::Ros => "application/yaml",
            // Not YAML to a generic YAML reader: PyYAML refuses OpenCV's `%YAML:1.0`
            // first line (which cv::FileStorage needs) and cannot construct
            // `!!opencv-matrix`. Served as what every reader can take it for, text.
            ExportFormat::OpenCv => "text/plain; charset=utf-8",
            ExportFormat::Urdf => "application/xml",
            ExportFormat::Ur => "text/plain; charset=utf-8",
        }
    }

    /// Download file name for version `version` of `robot` (only `[A-Za-z0-9_-]` kept).
    pub fn file_name(self, robot: &str, version: i64) -> String {
        let robot = safe_name(robot);
        let stem = format!("{robot}-v{version}");
        match self {
            ExportFormat::Json => format!("calibration-{stem}.json"),
            ExportFormat::Ros => format!("camera_info-{stem}.yaml"),
            ExportFormat::OpenCv => format!("opencv-{stem}.yml"),
            ExportFormat::Urdf => format!("{stem}.urdf"),
            ExportFormat::Ur => format!("calibration-{stem}.conf"),
        }
    }
}

/// `name` with every character outside `[A-Za-z0-9_-]` replaced by `_` (file names,
/// YAML scalars and XML names stay plain).
pub fn safe_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Writes `cal` (of robot `model`) in `format`; `image` is the camera resolution the
/// intrinsics belong to (pixels), used by the camera formats.
pub fn export(
    format: ExportFormat,
    cal: &Calibration,
    model: &RobotModel,
    image: ImageSize,
) -> Result<String, ExportError> {
    match format {
        ExportFormat::Json => {
            checked(cal, model)?;
            Ok(serde_json::to_string_pretty(cal)?)
        }
        ExportFormat::Ros => camera::ros_camera_info(cal, image),
        ExportFormat::OpenCv => camera::opencv_yaml(cal, image),
        ExportFormat::Urdf => urdf::urdf(cal, model),
        ExportFormat::Ur => ur::ur_calibration_conf(cal, model),
    }
}

/// Reads `calibration.json` back.
pub fn parse_json(text: &str) -> Result<Calibration, ExportError> {
    Ok(serde_json::from_str(text)?)
}

/// The calibrated MDH table and `t_ee_cam` after the checks of
/// [`Calibration::mdh_for`] and a model-name check.
pub(crate) fn checked(cal: &Calibration, model: &RobotModel) -> Result<(Mdh, Pose), ExportError> {
    if cal.robot != model.name {
        return Err(ExportError::ModelMismatch {
            calibration: cal.robot.clone(),
            model: model.name.clone(),
        });
    }
    let mdh = cal.mdh_for(&model.nominal)?;
    cal.intrinsics.validate()?;
    let t_ee_cam = pose_from_rows(&cal.hand_eye)?;
    Ok((mdh, t_ee_cam))
}

/// A float as the shortest decimal that reads back to the same `f64`, in YAML 1.1
/// float syntax: a mantissa with a dot and a signed exponent (`-4.25e-1`, `1.0e+0`).
pub fn fmt_f64(v: f64) -> String {
    let s = format!("{v:e}");
    let Some((mantissa, exp)) = s.split_once('e') else {
        return s; // inf / NaN: callers validate finiteness first
    };
    let mantissa = if mantissa.contains('.') {
        mantissa.to_string()
    } else {
        format!("{mantissa}.0")
    };
    let exp = if exp.starts_with('-') {
        exp.to_string()
    } else {
        format!("+{exp}")
    };
    format!("{mantissa}e{exp}")
}

/// Comma-separated [`fmt_f64`] values.
pub(crate) fn fmt_list(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| fmt_f64(*v))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Parses a float as written by [`fmt_f64`] (or any Rust-parsable float).
pub(crate) fn parse_f64(s: &str, format: &'static str, line: usize) -> Result<f64, ExportError> {
    let s = s.trim();
    s.parse::<f64>().map_err(|_| ExportError::Parse {
        format,
        line,
        reason: format!("'{s}' is not a number"),
    })
}

/// Parses `[a, b, c]` (brackets optional) into floats.
pub(crate) fn parse_list(
    s: &str,
    format: &'static str,
    line: usize,
) -> Result<Vec<f64>, ExportError> {
    let s = s.trim();
    let inner = s
        .strip_prefix('[')
        .and_then(|r| r.strip_suffix(']'))
        .unwrap_or(s);
    inner
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| parse_f64(t, format, line))
        .collect()
}

#[cfg(test)]
pub(crate) mod testing {
    //! Calibrations for the export tests: the nominal model with seeded perturbations.
    use super::*;
    use crate::calib::{CALIBRATION_FORMAT, ResidualSummary};
    use crate::camera_model::Intrinsics;
    use crate::geometry::{pose_to_rows, rot_zyx};
    use crate::kinematics::ParamKind;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};

    /// A perturbed calibration of `robot`: every MDH parameter moved by up to
    /// `scale` (m or rad), betas where the model has them, a generic hand-eye.
    pub fn perturbed(robot: &str, seed: u64, scale: f64) -> (RobotModel, Calibration) {
        let model = RobotModel::load(robot).expect("builtin");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut rows = model.nominal.rows.clone();
        for (row, kind) in model.nominal.parameters() {
            let v = if scale > 0.0 {
                rng.random_range(-scale..scale)
            } else {
                0.0
            };
            *rows[row].get_mut(kind) += if kind == ParamKind::Beta { v * 3.0 } else { v };
        }
        let rot = rot_zyx(0.1, -0.2, 1.6);
        let t_ee_cam = Isometry3::from_parts(
            Translation3::new(0.031, -0.052, 0.094),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let cal = Calibration {
            format: CALIBRATION_FORMAT.into(),
            robot: robot.into(),
            method: "ba".into(),
            mdh: rows,
            nominal: None,
            hand_eye: pose_to_rows(&t_ee_cam),
            intrinsics: Intrinsics {
                fx: 1385.2 + rng.random_range(-5.0..5.0),
                fy: 1383.9,
                cx: 961.7,
                cy: 539.4,
                k1: 0.11,
                k2: -0.24,
                p1: 0.0012,
                p2: -0.0007,
                k3: 0.09,
            },
            boards: vec![],
            fixed: vec![],
            std: Default::default(),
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
        (model, cal)
    }

    /// Seeded joint vectors within the model's limits.
    pub fn random_joints(model: &RobotModel, n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                model
                    .limits
                    .iter()
                    .map(|l| rng.random_range(l.lower..l.upper))
                    .collect()
            })
            .collect()
    }

    /// Largest difference of two poses: translation (m) and rotation-matrix entries.
    pub fn pose_error(a: &Pose, b: &Pose) -> f64 {
        (a.to_homogeneous() - b.to_homogeneous()).abs().max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip_in_yaml_syntax() {
        for v in [
            0.0,
            -0.0,
            1.0,
            1385.2,
            -0.425,
            std::f64::consts::FRAC_PI_2,
            1e-300,
            6.02e23,
            f64::MIN_POSITIVE,
        ] {
            let s = fmt_f64(v);
            assert!(
                s.contains('.') && (s.contains("e+") || s.contains("e-")),
                "{s}"
            );
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{s}");
        }
        assert_eq!(fmt_f64(1385.2), "1.3852e+3");
        assert_eq!(fmt_f64(1.0), "1.0e+0");
    }

    #[test]
    fn formats_parse_and_name_files() {
        for f in ExportFormat::ALL {
            assert_eq!(ExportFormat::parse(f.name()), Some(f));
        }
        assert_eq!(ExportFormat::parse("OpenCV"), Some(ExportFormat::OpenCv));
        assert_eq!(ExportFormat::parse("pdf"), None);
        assert_eq!(
            ExportFormat::Ros.file_name("ur5e/../x", 3),
            "camera_info-ur5e____x-v3.yaml"
        );
    }

    #[test]
    fn json_reads_back_identically() {
        let (model, cal) = testing::perturbed("panda", 1, 1e-3);
        let image = ImageSize {
            width: 1920,
            height: 1080,
        };
        let text = export(ExportFormat::Json, &cal, &model, image).unwrap();
        assert_eq!(parse_json(&text).unwrap(), cal);
        let (other, _) = testing::perturbed("ur5e", 1, 1e-3);
        assert!(matches!(
            export(ExportFormat::Json, &cal, &other, image),
            Err(ExportError::ModelMismatch { .. })
        ));
    }
}
