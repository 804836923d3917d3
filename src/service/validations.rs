//! The approach validation move on the cell (paper section V.5): with the active
//! calibration, locate the board in the current view, move the tool centre `standoff`
//! above its origin along the normal on a collision-checked path, grab an image at the
//! end pose and measure the tool centre's offsets from the normal line and the target
//! as the camera sees them (plus the true offsets when the cell is simulated). Close to
//! the board the camera sees only part of it: the corners are then looked for where the
//! calibration predicts them ([`crate::vision::refine_predicted_corners`]) and the board
//! pose is a PnP on those found ([`crate::validation::measure_partial_view`]).
//! The math is [`crate::validation`]; this module moves, grabs and stores.

use super::ServiceError;
use super::cell::{Cell, encode_and_detect, frame_to_image};
use super::events::{Events, ServiceEvent};
use super::tasks::blocking;
use crate::calib::CameraArm;
use crate::config::ValidationSection;
use crate::geometry::{Pose, pose_to_rows};
use crate::hardware::RobotError;
use crate::kinematics::{RobotModel, fk};
use crate::store::{Store, Validation, ValidationStatus};
use crate::target::{BoardSpec, ImageSize};
use crate::validation::{
    ApproachOffsets, ApproachView, approach_offsets, board_in_camera, camera_measured_offsets,
    locate_board, measure_partial_view, plan_approach_in_view, predict_corners, same_numbering,
};
use crate::vision::{
    BoardSize, DetectOptions, PredictedCornerOptions, detect_chessboard, dynamic_to_gray,
    refine_predicted_corners,
};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::sync::Arc;

/// What `POST /api/v1/validations` asks for.
#[derive(Debug, Clone, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ValidationRequest {
    /// Standoff above the board origin, metres, in (0, 0.5]; unset: `[validation]
    /// standoff_m`.
    #[serde(default)]
    #[schema(exclusive_minimum = 0.0, maximum = 0.5)]
    pub standoff_m: Option<f64>,
    /// Simulated cell only: first move to a view of this board placement. Unset: the
    /// board must be in view of the current pose (jog the arm there first).
    #[serde(default)]
    pub placement: Option<usize>,
}

/// Grabs a frame and detects the board; `Err` says why not.
async fn grab_corners(cell: &Cell, board: BoardSpec) -> Result<Vec<[f64; 2]>, String> {
    let frame = cell
        .grab_retrying()
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| format!("grabbing a frame: {e}"))?;
    let (_, detection) = blocking(move || encode_and_detect(frame, board))
        .await
        .map_err(|e| e.to_string())??;
    match detection.corners {
        Some(c) if detection.found => Ok(c),
        _ => Err(format!(
            "no {}x{} board wholly in view",
            board.cols, board.rows
        )),
    }
}

async fn move_to(cell: &Cell, q: Vec<f64>) -> Result<(), ServiceError> {
    cell.move_joints(q).await?.map_err(|e| match e {
        RobotError::LimitViolation { .. } | RobotError::InvalidRequest { .. } => {
            ServiceError::Invalid {
                what: "the validation move".into(),
                reason: e.to_string(),
            }
        }
        other => ServiceError::Robot(other),
    })?;
    cell.settle().await;
    Ok(())
}

async fn joints(cell: &Cell) -> Result<Vec<f64>, ServiceError> {
    Ok(cell.joint_state().await??.positions)
}

