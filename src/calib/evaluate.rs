//! Evaluation: the paper's metric on held-out captures and, in simulation, the true
//! errors that only a ground truth can give.
//!
//! Paper metric: for every ordered pair (i, j) of test captures at the same placement,
//! board poses come from PnP under the evaluated intrinsics; image j's corners are
//! lifted to the base frame through `t_base_ee(q_j) t_ee_cam t_cam_board_j`. The 3D
//! error is their distance to image i's lifted corners (mm); the 2D error is the
//! distance between image i's detected corners and the projection of image j's lifted
//! corners into camera i (px). Statistics run over all corners of all pairs.
//!
//! Point-in-camera error: the point 0.5 m in front of the camera at capture i,
//! expressed in the camera frame at capture j through the true and through the
//! evaluated model; gauge-free, so it measures what a calibration predicts. Where the
//! truth knows a capture's true flange pose (a simulated arm with error sources that no
//! kinematics explains), the truth's camera sits there rather than at its kinematics of
//! the reported joints ([`truth_metrics_at`]).

use super::pnp::{PnpOptions, solve_pnp};
use super::problem::Problem;
use crate::camera_model::Intrinsics;
use crate::geometry::Pose;
use crate::kinematics::gravity::Sag;
use crate::kinematics::{Mdh, ParamKind, fk};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// The parts of a calibration that predict observations.
#[derive(Debug, Clone)]
pub struct CameraArm {
    /// Kinematics.
    pub mdh: Mdh,
    /// `t_ee_cam`.
    pub t_ee_cam: Pose,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Joint deflection under gravity, where the calibration estimated compliance
    /// (`None`: a rigid arm).
    pub sag: Option<Sag>,
}

impl CameraArm {
    /// `t_base_ee` where the encoders read `q` (radians), the sag applied.
    pub fn t_base_ee(&self, q: &[f64]) -> Result<Pose, crate::kinematics::KinematicsError> {
        match &self.sag {
            Some(s) => fk(&self.mdh, &s.arm_joints(q)?),
            None => fk(&self.mdh, q),
        }
    }

    /// The encoder reading that puts the arm at `q_arm`, a configuration of the
    /// calibrated chain (an IK solution of `mdh`): `q_arm` itself for a rigid arm.
    pub fn encoder_joints(
        &self,
        q_arm: &[f64],
    ) -> Result<Vec<f64>, crate::kinematics::KinematicsError> {
        match &self.sag {
            Some(s) => s.encoder_joints(q_arm),
            None => Ok(q_arm.to_vec()),
        }
    }

    fn t_base_cam(&self, problem: &Problem, o: usize) -> Pose {
        let ob = &problem.observations[o];
        let ee = match (&ob.joints, &ob.flange_pose) {
            (Some(q), _) => self.t_base_ee(q).unwrap_or_else(|_| Pose::identity()),
            (None, Some(p)) => *p,
            _ => Pose::identity(),
        };
        ee * self.t_ee_cam
    }
}

/// Mean, standard deviation and RMS of a sample.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Stats {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Root mean square.
    pub rmse: f64,
    /// Largest value.
    pub max: f64,
    /// Sample size.
    pub count: usize,
}

impl Stats {
    /// Of a sample.
    pub fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let rmse = (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        Self {
            mean,
            std: var.sqrt(),
            rmse,
            max: v.iter().cloned().fold(0.0, f64::max),
            count: v.len(),
        }
    }
}

/// The paper's metric on the test split.
#[derive(Debug, Clone, Serialize)]
pub struct PaperMetric {
    /// 2D error, px.
    pub err2d_px: Stats,
    /// 3D error, mm.
    pub err3d_mm: Stats,
    /// Ordered pairs used.
    pub pairs: usize,
    /// Test captures used.
    pub captures: usize,
}

/// Errors against the truth (simulation).
#[derive(Debug, Clone, Serialize)]
pub struct TruthMetrics {
    /// Point-in-camera error over all ordered test pairs, mm.
    pub point_in_camera_mm: Stats,
    /// The same over pairs at the same placement, mm.
    pub point_in_camera_same_placement_mm: Stats,
    /// Gauge-aligned hand-eye error.
    pub hand_eye: HandEyeError,
    /// Intrinsics minus truth.
    pub intrinsics: Intrinsics,
    /// Largest gauge-free kinematic length error, mm, and angle error, degrees.
    pub kinematics: KinematicsError,
}

