//! `/api/v1/kinematics`: forward and inverse kinematics under the robot's active
//! calibration, for an MES that sends targets in the base frame. Poses are row-major
//! 4x4 matrices in metres (`t_base_ee`: the flange in the base frame).

use super::auth::Viewer;
use super::error::{ApiResult, ErrorBody};
use super::extract::ApiJson;
use super::{ApiError, AppState};
use crate::geometry::{pose_from_rows, pose_to_rows};
use crate::store::CalibrationId;
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(forward))
        .routes(routes!(inverse))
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
) -> ApiResult<Json<FkResponse>> {
    let k = st.service.forward_kinematics(&req.joints).await?;
    Ok(Json(FkResponse {
        calibration_id: k.calibration,
        t_base_ee: pose_to_rows(&k.t_base_ee),
        t_base_cam: pose_to_rows(&k.t_base_cam),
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
) -> ApiResult<Json<IkResponse>> {
    let target =
        pose_from_rows(&req.t_base_ee).map_err(|e| ApiError::invalid(format!("t_base_ee: {e}")))?;
    let k = st.service.inverse_kinematics(target, req.seed).await?;
    Ok(Json(IkResponse {
        calibration_id: k.calibration,
        joints: k.joints,
        position_error_mm: k.position_error_m * 1e3,
        rotation_error_deg: k.rotation_error_rad.to_degrees(),
    }))
}
