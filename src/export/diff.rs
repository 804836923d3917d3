//! Differences between two calibrations of one robot model: per parameter, and as the
//! "prediction drift", how far a point seen by the camera moves in the base frame when
//! one calibration replaces the other. The drift is what matters to a user of the
//! calibration (where will the arm think an observed object is?), and it is the
//! number scheduled re-calibration compares against its threshold.
//!
//! Prediction drift, precisely: for `samples` joint vectors `q` drawn uniformly within
//! the joint limits (ChaCha8 from `seed`, so two runs agree) and one point per pose in
//! the camera's optical frame, `p_cam = z (x, y, 1)` with depth `z` uniform in
//! `[min_depth_m, max_depth_m]` and `x, y` uniform in `[-max_tan, max_tan]` (inside a
//! typical field of view), the drift of that sample is
//! `| fk_a(q) T_ee_cam_a p_cam - fk_b(q) T_ee_cam_b p_cam |` in millimetres, both points
//! in the base frame. Intrinsics do not enter: the point is given in the camera frame.

use super::{ExportError, checked};
use crate::calib::Calibration;
use crate::camera_model::INTRINSIC_NAMES;
use crate::geometry::Pose;
use crate::kinematics::{RobotModel, fk};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// Tunables of [`prediction_drift`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftOptions {
    /// Number of (pose, point) samples; at least 1.
    pub samples: usize,
    /// Seed of the joint and point sampler.
    pub seed: u64,
    /// Nearest point depth in front of the camera, metres.
    pub min_depth_m: f64,
    /// Farthest point depth, metres.
    pub max_depth_m: f64,
    /// Largest `|x / z|` and `|y / z|` of the points (0.4 is about ±22°).
    pub max_tan: f64,
}

impl Default for DriftOptions {
    fn default() -> Self {
        DriftOptions {
            samples: 500,
            seed: 1,
            min_depth_m: 0.3,
            max_depth_m: 0.6,
            max_tan: 0.4,
        }
    }
}

/// Statistics of the prediction drift over the samples, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct DriftSummary {
    /// Samples used.
    pub samples: usize,
    /// Mean drift, mm.
    pub mean_mm: f64,
    /// Root-mean-square drift, mm.
    pub rms_mm: f64,
    /// 95th percentile, mm.
    pub p95_mm: f64,
    /// Largest drift, mm.
    pub max_mm: f64,
}

/// One parameter in both calibrations (display units: mm, deg, px or unitless `1`).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ParamDiff {
    /// Name (`joint3.d`, `fx`).
    pub name: String,
    /// Unit of `a`, `b` and `delta`.
    pub unit: &'static str,
    /// Value in the first calibration.
    pub a: f64,
    /// Value in the second.
    pub b: f64,
    /// `b - a`.
    pub delta: f64,
}

/// Change of the hand-eye transform `T_ee_cam` from `a` to `b`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct HandEyeDiff {
    /// `t_b - t_a`, flange frame, mm.
    pub translation_mm: [f64; 3],
    /// Its length, mm.
    pub translation_norm_mm: f64,
    /// Angle of `R_a^T R_b`, degrees.
    pub rotation_deg: f64,
}

/// Everything that differs between two calibrations.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationDiff {
    /// Robot model.
    pub robot: String,
    /// Every MDH parameter the model uses (beta only on rows that have it).
    pub kinematics: Vec<ParamDiff>,
    /// Hand-eye change.
    pub hand_eye: HandEyeDiff,
    /// Intrinsics.
    pub intrinsics: Vec<ParamDiff>,
    /// Prediction drift (see the module doc).
    pub drift: DriftSummary,
}