/// Hand-eye error after aligning the last joint's gauge.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct HandEyeError {
    /// Translation, mm.
    pub translation_mm: f64,
    /// Rotation, degrees.
    pub rotation_deg: f64,
}

/// Largest gauge-free kinematic parameter errors.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct KinematicsError {
    /// Lengths, mm.
    pub max_length_mm: f64,
    /// Angles, degrees.
    pub max_angle_deg: f64,
}

/// One test capture's share of the paper's metric: the errors of its corners over
/// every ordered pair (i, j) it is image i of.
#[derive(Debug, Clone, Serialize)]
pub struct ImageErrors {
    /// Index of the capture in `problem.observations`.
    pub observation: usize,
    /// Its placement.
    pub placement: usize,
    /// 2D errors of its corners over its pairs, px (pair by pair, corners in order).
    pub err2d_px: Vec<f64>,
    /// 3D errors of its corners over its pairs, mm.
    pub err3d_mm: Vec<f64>,
}

/// A test capture's board corners lifted into the base frame with the evaluated model
/// (PnP board pose under its intrinsics, then `t_base_ee(q) t_ee_cam`).
#[derive(Debug, Clone, Serialize)]
pub struct LiftedCorners {
    /// Index of the capture in `problem.observations`.
    pub observation: usize,
    /// Its placement.
    pub placement: usize,
    /// Corner positions in the base frame, metres, in the placement's common corner
    /// order.
    pub points_m: Vec<[f64; 3]>,
}

/// The paper's metric with what it is made of: per-capture errors and the lifted
/// corners (for plots of a calibration's consistency, paper Fig. 5).
#[derive(Debug, Clone, Serialize)]
pub struct PaperMetricDetail {
    /// The metric.
    pub metric: PaperMetric,
    /// Per test capture whose corners could be lifted, in observation order.
    pub images: Vec<ImageErrors>,
    /// The lifted corners of the same captures, in the same order.
    pub lifted: Vec<LiftedCorners>,
}

/// Computes the paper's metric on the test captures of `problem`. The corner order of
/// each test capture is matched to the first test capture of its placement (a
/// 180°-symmetric board may be detected either way round).
pub fn paper_metric(problem: &Problem, model: &CameraArm) -> PaperMetric {
    paper_metric_detail(problem, model).metric
}

