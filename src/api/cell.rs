//! The cell: `GET /api/v1/cell` (robot status, camera, active calibration; viewer) and
//! `POST /api/v1/robot/stop` (stop the arm now, pausing the session that moves it;
//! operator, audit-logged).

use super::AppState;
use super::audit::audit;
use super::auth::{Operator, Viewer};
use super::error::{ApiResult, ErrorBody};
use crate::service::CellStatus;
use crate::store::SessionId;
use axum::Json;
use axum::extract::State;
use serde::Serialize;
use serde_json::json;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(cell))
        .routes(routes!(stop_robot))
}

/// Robot status, camera info, active calibration
#[utoipa::path(
    get,
    path = "/cell",
    tag = "cell",
    security(("bearer" = ["viewer"])),
    responses((status = 200, body = CellStatus), (status = 503, description = "The robot cannot be reached", body = ErrorBody))
)]
async fn cell(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<CellStatus>> {
    Ok(Json(st.service.cell().await?))
}

/// `POST /robot/stop`.
#[derive(Serialize, ToSchema)]
pub(super) struct RobotStopped {
    /// Always true: the arm was told to stop.
    stopped: bool,
    /// The session that was paused because of it.
    paused_session: Option<SessionId>,
}

/// Stop the arm now; pauses the running session
#[utoipa::path(
    post,
    path = "/robot/stop",
    tag = "cell",
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = RobotStopped),
        (status = 503, description = "The robot cannot be reached", body = ErrorBody),
    )
)]
async fn stop_robot(
    Operator(caller): Operator,
    State(st): State<AppState>,
) -> ApiResult<Json<RobotStopped>> {
    let paused = st.service.stop_robot().await?;
    audit(
        &st,
        &caller,
        "robot.stop",
        "robot".into(),
        json!({"paused_session": paused}),
    )
    .await;
    Ok(Json(RobotStopped {
        stopped: true,
        paused_session: paused,
    }))
}