/// Prediction drift between calibrations `a` and `b` of `model` (module doc; mm).
pub fn prediction_drift(
    model: &RobotModel,
    a: &Calibration,
    b: &Calibration,
    opts: &DriftOptions,
) -> Result<DriftSummary, ExportError> {
    if a.robot != b.robot {
        return Err(ExportError::DifferentRobots {
            a: a.robot.clone(),
            b: b.robot.clone(),
        });
    }
    let bad = !(opts.samples >= 1
        && opts.min_depth_m > 0.0
        && opts.max_depth_m >= opts.min_depth_m
        && opts.max_tan >= 0.0
        && opts.max_depth_m.is_finite()
        && opts.max_tan.is_finite());
    if bad {
        return Err(ExportError::Options(format!(
            "drift needs samples >= 1, 0 < min_depth_m <= max_depth_m and max_tan >= 0; got {opts:?}"
        )));
    }
    let (mdh_a, he_a) = checked(a, model)?;
    let (mdh_b, he_b) = checked(b, model)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let mut d = Vec::with_capacity(opts.samples);
    let point = |t: &Pose, p: &Point3<f64>| t * p;
    for _ in 0..opts.samples {
        let q: Vec<f64> = model
            .limits
            .iter()
            .map(|l| rng.random_range(l.lower..=l.upper))
            .collect();
        let z = rng.random_range(opts.min_depth_m..=opts.max_depth_m);
        let x = rng.random_range(-opts.max_tan..=opts.max_tan);
        let y = rng.random_range(-opts.max_tan..=opts.max_tan);
        let p_cam = Point3::from(Vector3::new(x, y, 1.0) * z);
        let pa = point(&(fk(&mdh_a, &q)? * he_a), &p_cam);
        let pb = point(&(fk(&mdh_b, &q)? * he_b), &p_cam);
        d.push((pa - pb).norm() * 1e3);
    }
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let rms = (d.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    d.sort_by(f64::total_cmp);
    let p95 = d[((d.len() - 1) as f64 * 0.95).round() as usize];
    Ok(DriftSummary {
        samples: d.len(),
        mean_mm: mean,
        rms_mm: rms,
        p95_mm: p95,
        max_mm: d[d.len() - 1],
    })
}

/// Per-parameter differences and the prediction drift from `a` to `b`.
pub fn diff(
    model: &RobotModel,
    a: &Calibration,
    b: &Calibration,
    opts: &DriftOptions,
) -> Result<CalibrationDiff, ExportError> {
    let drift = prediction_drift(model, a, b, opts)?;
    let (mdh_a, he_a) = checked(a, model)?;
    let (mdh_b, he_b) = checked(b, model)?;
    let deg = 180.0 / std::f64::consts::PI;
    let kinematics = model
        .nominal
        .parameters()
        .into_iter()
        .map(|(row, kind)| {
            let (unit, scale) = if kind.is_angle() {
                ("deg", deg)
            } else {
                ("mm", 1e3)
            };
            let (va, vb) = (mdh_a.rows[row].get(kind), mdh_b.rows[row].get(kind));
            ParamDiff {
                name: model.nominal.param_name(row, kind),
                unit,
                a: va * scale,
                b: vb * scale,
                delta: (vb - va) * scale,
            }
        })
        .collect();
    let (ia, ib) = (a.intrinsics.to_array(), b.intrinsics.to_array());
    let intrinsics = INTRINSIC_NAMES
        .iter()
        .enumerate()
        .map(|(k, name)| ParamDiff {
            name: (*name).to_string(),
            unit: if k < 4 { "px" } else { "1" },
            a: ia[k],
            b: ib[k],
            delta: ib[k] - ia[k],
        })
        .collect();
    let dt = (he_b.translation.vector - he_a.translation.vector) * 1e3;
    Ok(CalibrationDiff {
        robot: a.robot.clone(),
        kinematics,
        hand_eye: HandEyeDiff {
            translation_mm: [dt.x, dt.y, dt.z],
            translation_norm_mm: dt.norm(),
            rotation_deg: (he_a.rotation.inverse() * he_b.rotation).angle() * deg,
        },
        intrinsics,
        drift,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::testing::perturbed;
    use crate::geometry::pose_to_rows;
    use nalgebra::{Isometry3, Translation3};

    #[test]
    fn a_calibration_does_not_drift_from_itself() {
        let (model, cal) = perturbed("panda", 1, 1e-3);
        let d = diff(&model, &cal, &cal, &DriftOptions::default()).unwrap();
        assert_eq!(d.drift.max_mm, 0.0);
        assert!(
            d.kinematics
                .iter()
                .chain(&d.intrinsics)
                .all(|p| p.delta == 0.0)
        );
        assert_eq!(d.hand_eye.translation_norm_mm, 0.0);
        assert_eq!(d.kinematics.len(), model.nominal.parameters().len());
    }

    #[test]
    fn a_camera_shift_drifts_by_exactly_its_length() {
        // Moving the camera 1 mm along the flange's x moves every predicted point 1 mm.
        let (model, a) = perturbed("ur5e", 2, 1e-3);
        let mut b = a.clone();
        let he = crate::geometry::pose_from_rows(&a.hand_eye).unwrap();
        b.hand_eye = pose_to_rows(
            &(Isometry3::from_parts(Translation3::new(1e-3, 0.0, 0.0), Default::default()) * he),
        );
        let d = prediction_drift(&model, &a, &b, &DriftOptions::default()).unwrap();
        assert!(
            (d.max_mm - 1.0).abs() < 1e-9 && (d.mean_mm - 1.0).abs() < 1e-9,
            "{d:?}"
        );
        let full = diff(&model, &a, &b, &DriftOptions::default()).unwrap();
        assert!((full.hand_eye.translation_norm_mm - 1.0).abs() < 1e-9);
        assert!(full.hand_eye.rotation_deg.abs() < 1e-9);
    }

    #[test]
    fn a_joint_offset_drifts_and_is_reported_in_degrees() {
        let (model, a) = perturbed("panda", 3, 1e-3);
        let mut b = a.clone();
        b.mdh[1].theta += 1e-3;
        let d = diff(&model, &a, &b, &DriftOptions::default()).unwrap();
        let p = d
            .kinematics
            .iter()
            .find(|p| p.name == "joint2.theta")
            .unwrap();
        assert!((p.delta - 1e-3 * 180.0 / std::f64::consts::PI).abs() < 1e-9);
        // 1 mrad at up to about 1.6 m from joint 2 (arm reach plus the 0.6 m point).
        assert!(
            d.drift.mean_mm > 0.1 && d.drift.max_mm < 1.7,
            "{:?}",
            d.drift
        );
        let (_, other) = perturbed("ur5e", 3, 1e-3);
        assert!(matches!(
            diff(&model, &a, &other, &DriftOptions::default()),
            Err(ExportError::DifferentRobots { .. })
        ));
        let bad = DriftOptions {
            samples: 0,
            ..Default::default()
        };
        assert!(matches!(
            prediction_drift(&model, &a, &b, &bad),
            Err(ExportError::Options(_))
        ));
    }
}