/// [`paper_metric`] with its per-capture errors and the lifted corners.
pub fn paper_metric_detail(problem: &Problem, model: &CameraArm) -> PaperMetricDetail {
    let test = problem.test();
    let mut lifted: Vec<Option<Vec<Point3<f64>>>> = vec![None; problem.observations.len()];
    let mut corners: Vec<Vec<[f64; 2]>> = problem
        .observations
        .iter()
        .map(|o| o.corners.clone())
        .collect();
    let mut first_of: Vec<Option<usize>> = vec![None; problem.placements];
    for &o in &test {
        let t_base_cam = model.t_base_cam(problem, o);
        let lift = |px: &[[f64; 2]]| -> Option<Vec<Point3<f64>>> {
            let r = solve_pnp(
                &model.intrinsics,
                &problem.object_points,
                px,
                &PnpOptions::default(),
            )
            .ok()?;
            Some(
                problem
                    .object_points
                    .iter()
                    .map(|p| t_base_cam * (r.pose * p))
                    .collect(),
            )
        };
        let Some(mut pts) = lift(&corners[o]) else {
            continue;
        };
        let p = problem.observations[o].placement;
        if let Some(first) = first_of[p]
            && let Some(reference) = &lifted[first]
        {
            let mut rev = corners[o].clone();
            rev.reverse();
            if let Some(pts_rev) = lift(&rev) {
                let d = |a: &[Point3<f64>]| {
                    a.iter()
                        .zip(reference)
                        .map(|(x, y)| (x - y).norm())
                        .sum::<f64>()
                };
                if d(&pts_rev) < d(&pts) {
                    pts = pts_rev;
                    corners[o] = rev;
                }
            }
        } else {
            first_of[p] = Some(o);
        }
        lifted[o] = Some(pts);
    }
    let mut images = Vec::new();
    let mut out_lifted = Vec::new();
    let mut pairs = 0;
    for &i in &test {
        let Some(li) = &lifted[i] else { continue };
        let placement = problem.observations[i].placement;
        let mut img = ImageErrors {
            observation: i,
            placement,
            err2d_px: Vec::new(),
            err3d_mm: Vec::new(),
        };
        let t_cam_base_i = model.t_base_cam(problem, i).inverse();
        for &j in &test {
            if i == j || placement != problem.observations[j].placement {
                continue;
            }
            let Some(lj) = &lifted[j] else { continue };
            pairs += 1;
            for (k, (pi, pj)) in li.iter().zip(lj).enumerate() {
                img.err3d_mm.push((pi - pj).norm() * 1e3);
                if let Ok(px) = model.intrinsics.project(&(t_cam_base_i * pj).coords) {
                    img.err2d_px
                        .push((px.x - corners[i][k][0]).hypot(px.y - corners[i][k][1]));
                }
            }
        }
        images.push(img);
        out_lifted.push(LiftedCorners {
            observation: i,
            placement,
            points_m: li.iter().map(|p| [p.x, p.y, p.z]).collect(),
        });
    }
    let e2: Vec<f64> = images
        .iter()
        .flat_map(|m| m.err2d_px.iter().copied())
        .collect();
    let e3: Vec<f64> = images
        .iter()
        .flat_map(|m| m.err3d_mm.iter().copied())
        .collect();
    PaperMetricDetail {
        metric: PaperMetric {
            err2d_px: Stats::of(&e2),
            err3d_mm: Stats::of(&e3),
            pairs,
            captures: lifted.iter().filter(|l| l.is_some()).count(),
        },
        images,
        lifted: out_lifted,
    }
}

/// The camera relative to the last joint's axis frame at zero joint angle: everything
/// after the last `RotX TransX RotY`, which removes the gauge of the last joint's zero
/// offset and d and of the flange row.
fn wrist_to_camera(mdh: &Mdh, t_ee_cam: &Pose) -> Pose {
    let n = mdh.joints();
    let last = mdh.rows[n - 1];
    let f = mdh.rows[n];
    let rz = |a: f64| {
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a),
        )
    };
    let rx = |a: f64| {
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a),
        )
    };
    let ry = |a: f64| {
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a),
        )
    };
    rz(last.theta)
        * Isometry3::translation(0.0, 0.0, last.d)
        * rx(f.alpha)
        * Isometry3::translation(f.a, 0.0, 0.0)
        * ry(f.beta)
        * rz(f.theta)
        * Isometry3::translation(0.0, 0.0, f.d)
        * t_ee_cam
}

/// Point 0.5 m in front of the camera.
const PROBE_DEPTH_M: f64 = 0.5;

/// True errors of a model against the truth, over the test captures.
pub fn truth_metrics(problem: &Problem, model: &CameraArm, truth: &CameraArm) -> TruthMetrics {
    truth_metrics_at(problem, model, truth, &[])
}

