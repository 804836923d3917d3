//! `/api/v1/sessions`: capture sessions.
//!
//! - `GET /sessions` (viewer): every session, newest first.
//! - `POST /sessions` (operator): a new session (state `created`); audit-logged.
//! - `GET /sessions/{id}` (viewer): the session with its live progress.
//! - `POST /sessions/{id}/{action}` (operator): `start`, `pause`, `resume` or `abort`
//!   ([`SessionAction`]); another action is 404 `no_route` listing them. Audit-logged
//!   as `session.{action}`.
//! - `POST /sessions/{id}/placements/{placement}/confirm` (operator): the technician
//!   placed the board; the session locates it and goes on.

use super::audit::audit;
use super::auth::{Operator, Viewer};
use super::error::{ApiResult, ErrorBody, ErrorCode};
use super::extract::{ApiJson, ApiPath};
use super::{ApiError, AppState};
use crate::service::{SessionAction, SessionRequest, SessionView};
use crate::store::{Session, SessionId};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde_json::json;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_sessions, create_session))
        .routes(routes!(get_session))
        .routes(routes!(session_action))
        .routes(routes!(confirm_placement))
}

/// List sessions, newest first
#[utoipa::path(
    get,
    path = "/sessions",
    tag = "sessions",
    security(("bearer" = ["viewer"])),
    responses((status = 200, body = Vec<Session>))
)]
async fn list_sessions(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Vec<Session>>> {
    Ok(Json(st.service.store().list_sessions().await?))
}

/// Create a capture session
///
/// The session captures `placements` × (`poses_per_placement` + `test_poses`) poses
/// once started.
#[utoipa::path(
    post,
    path = "/sessions",
    tag = "sessions",
    request_body = SessionRequest,
    security(("bearer" = ["operator"])),
    responses(
        (status = 201, description = "Created", body = SessionView),
        (status = 422, description = "Bad body or plan", body = ErrorBody),
    )
)]
async fn create_session(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SessionRequest>,
) -> ApiResult<(StatusCode, Json<SessionView>)> {
    let s = st.service.create_session(req).await?;
    audit(
        &st,
        &caller,
        "session.create",
        format!("session/{}", s.id),
        json!({}),
    )
    .await;
    let view = st.service.session(s.id).await?;
    Ok((StatusCode::CREATED, Json(view)))
}

/// A session with its live progress
#[utoipa::path(
    get,
    path = "/sessions/{id}",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 422, description = "The id is not an integer", body = ErrorBody),
    )
)]
async fn get_session(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SessionView>> {
    Ok(Json(st.service.session(SessionId(id)).await?))
}

/// The action of a `/sessions/{id}/{action}` path, or 404 `no_route` with the actions.
fn parse_action(name: &str) -> ApiResult<SessionAction> {
    SessionAction::parse(name).ok_or_else(|| {
        let actions: Vec<&str> = SessionAction::ALL.map(SessionAction::as_str).to_vec();
        ApiError::new(
            ErrorCode::NoRoute,
            format!(
                "no session action '{name}'; the actions are {}",
                actions.join(", ")
            ),
        )
        .with_detail(json!({"actions": actions}))
    })
}

/// Start, pause, resume or abort a session
///
/// - `start`: a created session takes the arm and captures (409 if it is not
///   `created`, or another session holds the arm).
/// - `pause`: a running session stops after its current capture (409 if not running).
/// - `resume`: a paused session goes on (409 if not paused, or the arm is busy).
/// - `abort`: the session ends; stored captures are kept (409 if it already ended).
#[utoipa::path(
    post,
    path = "/sessions/{id}/{action}",
    tag = "sessions",
    params(
        ("id" = i64, Path, description = "Session id"),
        ("action" = SessionAction, Path, description = "What the session is told to do"),
    ),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, description = "The session after the action", body = SessionView),
        (status = 404, description = "No such session, or no such action (`no_route`, `detail.actions` lists them)", body = ErrorBody),
        (status = 409, description = "The action does not apply to the session's state, or the arm is busy", body = ErrorBody),
    )
)]
async fn session_action(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiPath((id, action)): ApiPath<(i64, String)>,
) -> ApiResult<Json<SessionView>> {
    let action = parse_action(&action)?;
    let id = SessionId(id);
    st.service.session_action(id, action).await?;
    audit(
        &st,
        &caller,
        &format!("session.{action}"),
        format!("session/{id}"),
        json!({}),
    )
    .await;
    Ok(Json(st.service.session(id).await?))
}

/// The board is at position {placement} (0-based): the session locates it and goes on
#[utoipa::path(
    post,
    path = "/sessions/{id}/placements/{placement}/confirm",
    tag = "sessions",
    params(
        ("id" = i64, Path, description = "Session id"),
        ("placement" = usize, Path, description = "Board position, 0-based"),
    ),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "The session does not wait for this placement", body = ErrorBody),
        (status = 422, description = "No such placement", body = ErrorBody),
    )
)]
async fn confirm_placement(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath((id, placement)): ApiPath<(i64, usize)>,
) -> ApiResult<Json<SessionView>> {
    st.service
        .confirm_placement(SessionId(id), placement, &c.name)
        .await?;
    Ok(Json(st.service.session(SessionId(id)).await?))
}