/// The camera's reading at the end pose from one grey image, with details for the
/// metrics: the whole-board detector if the board is wholly in view (its numbering turned
/// to match the located board's when the board is symmetric), else the corners found
/// near the calibration's prediction (`joints`: the end pose, `t_base_board`: the board
/// located before the move). `Err` says why there is no reading.
fn end_pose_reading(
    cal: &CameraArm,
    board: &BoardSpec,
    gray: &image::GrayImage,
    joints: &[f64],
    t_base_board: &Pose,
    tool: &Vector3<f64>,
    standoff: f64,
) -> Result<(ApproachOffsets, Value), String> {
    let predicted = predict_corners(cal, board, joints, t_base_board).map_err(|e| e.to_string())?;
    let size = BoardSize {
        cols: board.cols,
        rows: board.rows,
    };
    let whole =
        detect_chessboard(gray, size, &DetectOptions::default()).map_err(|e| e.to_string())?;
    if whole.found && whole.corners.len() == board.corner_count() {
        let mut corners = whole.corners;
        // Number the corners like the located board: a symmetric board may be detected
        // from the opposite corner.
        let d = |a: [f64; 2], b: &Option<[f64; 2]>| {
            b.map_or(f64::INFINITY, |b| (a[0] - b[0]).hypot(a[1] - b[1]))
        };
        if let (Some(first), Some(last)) = (corners.first(), corners.last())
            && d(*last, &predicted[0]) < d(*first, &predicted[0])
        {
            corners.reverse();
        }
        let t = board_in_camera(cal, board, &corners).map_err(|e| e.to_string())?;
        let details = json!({"method": "whole_board", "corners_used": corners.len()});
        return Ok((camera_measured_offsets(cal, &t, tool, standoff), details));
    }
    let prior: Vec<[f64; 2]> = predicted
        .iter()
        .map(|c| c.unwrap_or([f64::NAN; 2]))
        .collect();
    let refined = refine_predicted_corners(gray, &prior, &PredictedCornerOptions::default())
        .map_err(|e| e.to_string())?;
    let in_view = prior
        .iter()
        .filter(|p| {
            p[0] >= 0.0
                && p[1] >= 0.0
                && p[0] <= gray.width() as f64 - 1.0
                && p[1] <= gray.height() as f64 - 1.0
        })
        .count();
    let m = measure_partial_view(cal, board, joints, t_base_board, &refined, tool, standoff)
        .map_err(|e| {
            format!("{e} (part of the board in view: {in_view} corners predicted in the image)")
        })?;
    let details = json!({
        "method": "predicted_corners",
        "corners_used": m.view.corners_used.len(),
        "corners_found": m.view.corners_found,
        "corners_predicted_in_image": in_view,
        "rms_px": m.view.rms_px,
        "prior_error_mm": m.view.prior_error_mm,
    });
    Ok((m.offsets, details))
}

fn offsets_json(o: &ApproachOffsets) -> Value {
    json!({
        "from_normal_mm": o.from_normal_mm,
        "from_target_mm": o.from_target_mm,
        "height_mm": o.height_mm,
    })
}

/// The validations owner: runs approach validation moves on the cell (holding the arm
/// for the move) and stores their results.
pub(super) struct Validations {
    store: Store,
    cell: Arc<Cell>,
    events: Events,
    /// The board the move locates.
    board: BoardSpec,
    /// `[validation]`: default standoff, pass threshold, tool centre.
    settings: ValidationSection,
}

impl Validations {
    pub(super) fn new(
        store: Store,
        cell: Arc<Cell>,
        events: Events,
        board: BoardSpec,
        settings: ValidationSection,
    ) -> Self {
        Validations {
            store,
            cell,
            events,
            board,
            settings,
        }
    }

