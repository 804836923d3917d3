//! The approach validation move (paper section V.5, Fig. 7): locate a board with the
//! camera, compute its origin and normal in the base frame with a calibration, put the
//! tool centre `standoff` metres above the origin along the normal, and measure how far
//! from the normal line and from the target the tool centre ended up.
//!
//! The measure is the distance from the normal line because it is gauge-free: a
//! calibration may trade the flange's `d` and the last joint's zero offset against the
//! hand-eye transform (both predict every image equally well), which moves a tool
//! centre on the flange axis only along that axis, i.e. along the normal at the end
//! pose. The distance from the target point includes that along-axis part.
//!
//! Pure math: the caller moves the arm, grabs images and detects corners.
//! Frames follow [`crate::geometry`]: the board's z axis points into the board, so the
//! side the camera sees is `-z` and the target is `t_base_board * (0, 0, -standoff)`.
//!
//! About 600 lines of code; the rest of the file is its unit tests.

use crate::calib::{CameraArm, PnpOptions, reprojection_errors, solve_pnp};
use crate::geometry::Pose;
use crate::kinematics::{IkOptions, RobotModel, fk_all, solve_ik};
use crate::planner::Checker;
use crate::planner::path::segment_clear;
use crate::target::{BoardSpec, ImageSize};
use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The paper's approach standoff (its section V.5 and Fig. 7), metres: the default of
/// `[validation] standoff_m` and the experiments' validation move.
pub const PAPER_STANDOFF_M: f64 = 0.05;

/// Largest standoff accepted, metres (the paper uses [`PAPER_STANDOFF_M`]).
pub const MAX_STANDOFF_M: f64 = 0.5;

/// Fewest corners a partial view must show (spanning 2 rows and 2 columns).
pub const MIN_PARTIAL_CORNERS: usize = 6;

/// A corner of a partial view farther than this from its PnP reprojection is dropped
/// as an outlier (the worst one at a time, then PnP again), pixels.
pub const PARTIAL_OUTLIER_PX: f64 = 5.0;

/// Largest RMS reprojection error of an accepted partial view, pixels (a hand-eye-only
/// calibration's intrinsics reproject close views to ~1.5 px; wrong matches far worse).
pub const MAX_PARTIAL_RMS_PX: f64 = 3.0;

/// Why a validation move cannot be planned or measured.
#[derive(Debug, thiserror::Error)]
pub enum ValidationError {
    /// The board could not be located in the image.
    #[error("the board could not be located in the image: {0}")]
    Locate(String),
    /// Bad request values.
    #[error("invalid validation request: {0}")]
    Invalid(String),
    /// No joint solution puts the tool at the target.
    #[error("the approach pose is unreachable: {0}")]
    Unreachable(String),
    /// The end pose or the path to it collides.
    #[error("the approach motion is not collision-free: {0}")]
    Collision(String),
}

/// Where the calibration says the board is and where the tool should go.
#[derive(Debug, Clone)]
pub struct ApproachPlan {
    /// The board located with the calibration, `t_base_board`.
    pub t_base_board: Pose,
    /// Tool-centre target in the base frame, metres.
    pub target_in_base: Vector3<f64>,
    /// Unit normal of the board's visible side in the base frame.
    pub normal_in_base: Vector3<f64>,
    /// Flange pose that puts the tool centre at the target, `t_base_ee`.
    pub t_base_ee: Pose,
    /// Joints (radians) reaching `t_base_ee` under the calibration's kinematics.
    pub joints: Vec<f64>,
}

/// Offsets of a tool centre from the board's normal line and target point, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApproachOffsets {
    /// Distance from the normal line through the board origin, mm.
    pub from_normal_mm: f64,
    /// Distance from the target point `standoff` above the origin, mm.
    pub from_target_mm: f64,
    /// Height above the board plane along the normal, mm (the target is `standoff`).
    pub height_mm: f64,
}

/// `t_base_board` from one image: PnP with the calibration's intrinsics, then
/// `fk(q) * t_ee_cam * t_cam_board`.
pub fn locate_board(
    cal: &CameraArm,
    board: &BoardSpec,
    joints: &[f64],
    corners: &[[f64; 2]],
) -> Result<Pose, ValidationError> {
    let t_cam_board = board_in_camera(cal, board, corners)?;
    let t_base_ee = cal
        .t_base_ee(joints)
        .map_err(|e| ValidationError::Invalid(e.to_string()))?;
    Ok(t_base_ee * cal.t_ee_cam * t_cam_board)
}

