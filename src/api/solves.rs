//! `/api/v1/solves`: solving a done session into a calibration.
//!
//! - `POST /solves` (operator): queue a solve (`{"session_id", "method"?}`); 202,
//!   audit-logged.
//! - `GET /solves/{id}` (viewer): the solve with its live progress and the calibration
//!   it stored.
//! - `POST /solves/{id}/cancel` (operator): cancel a queued or running solve.

use super::AppState;
use super::audit::audit;
use super::auth::{Operator, Viewer};
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use crate::service::SolveProgress;
use crate::store::{CalibrationId, SessionId, Solve, SolveId};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use serde_json::json;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_solve))
        .routes(routes!(get_solve))
        .routes(routes!(cancel_solve))
}

/// `POST /solves`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct SolveRequest {
    /// Session whose captures are solved (it must be done).
    session_id: i64,
    /// Method: `ba` (default), `tsai`, ...
    #[serde(default = "default_method")]
    #[schema(default = "ba")]
    method: String,
}

fn default_method() -> String {
    "ba".into()
}

/// Queue a solve of a done session
#[utoipa::path(
    post,
    path = "/solves",
    tag = "solves",
    request_body = SolveRequest,
    security(("bearer" = ["operator"])),
    responses(
        (status = 202, description = "Queued", body = Solve),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "The session is not done", body = ErrorBody),
        (status = 422, description = "Bad body or unknown method", body = ErrorBody),
    )
)]
async fn create_solve(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SolveRequest>,
) -> ApiResult<(StatusCode, Json<Solve>)> {
    let solve = st
        .service
        .start_solve(SessionId(req.session_id), &req.method)
        .await?;
    audit(
        &st,
        &caller,
        "solve.create",
        format!("solve/{}", solve.id),
        json!({"session": req.session_id, "method": req.method}),
    )
    .await;
    Ok((StatusCode::ACCEPTED, Json(solve)))
}

/// Cancel a queued or running solve (its result is dropped)
#[utoipa::path(
    post,
    path = "/solves/{id}/cancel",
    tag = "solves",
    params(("id" = i64, Path, description = "Solve id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, description = "Cancelled", body = Solve),
        (status = 404, description = "No such solve", body = ErrorBody),
        (status = 409, description = "Already ended", body = ErrorBody),
    )
)]
async fn cancel_solve(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Solve>> {
    Ok(Json(
        st.service.cancel_solve(SolveId(id), &caller.name).await?,
    ))
}

/// A solve with its progress and the calibration it stored.
#[derive(Serialize, ToSchema)]
pub(super) struct SolveView {
    /// The stored solve.
    #[serde(flatten)]
    solve: Solve,
    /// Progress in this process, if it ran here.
    progress: Option<SolveProgress>,
    /// Calibration stored from it, once done.
    calibration_id: Option<CalibrationId>,
}

/// A solve with progress and the calibration it stored
#[utoipa::path(
    get,
    path = "/solves/{id}",
    tag = "solves",
    params(("id" = i64, Path, description = "Solve id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = SolveView),
        (status = 404, description = "No such solve", body = ErrorBody),
    )
)]
async fn get_solve(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SolveView>> {
    let (solve, progress, calibration_id) = st.service.solve(SolveId(id)).await?;
    Ok(Json(SolveView {
        solve,
        progress,
        calibration_id,
    }))
}