    /// Runs the approach validation move with the robot's active calibration and stores
    /// the result. Requests that cannot start (no active calibration, arm busy, bad
    /// values) are errors and store nothing; a move that starts and then cannot be
    /// completed (board not found, unreachable, collision) is stored with status
    /// `error` and the reason.
    pub(super) async fn run(
        &self,
        req: ValidationRequest,
        actor: &str,
    ) -> Result<Validation, ServiceError> {
        let what = || "the validation move".to_string();
        let cfg = self.settings.clone();
        let standoff = req.standoff_m.unwrap_or(cfg.standoff_m);
        if !(standoff > 0.0 && standoff <= crate::validation::MAX_STANDOFF_M) {
            return Err(ServiceError::Invalid {
                what: what(),
                reason: format!(
                    "standoff_m {standoff} is outside (0, {}] m; the paper uses 0.05",
                    crate::validation::MAX_STANDOFF_M
                ),
            });
        }
        if let Some(p) = req.placement {
            let Some(cell) = self.cell.sim() else {
                return Err(ServiceError::Invalid {
                    what: what(),
                    reason: "placement is for the simulated cell; on a real cell jog the arm so the board is in view and leave it out".into(),
                });
            };
            if p >= cell.world().boards.len() {
                return Err(ServiceError::Invalid {
                    what: what(),
                    reason: format!(
                        "placement {p} does not exist; the cell has {}",
                        cell.world().boards.len()
                    ),
                });
            }
        }
        let record = self
            .store
            .active_calibration(self.cell.robot_name())
            .await?
            .ok_or_else(|| ServiceError::Invalid {
                what: what(),
                reason: format!(
                    "robot '{}' has no active calibration; solve a session and activate the result first",
                    self.cell.robot_name()
                ),
            })?;
        let model = RobotModel::load_with(
            &record.calibration.robot,
            record.calibration.nominal.as_ref(),
        )
        .map_err(|e| ServiceError::Invalid {
            what: what(),
            reason: format!("the calibration's robot model: {e}"),
        })?;
        let cal = record
            .calibration
            .camera_arm(&model)
            .map_err(|e| ServiceError::Invalid {
                what: what(),
                reason: format!("calibration {}: {e}", record.id),
            })?;
        let _arm = self.cell.take_arm_for("the validation move")?;
        let tool = Vector3::from(cfg.tool_centre_for(&model.name));
        let mut metrics = json!({
            "standoff_mm": standoff * 1e3,
            "tool_centre_in_ee_m": [tool.x, tool.y, tool.z],
            "pass_mm": cfg.pass_mm,
        });
        let outcome = self
            .validation_move(&model, &cal, &tool, standoff, req.placement, &mut metrics)
            .await;
        let status = match &outcome {
            Ok(Some(camera)) if camera.from_normal_mm <= cfg.pass_mm => ValidationStatus::Passed,
            Ok(Some(_)) => ValidationStatus::Failed,
            Ok(None) => ValidationStatus::Error,
            Err(e) => {
                metrics["error"] = json!(e.to_string());
                ValidationStatus::Error
            }
        };
        if let Ok(None) = outcome {
            let why = metrics["camera_error"].as_str().unwrap_or("no reading");
            metrics["error"] = json!(format!(
                "the camera could not measure the board at the end pose: {why}"
            ));
        }
        // A robot failure is reported as such after the record is written.
        let id = self
            .store
            .add_validation(record.id, None, status, metrics)
            .await?;
        let v = self.store.get_validation(id).await?;
        self.store
            .audit(
                actor,
                "validation.run",
                Some(&format!("validation/{id}")),
                json!({"calibration": record.id, "status": status.as_str()}),
            )
            .await?;
        self.events.send(ServiceEvent::Validation(v.clone()));
        match outcome {
            Err(e @ ServiceError::Robot(_)) => Err(e),
            _ => Ok(v),
        }
    }