/// `t_cam_board` from detected corners (all of the board's inner corners, OpenCV order).
pub fn board_in_camera(
    cal: &CameraArm,
    board: &BoardSpec,
    corners: &[[f64; 2]],
) -> Result<Pose, ValidationError> {
    if corners.len() != board.corner_count() {
        return Err(ValidationError::Locate(format!(
            "{} corners detected, the {}x{} board has {}",
            corners.len(),
            board.cols,
            board.rows,
            board.corner_count()
        )));
    }
    let pnp = solve_pnp(
        &cal.intrinsics,
        &board.object_points(),
        corners,
        &PnpOptions::default(),
    )
    .map_err(|e| ValidationError::Locate(e.to_string()))?;
    Ok(pnp.pose)
}

/// Clearance of the approach checks from the table and between capsules, metres (the
/// tool is meant to come close to the board, so less than the planner's).
pub const APPROACH_CLEARANCE_M: f64 = 0.005;

/// The collision checker of an approach: the robot's capsules and a table at `table_z`
/// (base frame, metres); `None` when the robot has no collision model.
pub fn approach_checker(model: &RobotModel, table_z: f64) -> Option<Checker> {
    crate::planner::CollisionModel::for_robot(model, None)
        .ok()
        .map(|m| {
            let env = crate::planner::Environment {
                table_z: Some(table_z),
                boxes: Vec::new(),
            };
            Checker::new(m, env, APPROACH_CLEARANCE_M, APPROACH_CLEARANCE_M)
        })
}

/// Plans the approach: target `standoff_m` above the board origin along the visible
/// normal, tool z axis pointing into the board, the rotation about the normal kept as
/// close as possible to the flange's at `seed` (so the wrist turns little), and joints
/// by IK under the calibration's kinematics starting at `seed`.
///
/// `tool_in_ee`: tool centre in the flange frame, metres. `checker`, when given, must
/// clear the end pose and the straight joint-space path from `seed`.
pub fn plan_approach(
    model: &RobotModel,
    cal: &CameraArm,
    t_base_board: &Pose,
    seed: &[f64],
    tool_in_ee: &Vector3<f64>,
    standoff_m: f64,
    checker: Option<&Checker>,
) -> Result<ApproachPlan, ValidationError> {
    plan_approach_in_view(
        model,
        cal,
        t_base_board,
        seed,
        tool_in_ee,
        standoff_m,
        checker,
        None,
    )
}

/// What the camera should see at the end of the approach: the board and the image size.
#[derive(Debug, Clone, Copy)]
pub struct ApproachView {
    /// The board located by `t_base_board`.
    pub board: BoardSpec,
    /// The camera's image size, pixels.
    pub image: ImageSize,
}

/// Margin (pixels) inside the image border within which a predicted corner counts as in
/// view for [`plan_approach_in_view`].
pub const VIEW_MARGIN_PX: f64 = 40.0;