/// [`truth_metrics`] with the true `t_base_ee` of observation `o` at
/// `true_t_base_ee[o]` where known; other observations (and all past the slice's end)
/// take the truth's kinematics of their joints.
pub fn truth_metrics_at(
    problem: &Problem,
    model: &CameraArm,
    truth: &CameraArm,
    true_t_base_ee: &[Option<Pose>],
) -> TruthMetrics {
    let test = problem.test();
    let cams: Vec<(Pose, Pose)> = test
        .iter()
        .map(|&o| {
            let tru = match true_t_base_ee.get(o).copied().flatten() {
                Some(ee) => ee * truth.t_ee_cam,
                None => truth.t_base_cam(problem, o),
            };
            (model.t_base_cam(problem, o), tru)
        })
        .collect();
    let probe = Point3::new(0.0, 0.0, PROBE_DEPTH_M);
    let mut all = Vec::new();
    let mut same = Vec::new();
    for (a, &i) in test.iter().enumerate() {
        for (b, &j) in test.iter().enumerate() {
            if i == j {
                continue;
            }
            let est = cams[b].0.inverse() * (cams[a].0 * probe);
            let tru = cams[b].1.inverse() * (cams[a].1 * probe);
            let d = (est - tru).norm() * 1e3;
            all.push(d);
            if problem.observations[i].placement == problem.observations[j].placement {
                same.push(d);
            }
        }
    }
    let we = wrist_to_camera(&model.mdh, &model.t_ee_cam);
    let wt = wrist_to_camera(&truth.mdh, &truth.t_ee_cam);
    let hand_eye = HandEyeError {
        translation_mm: (we.translation.vector - wt.translation.vector).norm() * 1e3,
        rotation_deg: (we.rotation * wt.rotation.inverse()).angle().to_degrees(),
    };
    let mut ki = model.intrinsics.to_array();
    for (v, t) in ki.iter_mut().zip(truth.intrinsics.to_array()) {
        *v -= t;
    }
    let n = model.mdh.joints();
    let (mut len, mut ang): (f64, f64) = (0.0, 0.0);
    for (row, kind) in model.mdh.parameters() {
        // Gauge-free: rows 2..N; the last joint's zero and d and rows with Hayati's
        // beta (whose d is redundant) are excluded, as are the first row and the flange.
        let gauge = row == 0
            || row >= n
            || (row == n - 1 && matches!(kind, ParamKind::Theta | ParamKind::D))
            || (model.mdh.has_beta[row] && kind == ParamKind::D);
        if gauge {
            continue;
        }
        let e = (model.mdh.rows[row].get(kind) - truth.mdh.rows[row].get(kind)).abs();
        if kind.is_angle() {
            ang = ang.max(e.to_degrees());
        } else {
            len = len.max(e * 1e3);
        }
    }
    TruthMetrics {
        point_in_camera_mm: Stats::of(&all),
        point_in_camera_same_placement_mm: Stats::of(&same),
        hand_eye,
        intrinsics: Intrinsics::from_array(&ki),
        kinematics: KinematicsError {
            max_length_mm: len,
            max_angle_deg: ang,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::corner_problem;
    use crate::sim::WorldOptions;

    #[test]
    fn true_flange_poses_replace_the_truths_kinematics_where_given() {
        let opts = WorldOptions {
            placements: 2,
            ..WorldOptions::default()
        };
        let (world, problem) = corner_problem(&opts, 3, 2, 3, 0.0).unwrap();
        let truth = CameraArm {
            mdh: world.true_mdh.clone(),
            t_ee_cam: world.t_ee_cam,
            intrinsics: world.intrinsics,
            sag: None,
        };
        // The truth against itself: no error, also with its own poses given explicitly.
        let own: Vec<Option<Pose>> = problem
            .observations
            .iter()
            .map(|o| fk(&truth.mdh, o.joints.as_ref().unwrap()).ok())
            .collect();
        let exact = truth_metrics_at(&problem, &truth, &truth, &own);
        assert!(exact.point_in_camera_mm.max < 1e-9);
        assert_eq!(
            truth_metrics(&problem, &truth, &truth)
                .point_in_camera_mm
                .max,
            truth_metrics_at(&problem, &truth, &truth, &[])
                .point_in_camera_mm
                .max
        );
        // One test capture whose arm really sat 0.5 mm off: the kinematics of its joints
        // (the truth's own model) now err against it, by about 0.5 mm at the probe.
        let o = problem.test()[0];
        let mut moved = own.clone();
        moved[o] = moved[o].map(|p| Isometry3::translation(0.0, 0.0, 5e-4) * p);
        let m = truth_metrics_at(&problem, &truth, &truth, &moved);
        assert!(
            m.point_in_camera_mm.max > 0.3 && m.point_in_camera_mm.max < 1.5,
            "{:?}",
            m.point_in_camera_mm
        );
    }
}
