//! `/api/v1/kinematics`: forward and inverse kinematics under the robot's active
//! calibration, for an MES that sends targets in the base frame. Poses are row-major
//! 4x4 matrices in metres (`t_base_ee`: the flange in the base frame).

use super::auth::Viewer;
use super::error::ErrorBody;
use super::routes::ApiJson;
use super::{ApiError, AppState};
use crate::calib::CameraArm;
use crate::geometry::{pose_from_rows, pose_to_rows};
use crate::kinematics::{IkOptions, RobotModel, fk, solve_ik};
use crate::store::CalibrationId;
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(forward))
        .routes(routes!(inverse))
}

/// The active calibration's model, or a 409 saying how to get one.
async fn active(st: &AppState) -> Result<(CalibrationId, RobotModel, CameraArm), ApiError> {
    let robot = st.service.robot_name();
    let Some(rec) = st.service.store().active_calibration(robot).await? else {
        return Err(ApiError::new(
            axum::http::StatusCode::CONFLICT,
            "no_active_calibration",
            format!(
                "robot '{robot}' has no active calibration; solve a session and activate the result first"
            ),
        ));
    };
    let model = RobotModel::load_with(&rec.calibration.robot, rec.calibration.nominal.as_ref())
        .map_err(ApiError::internal)?;
    let cal = rec
        .calibration
        .camera_arm(&model.nominal)
        .map_err(ApiError::internal)?;
    Ok((rec.id, model, cal))
}

fn check_joints(model: &RobotModel, q: &[f64], what: &str) -> Result<(), ApiError> {
    model
        .check_joints(q)
        .map_err(|e| ApiError::invalid(format!("{what}: {e}")))?;
    if let Some((i, (v, l))) = q
        .iter()
        .zip(&model.limits)
        .enumerate()
        .find(|(_, (v, l))| **v < l.lower || **v > l.upper)
    {
        return Err(ApiError::invalid(format!(
            "{what}: joint {} = {v:.4} rad is outside its limits [{:.4}, {:.4}] rad",
            i + 1,
            l.lower,
            l.upper
        )));
    }
    Ok(())
}

/// `POST /kinematics/fk`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct FkRequest {
    /// Joint angles, radians.
    joints: Vec<f64>,
}

/// Flange and camera poses under the active calibration.
#[derive(Serialize, ToSchema)]
pub(super) struct FkResponse {
    /// The calibration used.
    calibration_id: CalibrationId,
    /// The flange in the base frame, row-major 4x4, metres.
    t_base_ee: [[f64; 4]; 4],
    /// The camera in the base frame, row-major 4x4, metres.
    t_base_cam: [[f64; 4]; 4],
}

/// Flange and camera poses for joints under the active calibration
#[utoipa::path(
    post,
    path = "/kinematics/fk",
    operation_id = "forward_kinematics",
    tag = "kinematics",
    request_body = FkRequest,
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = FkResponse),
        (status = 409, description = "No active calibration", body = ErrorBody),
        (status = 422, description = "Bad body, or joints of the wrong count or outside their limits", body = ErrorBody),
    )
)]
async fn forward(
    _: Viewer,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<FkRequest>,
) -> Result<Json<FkResponse>, ApiError> {
    let (id, model, cal) = active(&st).await?;
    check_joints(&model, &req.joints, "joints")?;
    let t_base_ee = fk(&cal.mdh, &req.joints).map_err(|e| ApiError::invalid(e.to_string()))?;
    let t_base_cam = t_base_ee * cal.t_ee_cam;
    Ok(Json(FkResponse {
        calibration_id: id,
        t_base_ee: pose_to_rows(&t_base_ee),
        t_base_cam: pose_to_rows(&t_base_cam),
    }))
}

/// `POST /kinematics/ik`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct IkRequest {
    /// Target flange pose in the base frame, row-major 4x4, metres.
    t_base_ee: [[f64; 4]; 4],
    /// Start of the search (radians); unset: the model's home pose.
    #[serde(default)]
    seed: Option<Vec<f64>>,
}

/// Joints reaching a flange pose under the active calibration.
#[derive(Serialize, ToSchema)]
pub(super) struct IkResponse {
    /// The calibration used.
    calibration_id: CalibrationId,
    /// Joint angles, radians.
    joints: Vec<f64>,
    /// Distance of the reached flange position from the target, mm.
    position_error_mm: f64,
    /// Angle between the reached and the target orientation, degrees.
    rotation_error_deg: f64,
}

/// Joints reaching a flange pose under the active calibration
#[utoipa::path(
    post,
    path = "/kinematics/ik",
    operation_id = "inverse_kinematics",
    tag = "kinematics",
    request_body = IkRequest,
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = IkResponse),
        (status = 409, description = "No active calibration", body = ErrorBody),
        (status = 422, description = "Bad body or seed, not a pose, or no joint solution", body = ErrorBody),
    )
)]
async fn inverse(
    _: Viewer,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<IkRequest>,
) -> Result<Json<IkResponse>, ApiError> {
    let (id, model, cal) = active(&st).await?;
    let target =
        pose_from_rows(&req.t_base_ee).map_err(|e| ApiError::invalid(format!("t_base_ee: {e}")))?;
    let mut seeds = Vec::new();
    if let Some(s) = &req.seed {
        check_joints(&model, s, "seed")?;
        seeds.push(s.clone());
    }
    seeds.push(model.home.clone());
    let opts = IkOptions {
        position_tolerance: 1e-7,
        rotation_tolerance: 1e-7,
        ..IkOptions::default()
    };
    let m = model.clone();
    let mdh = cal.mdh.clone();
    let q = tokio::task::spawn_blocking(move || solve_ik(&m, &mdh, &target, &seeds, &opts))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| {
            ApiError::invalid(format!(
                "no joint solution for t_base_ee under calibration {id}: {e}"
            ))
        })?;
    let reached = fk(&cal.mdh, &q).map_err(ApiError::internal)?;
    let dp = (reached.translation.vector - target.translation.vector).norm();
    let dr = (reached.rotation * target.rotation.inverse()).angle();
    Ok(Json(IkResponse {
        calibration_id: id,
        joints: q,
        position_error_mm: dp * 1e3,
        rotation_error_deg: dr.to_degrees(),
    }))
}