/// Like [`plan_approach`], but when `view` is given the rotation about the normal is
/// chosen to show the camera as many of the board's inner corners as possible at the end
/// pose (predicted with the calibration; corners at least [`VIEW_MARGIN_PX`] inside the
/// image), so that the camera can measure there; among yaws showing equally many, the one
/// nearest the seed's flange rotation comes first. At a 5 cm standoff the camera is ~0.13
/// m from the board and sees only a patch of it, so the yaw decides how much.
// The planner's inputs are independent; a struct would only rename them.
#[allow(clippy::too_many_arguments)]
pub fn plan_approach_in_view(
    model: &RobotModel,
    cal: &CameraArm,
    t_base_board: &Pose,
    seed: &[f64],
    tool_in_ee: &Vector3<f64>,
    standoff_m: f64,
    checker: Option<&Checker>,
    view: Option<&ApproachView>,
) -> Result<ApproachPlan, ValidationError> {
    if !(standoff_m > 0.0 && standoff_m <= MAX_STANDOFF_M) {
        return Err(ValidationError::Invalid(format!(
            "standoff {standoff_m} m is outside (0, {MAX_STANDOFF_M}] m"
        )));
    }
    if !tool_in_ee.iter().all(|v| v.is_finite()) {
        return Err(ValidationError::Invalid(
            "the tool centre offset is not finite".into(),
        ));
    }
    let normal = -(t_base_board.rotation * Vector3::z());
    let origin = t_base_board.translation.vector;
    let target = origin + standoff_m * normal;
    let t_seed = cal
        .t_base_ee(seed)
        .map_err(|e| ValidationError::Invalid(e.to_string()))?;
    // Tool z into the board; x from the seed flange's x projected on the board plane.
    let z = -normal;
    let x_seed = t_seed.rotation * Vector3::x();
    let mut x = x_seed - z * z.dot(&x_seed);
    if x.norm() < 1e-6 {
        x = t_seed.rotation * Vector3::y();
        x -= z * z.dot(&x);
    }
    let x0 = x.normalize();
    let ik = IkOptions {
        position_tolerance: 1e-7,
        rotation_tolerance: 1e-7,
        ..IkOptions::default()
    };
    // Far targets may need a different arm configuration than the seed's: a few
    // fixed extra IK seeds (home and the middle of the limits with each elbow sign).
    let mid: Vec<f64> = model
        .limits
        .iter()
        .map(|l| 0.5 * (l.lower + l.upper))
        .collect();
    let mut extra_seeds = vec![model.home.clone(), mid.clone()];
    for k in 0..mid.len() {
        for f in [-0.5, 0.5] {
            let mut q = model.home.clone();
            let l = &model.limits[k];
            q[k] = (q[k] + f * (l.upper - l.lower) * 0.5).clamp(l.lower, l.upper);
            extra_seeds.push(q);
        }
    }
    // Contacts the arm is already in at the seed are tolerated on the way out (a
    // capsule model is fatter than the arm); any new one stops the move.
    let mut tolerated = Vec::new();
    if let (Some(c), Ok(frames)) = (checker, fk_all(&cal.mdh, seed)) {
        while let Some(contact) = c.check_except(&frames, &tolerated) {
            tolerated.push(contact);
        }
    }
    let check = |q: &[f64]| {
        checker.and_then(|c| {
            fk_all(&cal.mdh, q)
                .ok()
                .and_then(|frames| c.check_except(&frames, &tolerated))
        })
    };
    // The rotation about the normal is free: try the seed's first, then turn away
    // from it in 30° steps either way until a reachable, collision-free pose appears
    // (with a view preference: the yaws showing more corners first).
    let flange_at = |yaw: f64| {
        let x = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(z), yaw) * x0;
        let y = z.cross(&x);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let rotation = UnitQuaternion::from_rotation_matrix(&r);
        let position = target - (rotation * tool_in_ee);
        Pose::from_parts(Translation3::from(position), rotation)
    };
    let mut yaws: Vec<f64> = (0..12i32)
        .map(|step| {
            let k = (step + 1) / 2;
            (if step % 2 == 1 { k } else { -k }) as f64 * 30f64.to_radians()
        })
        .collect();
    if let Some(v) = view {
        let seen = |yaw: f64| corners_in_view(cal, v, &flange_at(yaw), t_base_board);
        let mut scored: Vec<(usize, f64)> = yaws.iter().map(|&y| (seen(y), y)).collect();
        // Stable: equal counts keep the seed-nearest order.
        scored.sort_by_key(|s| std::cmp::Reverse(s.0));
        yaws = scored.into_iter().map(|(_, y)| y).collect();
    }
    let mut last = ValidationError::Unreachable("no yaw tried".into());
    for yaw in yaws {
        let t_base_ee = flange_at(yaw);
        // IK on the calibrated chain finds where the arm must stand; the command is
        // the encoder reading that puts it there under its sag.
        let joints = match solve_ik(model, &cal.mdh, &t_base_ee, &[seed.to_vec()], &ik)
            .or_else(|_| solve_ik(model, &cal.mdh, &t_base_ee, &extra_seeds, &ik))
            .map_err(|e| e.to_string())
            .and_then(|q| cal.encoder_joints(&q).map_err(|e| e.to_string()))
        {
            Ok(q) => q,
            Err(e) => {
                if !matches!(last, ValidationError::Collision(_)) {
                    last = ValidationError::Unreachable(e);
                }
                continue;
            }
        };
        if let Some(contact) = check(&joints) {
            last = ValidationError::Collision(format!("at the end pose: {contact:?}"));
            continue;
        }
        if checker.is_some() && !segment_clear(seed, &joints, 0.01, &|q| check(q).is_none()) {
            last = ValidationError::Collision(
                "the straight joint path from the current pose passes a contact".into(),
            );
            continue;
        }
        return Ok(ApproachPlan {
            t_base_board: *t_base_board,
            target_in_base: target,
            normal_in_base: normal,
            t_base_ee,
            joints,
        });
    }
    Err(last)
}