    /// The move itself; fills `metrics`; `Ok(None)`: moved, but the camera could not
    /// measure at the end pose.
    async fn validation_move(
        &self,
        model: &RobotModel,
        cal: &CameraArm,
        tool: &Vector3<f64>,
        standoff: f64,
        placement: Option<usize>,
        metrics: &mut Value,
    ) -> Result<Option<ApproachOffsets>, ServiceError> {
        let failed = |reason: String| ServiceError::Invalid {
            what: "the validation move".into(),
            reason,
        };
        if let (Some(p), Some(cell)) = (placement, self.cell.sim().cloned()) {
            let seed = 0x7a11_da7e ^ p as u64;
            let q = blocking(move || {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                cell.world().sample_view(p, None, &mut rng)
            })
            .await?
            .map_err(|e| failed(format!("no view of placement {p}: {e}")))?;
            move_to(&self.cell, q).await?;
        }
        let q0 = joints(&self.cell).await?;
        metrics["seed_joints"] = json!(q0);
        let corners = grab_corners(&self.cell, self.board).await.map_err(failed)?;
        let t_base_board =
            locate_board(cal, &self.board, &q0, &corners).map_err(|e| failed(e.to_string()))?;
        metrics["board_in_base"] = json!(pose_to_rows(&t_base_board));
        let checker = crate::validation::approach_checker(model, self.cell.table_z());
        // Without a collision model the path is not checked; the record says so.
        metrics["path_checked"] = json!(checker.is_some());
        let (m, c, board_q0, tool_c) = (model.clone(), cal.clone(), q0.clone(), *tool);
        let info = self.cell.camera_info();
        // The yaw about the normal is chosen so the camera sees the board at the end.
        let view = ApproachView {
            board: self.board,
            image: ImageSize {
                width: info.width,
                height: info.height,
            },
        };
        let plan = blocking(move || {
            plan_approach_in_view(
                &m,
                &c,
                &t_base_board,
                &board_q0,
                &tool_c,
                standoff,
                checker.as_ref(),
                Some(&view),
            )
        })
        .await?
        .map_err(|e| failed(e.to_string()))?;
        metrics["target_in_base_m"] = json!(plan.target_in_base.as_slice());
        metrics["normal_in_base"] = json!(plan.normal_in_base.as_slice());
        metrics["end_joints"] = json!(plan.joints);
        move_to(&self.cell, plan.joints.clone()).await?;
        let q1 = joints(&self.cell).await?;
        // Truth, when the cell is simulated: where the tool centre really is.
        if let Some(cell) = self.cell.sim() {
            let world = cell.world();
            let located = t_base_board.translation.vector;
            let nearest = (0..world.boards.len()).min_by(|&a, &b| {
                let d = |i: usize| (world.boards[i].translation.vector - located).norm();
                d(a).total_cmp(&d(b))
            });
            if let (Some(p), Ok(t_base_ee)) = (nearest, fk(&world.true_mdh, &q1)) {
                let reached = t_base_ee * Point3::from(*tool);
                // Against the true board numbered as the detector numbered it.
                let board = same_numbering(&world.board, &world.boards[p], &t_base_board);
                let truth = approach_offsets(&board, standoff, &reached.coords);
                metrics["placement"] = json!(p);
                metrics["truth"] = offsets_json(&truth);
            }
        }
        let camera = self.grab_gray().await;
        let (board, c, tool_c) = (self.board, cal.clone(), *tool);
        let reading = match camera {
            Ok(gray) => blocking(move || {
                end_pose_reading(&c, &board, &gray, &q1, &t_base_board, &tool_c, standoff)
            })
            .await?
            .map_err(|e| e.to_string()),
            Err(e) => Err(e),
        };
        match reading {
            Ok((offsets, details)) => {
                let mut j = offsets_json(&offsets);
                if let (Some(j), Value::Object(d)) = (j.as_object_mut(), details) {
                    j.extend(d);
                }
                metrics["camera"] = j;
                Ok(Some(offsets))
            }
            Err(e) => {
                metrics["camera_error"] = json!(e);
                Ok(None)
            }
        }
    }

    /// Grabs a frame and converts it to 8-bit grey.
    async fn grab_gray(&self) -> Result<image::GrayImage, String> {
        let frame = self
            .cell
            .grab_retrying()
            .await
            .map_err(|e| e.to_string())?
            .map_err(|e| format!("grabbing a frame: {e}"))?;
        blocking(move || frame_to_image(frame).map(|img| dynamic_to_gray(&img)))
            .await
            .map_err(|e| e.to_string())?
    }
}