/// How many of the board's inner corners the calibration predicts at least
/// [`VIEW_MARGIN_PX`] inside the image with the flange at `t_base_ee`.
fn corners_in_view(
    cal: &CameraArm,
    v: &ApproachView,
    t_base_ee: &Pose,
    t_base_board: &Pose,
) -> usize {
    let t_cam_board = (t_base_ee * cal.t_ee_cam).inverse() * t_base_board;
    let (w, h) = (v.image.width as f64, v.image.height as f64);
    let m = VIEW_MARGIN_PX;
    v.board
        .object_points()
        .iter()
        .filter(|p| {
            let pc = t_cam_board * *p;
            // In front, and inside the undistorted field of view (no folded-back points).
            if !(pc.z > 1e-3) || (pc.x / pc.z).abs() > 2.0 || (pc.y / pc.z).abs() > 2.0 {
                return false;
            }
            cal.intrinsics
                .project(&pc.coords)
                .is_ok_and(|u| u.x >= m && u.y >= m && u.x <= w - 1.0 - m && u.y <= h - 1.0 - m)
        })
        .count()
}

/// The same board seen turned by 180° about its normal: a 7x5 inner-corner board looks
/// identical, so a detector may number its corners from the opposite corner, and the
/// "origin" it reports is then the opposite inner corner. Returns `t_base_board` of
/// that numbering.
pub fn turned_board(board: &BoardSpec, t_base_board: &Pose) -> Pose {
    let s = board.square_mm * 1e-3;
    let w = (board.cols.saturating_sub(1)) as f64 * s;
    let h = (board.rows.saturating_sub(1)) as f64 * s;
    let turn = Pose::from_parts(
        Translation3::new(w, h, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    t_base_board * turn
}

/// Of a board pose and its [`turned_board`], the one whose origin is nearer `located`'s:
/// the numbering a located board was detected in, for comparing it with a truth.
pub fn same_numbering(board: &BoardSpec, t_base_board: &Pose, located: &Pose) -> Pose {
    let turned = turned_board(board, t_base_board);
    let d = |p: &Pose| (p.translation.vector - located.translation.vector).norm();
    if d(&turned) < d(t_base_board) {
        turned
    } else {
        *t_base_board
    }
}

/// Offsets of a tool centre (base frame, metres) from a board's normal line and from
/// the target `standoff_m` above its origin.
pub fn approach_offsets(
    t_base_board: &Pose,
    standoff_m: f64,
    tool_in_base: &Vector3<f64>,
) -> ApproachOffsets {
    let in_board = t_base_board.inverse_transform_point(&Point3::from(*tool_in_base));
    offsets_in_board(&in_board.coords, standoff_m)
}

/// The offsets as the camera sees them at the end pose: the board located by PnP in
/// the final image, the tool centre placed in the camera frame by the calibration's
/// hand-eye transform. Biased by that transform's own error, like any camera reading.
pub fn camera_measured_offsets(
    cal: &CameraArm,
    t_cam_board: &Pose,
    tool_in_ee: &Vector3<f64>,
    standoff_m: f64,
) -> ApproachOffsets {
    let tool_in_cam = cal
        .t_ee_cam
        .inverse_transform_point(&Point3::from(*tool_in_ee));
    let in_board = t_cam_board.inverse_transform_point(&tool_in_cam);
    offsets_in_board(&in_board.coords, standoff_m)
}

/// The board's inner corners (OpenCV order, as numbered by `t_base_board`) where the
/// calibration predicts them in the image taken at `joints`: each board point `X` is
/// projected as `(fk(q) * t_ee_cam)^-1 * t_base_board * X` with the calibration's
/// intrinsics. Pixels, pixel centres at integers; `None` for points behind the camera or
/// outside the distortion model's range. The prior of
/// [`crate::vision::refine_predicted_corners`].
pub fn predict_corners(
    cal: &CameraArm,
    board: &BoardSpec,
    joints: &[f64],
    t_base_board: &Pose,
) -> Result<Vec<Option<[f64; 2]>>, ValidationError> {
    let t_cam_board = predicted_board_in_camera(cal, joints, t_base_board)?;
    Ok(board
        .object_points()
        .iter()
        .map(|p| {
            let pc = t_cam_board * p;
            if !(pc.z > 1e-6) {
                return None;
            }
            cal.intrinsics
                .project(&pc.coords)
                .ok()
                .filter(|u| u.x.is_finite() && u.y.is_finite())
                .map(|u| [u.x, u.y])
        })
        .collect())
}

/// `t_cam_board` the calibration predicts at `joints` for a board at `t_base_board`.
fn predicted_board_in_camera(
    cal: &CameraArm,
    joints: &[f64],
    t_base_board: &Pose,
) -> Result<Pose, ValidationError> {
    let t_base_ee = cal
        .t_base_ee(joints)
        .map_err(|e| ValidationError::Invalid(e.to_string()))?;
    Ok((t_base_ee * cal.t_ee_cam).inverse() * t_base_board)
}

/// The board located in an image that shows only part of it.
#[derive(Debug, Clone)]
pub struct PartialView {
    /// `t_cam_board` by PnP on the corners used, numbered like the prediction's board.
    pub t_cam_board: Pose,
    /// Indices (OpenCV order) of the corners the pose rests on, after outlier removal.
    pub corners_used: Vec<usize>,
    /// Corners the image refinement accepted, before outlier removal.
    pub corners_found: usize,
    /// RMS reprojection error over the corners used, pixels.
    pub rms_px: f64,
    /// How far the measured board origin is from the predicted one, in the camera frame,
    /// mm: the prior's error at the end pose.
    pub prior_error_mm: f64,
}

/// The camera's reading at an end pose that shows part of the board.
#[derive(Debug, Clone)]
pub struct PartialMeasurement {
    /// The board as the camera sees it.
    pub view: PartialView,
    /// The tool centre's offsets from its normal line and target as the camera sees them
    /// ([`camera_measured_offsets`] with `view.t_cam_board`).
    pub offsets: ApproachOffsets,
}

/// `t_cam_board` from some of the board's inner corners: `corners[i]` is corner `i`
/// (OpenCV order) in pixels or `None` if not found. Needs at least
/// [`MIN_PARTIAL_CORNERS`] spanning two rows and two columns (not collinear). PnP with
/// the calibration's intrinsics; while a corner reprojects more than
/// [`PARTIAL_OUTLIER_PX`] off, the worst is dropped and PnP repeated; the result must have
/// an RMS of at most [`MAX_PARTIAL_RMS_PX`]. `prior_error_mm` is left 0.
pub fn board_from_partial_view(
    cal: &CameraArm,
    board: &BoardSpec,
    corners: &[Option<[f64; 2]>],
) -> Result<PartialView, ValidationError> {
    if corners.len() != board.corner_count() {
        return Err(ValidationError::Invalid(format!(
            "{} corner slots given, the {}x{} board has {}",
            corners.len(),
            board.cols,
            board.rows,
            board.corner_count()
        )));
    }
    let object = board.object_points();
    let mut used: Vec<usize> = (0..corners.len())
        .filter(|&i| corners[i].is_some_and(|c| c[0].is_finite() && c[1].is_finite()))
        .collect();
    let found = used.len();
    let opts = PnpOptions {
        inlier_threshold_px: f64::INFINITY,
        ..PnpOptions::default()
    };
    loop {
        let rows = distinct(used.iter().map(|i| i / board.cols));
        let cols = distinct(used.iter().map(|i| i % board.cols));
        if used.len() < MIN_PARTIAL_CORNERS || rows < 2 || cols < 2 {
            return Err(ValidationError::Locate(format!(
                "{} consistent corners in {rows} rows and {cols} columns of the {} found; \
                 the pose needs at least {MIN_PARTIAL_CORNERS} in 2 rows and 2 columns",
                used.len(),
                found
            )));
        }
        let obj: Vec<_> = used.iter().map(|&i| object[i]).collect();
        let px: Vec<[f64; 2]> = used.iter().filter_map(|&i| corners[i]).collect();
        let pnp = solve_pnp(&cal.intrinsics, &obj, &px, &opts)
            .map_err(|e| ValidationError::Locate(e.to_string()))?;
        let errs = reprojection_errors(&cal.intrinsics, &obj, &px, &pnp.pose);
        let worst = (0..errs.len()).max_by(|&a, &b| errs[a].total_cmp(&errs[b]));
        match worst {
            Some(k) if !(errs[k] <= PARTIAL_OUTLIER_PX) => {
                used.remove(k);
            }
            _ => {
                let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
                if !(rms <= MAX_PARTIAL_RMS_PX) {
                    return Err(ValidationError::Locate(format!(
                        "the {} corners reproject with an RMS of {rms:.2} px, more than \
                         {MAX_PARTIAL_RMS_PX} px: not a consistent view of the board",
                        used.len()
                    )));
                }
                return Ok(PartialView {
                    t_cam_board: pnp.pose,
                    corners_used: used,
                    corners_found: found,
                    rms_px: rms,
                    prior_error_mm: 0.0,
                });
            }
        }
    }
}

fn distinct(v: impl Iterator<Item = usize>) -> usize {
    let mut v: Vec<usize> = v.collect();
    v.sort_unstable();
    v.dedup();
    v.len()
}

/// The camera's reading at the end pose from a partial view: `corners` are the image's
/// corners refined from [`predict_corners`]`(cal, board, joints, t_base_board)` (same
/// numbering), the pose is [`board_from_partial_view`] and the offsets are
/// [`camera_measured_offsets`] of the tool centre `tool_in_ee` (flange frame, metres)
/// for `standoff_m` (metres). Also reports how far the measured board is from the
/// predicted one.
pub fn measure_partial_view(
    cal: &CameraArm,
    board: &BoardSpec,
    joints: &[f64],
    t_base_board: &Pose,
    corners: &[Option<[f64; 2]>],
    tool_in_ee: &Vector3<f64>,
    standoff_m: f64,
) -> Result<PartialMeasurement, ValidationError> {
    let predicted = predicted_board_in_camera(cal, joints, t_base_board)?;
    let mut view = board_from_partial_view(cal, board, corners)?;
    view.prior_error_mm =
        (view.t_cam_board.translation.vector - predicted.translation.vector).norm() * 1e3;
    let offsets = camera_measured_offsets(cal, &view.t_cam_board, tool_in_ee, standoff_m);
    Ok(PartialMeasurement { view, offsets })
}

fn offsets_in_board(p: &Vector3<f64>, standoff_m: f64) -> ApproachOffsets {
    let target = Vector3::new(0.0, 0.0, -standoff_m);
    ApproachOffsets {
        from_normal_mm: p.xy().norm() * 1e3,
        from_target_mm: (p - target).norm() * 1e3,
        height_mm: -p.z * 1e3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::true_model;
    use crate::kinematics::fk;
    use crate::sim::{World, WorldOptions};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn world(seed: u64) -> (World, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let w = World::new(&WorldOptions::default(), &mut rng).unwrap();
        (w, rng)
    }

    /// With the true model and exact corners the tool centre lands on the target.
    #[test]
    fn true_calibration_reaches_the_target_exactly() {
        let (w, mut rng) = world(3);
        let truth = true_model(&w);
        let q0 = w.sample_view(0, None, &mut rng).unwrap();
        let corners = w.project_corners(&q0, 0).unwrap().unwrap();
        let board = locate_board(&truth, &w.board, &q0, &corners).unwrap();
        assert!((board.translation.vector - w.boards[0].translation.vector).norm() < 1e-6);
        let tool = Vector3::new(0.0, 0.0, 0.1034);
        let plan = plan_approach(&w.model, &truth, &board, &q0, &tool, 0.05, None).unwrap();
        let reached = fk(&truth.mdh, &plan.joints).unwrap() * Point3::from(tool);
        let off = approach_offsets(&w.boards[0], 0.05, &reached.coords);
        assert!(off.from_normal_mm < 1e-3, "{off:?}");
        assert!(off.from_target_mm < 1e-3, "{off:?}");
        assert!((off.height_mm - 50.0).abs() < 1e-3, "{off:?}");
        // The tool's z axis points into the board.
        let z_tool = fk(&truth.mdh, &plan.joints).unwrap().rotation * Vector3::z();
        let z_board = w.boards[0].rotation * Vector3::z();
        assert!(z_tool.dot(&z_board) > 1.0 - 1e-9);
    }

    /// A calibration with a sag commands the joints at which the sagging arm, not the
    /// rigid chain, reaches the target; ignoring the sag misses it.
    #[test]
    fn a_sagging_arm_is_commanded_where_its_sag_puts_it_on_target() {
        let (w, mut rng) = world(3);
        let sag = crate::kinematics::gravity::Sag {
            compliance: vec![0.0, 5e-5, 6e-5, 5e-5, 2e-4, 2e-4, 2e-4],
            nominal: w.model.nominal.clone(),
            inertials: w.model.inertials.clone().unwrap(),
            payload: crate::kinematics::gravity::Payload {
                mass_kg: 1.0,
                com_m: [0.0, 0.0, 0.08],
            },
        };
        let sagging = CameraArm {
            sag: Some(sag.clone()),
            ..true_model(&w)
        };
        let q0 = w.sample_view(0, None, &mut rng).unwrap();
        // The corners the sagging arm's camera really sees at the reading q0.
        let at_q0 = fk(&w.true_mdh, &sag.arm_joints(&q0).unwrap()).unwrap();
        let corners = w.project_corners_at(&at_q0, 0).unwrap();
        let board = locate_board(&sagging, &w.board, &q0, &corners).unwrap();
        assert!((board.translation.vector - w.boards[0].translation.vector).norm() < 1e-6);
        let tool = Vector3::new(0.0, 0.0, 0.1034);
        let plan = plan_approach(&w.model, &sagging, &board, &q0, &tool, 0.05, None).unwrap();
        let reach = |q: &[f64]| {
            let t = fk(&w.true_mdh, &sag.arm_joints(q).unwrap()).unwrap();
            approach_offsets(&w.boards[0], 0.05, &(t * Point3::from(tool)).coords)
        };
        let off = reach(&plan.joints);
        assert!(off.from_target_mm < 1e-3, "{off:?}");
        // Commanding the rigid chain's IK solution leaves the sag in the result.
        let rigid =
            plan_approach(&w.model, &true_model(&w), &board, &q0, &tool, 0.05, None).unwrap();
        assert!(
            reach(&rigid.joints).from_target_mm > 0.1,
            "{:?}",
            reach(&rigid.joints)
        );
    }

    /// Nominal kinematics miss the normal line by millimetres on the simulated cell.
    #[test]
    fn nominal_kinematics_miss_the_normal_line() {
        let (w, mut rng) = world(5);
        let mut nominal = true_model(&w);
        nominal.mdh = w.model.nominal.clone();
        nominal.t_ee_cam = w.t_ee_cam_nominal;
        let tool = Vector3::new(0.0, 0.0, 0.1034);
        let mut worst = 0.0f64;
        for p in 0..w.boards.len() {
            let q0 = w.sample_view(p, None, &mut rng).unwrap();
            let corners = w.project_corners(&q0, p).unwrap().unwrap();
            let board = locate_board(&nominal, &w.board, &q0, &corners).unwrap();
            let plan = plan_approach(&w.model, &nominal, &board, &q0, &tool, 0.05, None).unwrap();
            let reached = fk(&w.true_mdh, &plan.joints).unwrap() * Point3::from(tool);
            worst = worst.max(approach_offsets(&w.boards[p], 0.05, &reached.coords).from_normal_mm);
        }
        assert!(worst > 1.0, "nominal worst offset {worst} mm");
    }

    #[test]
    fn camera_reading_matches_geometry() {
        let (w, _) = world(1);
        let truth = true_model(&w);
        let tool = Vector3::new(0.001, -0.002, 0.1);
        // Tool 50 mm above the origin, 3 mm off the normal along x.
        let t_cam_board = Pose::from_parts(
            Translation3::new(0.02, 0.01, 0.2),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let tool_in_cam = truth.t_ee_cam.inverse_transform_point(&Point3::from(tool));
        let in_board = t_cam_board.inverse_transform_point(&tool_in_cam);
        let off = camera_measured_offsets(&truth, &t_cam_board, &tool, 0.05);
        assert!((off.from_normal_mm - in_board.coords.xy().norm() * 1e3).abs() < 1e-9);
        assert!((off.height_mm + in_board.z * 1e3).abs() < 1e-9);
    }

    #[test]
    fn turned_board_numbers_corners_from_the_opposite_corner() {
        let (w, _) = world(4);
        let t = w.boards[0];
        let turned = turned_board(&w.board, &t);
        let pts = w.board.object_points();
        let n = pts.len();
        for (i, p) in pts.iter().enumerate() {
            let a = t * pts[n - 1 - i];
            let b = turned * p;
            assert!((a - b).norm() < 1e-12);
        }
        assert_eq!(same_numbering(&w.board, &t, &turned), turned);
        assert_eq!(same_numbering(&w.board, &t, &t), t);
    }

    /// At the end of the move (5 cm standoff) the camera sees part of the board; the
    /// corners found from the calibration's prediction give the true offsets.
    #[test]
    fn partial_view_at_the_end_pose_measures_the_offsets() {
        use crate::sim::{RenderOptions, render_board};
        use crate::vision::{PredictedCornerOptions, refine_predicted_corners};
        let (w, mut rng) = world(3);
        let truth = true_model(&w);
        let tool = Vector3::new(0.0, 0.0, 0.1034);
        let mut measured = 0;
        for p in 0..w.boards.len() {
            let Ok(q0) = w.sample_view(p, None, &mut rng) else {
                continue;
            };
            let Ok(plan) = plan_approach(&w.model, &truth, &w.boards[p], &q0, &tool, 0.05, None)
            else {
                eprintln!("placement {p}: unreachable");
                continue;
            };
            let t_cam_board = w.t_base_cam(&plan.joints).unwrap().inverse() * w.boards[p];
            let img = render_board(
                &w.intrinsics,
                w.image,
                &w.board,
                &t_cam_board,
                &RenderOptions::default(),
                &mut rng,
            );
            let predicted = predict_corners(&truth, &w.board, &plan.joints, &w.boards[p]).unwrap();
            let pred: Vec<[f64; 2]> = predicted
                .iter()
                .map(|c| c.unwrap_or([f64::NAN; 2]))
                .collect();
            let corners =
                refine_predicted_corners(&img, &pred, &PredictedCornerOptions::default()).unwrap();
            let Ok(m) = measure_partial_view(
                &truth,
                &w.board,
                &plan.joints,
                &w.boards[p],
                &corners,
                &tool,
                0.05,
            ) else {
                // Too few corners in view for a pose (the camera looks past the board).
                eprintln!(
                    "placement {p}: {} corners found",
                    corners.iter().flatten().count()
                );
                continue;
            };
            measured += 1;
            let reached = fk(&w.true_mdh, &plan.joints).unwrap() * Point3::from(tool);
            let want = approach_offsets(&w.boards[p], 0.05, &reached.coords);
            eprintln!(
                "placement {p}: {} of {} corners, rms {:.3} px, camera {:?} truth {:?}",
                m.view.corners_used.len(),
                m.view.corners_found,
                m.view.rms_px,
                m.offsets,
                want
            );
            assert!(m.view.corners_used.len() >= MIN_PARTIAL_CORNERS);
            assert!(m.view.rms_px < 0.2, "{:?}", m.view);
            assert!(m.view.prior_error_mm < 0.5, "{:?}", m.view);
            assert!((m.offsets.from_normal_mm - want.from_normal_mm).abs() < 0.1);
            assert!((m.offsets.height_mm - want.height_mm).abs() < 0.2);
        }
        assert!(measured >= 2, "only {measured} placements measured");
    }

    #[test]
    fn partial_view_needs_enough_consistent_corners() {
        let (w, mut rng) = world(2);
        let truth = true_model(&w);
        let q0 = w.sample_view(0, None, &mut rng).unwrap();
        let all = w.project_corners(&q0, 0).unwrap().unwrap();
        let some = |keep: &dyn Fn(usize) -> bool| -> Vec<Option<[f64; 2]>> {
            (0..all.len()).map(|i| keep(i).then_some(all[i])).collect()
        };
        let cols = w.board.cols;
        // One full row: collinear.
        let e = board_from_partial_view(&truth, &w.board, &some(&|i| i < cols));
        assert!(matches!(e, Err(ValidationError::Locate(m)) if m.contains("1 rows")));
        // Five corners in two rows: too few.
        let e = board_from_partial_view(
            &truth,
            &w.board,
            &some(&|i| i % cols < 3 && i < 2 * cols && i != cols + 2),
        );
        assert!(matches!(e, Err(ValidationError::Locate(_))), "{e:?}");
        // Eight corners in two rows, one of them 20 px off: dropped as an outlier.
        let mut c = some(&|i| i % cols < 4 && i < 2 * cols);
        c[1] = c[1].map(|p| [p[0] + 20.0, p[1]]);
        let v = board_from_partial_view(&truth, &w.board, &c).unwrap();
        assert_eq!(v.corners_found, 8);
        assert_eq!(v.corners_used.len(), 7);
        assert!(!v.corners_used.contains(&1));
        assert!(v.rms_px < 1e-6, "{v:?}");
        let t = w.t_base_cam(&q0).unwrap().inverse() * w.boards[0];
        assert!((v.t_cam_board.translation.vector - t.translation.vector).norm() < 1e-6);
        // Inconsistent corners (a scrambled view): refused.
        let mut c = some(&|i| i % cols < 4 && i < 3 * cols);
        for (k, p) in c.iter_mut().enumerate() {
            *p = p.map(|p| {
                [
                    p[0] + 30.0 * (k as f64 * 1.7).sin(),
                    p[1] + 30.0 * (k as f64).cos(),
                ]
            });
        }
        assert!(matches!(
            board_from_partial_view(&truth, &w.board, &c),
            Err(ValidationError::Locate(_))
        ));
        // The prediction at a viewing pose is the projection of the true board.
        let pred = predict_corners(&truth, &w.board, &q0, &w.boards[0]).unwrap();
        for (p, a) in pred.iter().zip(&all) {
            let p = p.unwrap();
            assert!((p[0] - a[0]).hypot(p[1] - a[1]) < 1e-6);
        }
    }

    #[test]
    fn rejects_bad_standoff_and_wrong_corner_count() {
        let (w, mut rng) = world(2);
        let truth = true_model(&w);
        let q0 = w.sample_view(0, None, &mut rng).unwrap();
        let tool = Vector3::zeros();
        for s in [0.0, -0.05, f64::NAN, 2.0] {
            let e = plan_approach(&w.model, &truth, &w.boards[0], &q0, &tool, s, None);
            assert!(matches!(e, Err(ValidationError::Invalid(_))), "{s}");
        }
        let e = locate_board(&truth, &w.board, &q0, &[[1.0, 2.0]; 5]);
        assert!(matches!(e, Err(ValidationError::Locate(m)) if m.contains("5 corners")));
    }
}
