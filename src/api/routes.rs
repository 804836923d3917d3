//! Handlers of `/api/v1`. Each takes the role extractor it needs, validated input
//! ([`ApiJson`], [`ApiPath`]: their rejections are [`ApiError`]s) and returns JSON.

use super::auth::{Caller, Operator, Viewer};
use super::{ApiError, AppState};
use crate::kinematics::RobotModel;
use crate::service::{
    CalibrationSummary, DEFAULT_THUMBNAIL_WIDTH, ServiceEvent, SessionRequest, THUMBNAIL_WIDTHS,
};
use crate::store::{
    CalibrationId, CalibrationRecord, CaptureId, CaptureRecord, SessionId, SolveId,
};
use axum::Json;
use axum::extract::{FromRequest, FromRequestParts, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::convert::Infallible;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use crate::service::{CellStatus, SessionView, SolveProgress};
use crate::store::{Session, Solve};

/// JSON body whose rejection is an [`ApiError`] (422 for a bad body).
#[derive(FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

/// Path parameters whose rejection is an [`ApiError`].
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

/// Query parameters whose rejection is an [`ApiError`] (400 for a bad query).
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);

type ApiResult<T> = Result<T, ApiError>;

/// The routes of `/api/v1`, each with its documentation (see [`super::openapi`]).
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(health))
        .routes(routes!(openapi))
        .routes(routes!(cell))
        .routes(routes!(list_sessions, create_session))
        .routes(routes!(get_session))
        .routes(routes!(start_session))
        .routes(routes!(pause_session))
        .routes(routes!(resume_session))
        .routes(routes!(abort_session))
        .routes(routes!(list_captures))
        .routes(routes!(confirm_placement))
        .routes(routes!(capture_image))
        .routes(routes!(capture_thumbnail))
        .routes(routes!(create_solve))
        .routes(routes!(get_solve))
        .routes(routes!(cancel_solve))
        .routes(routes!(list_calibrations))
        .routes(routes!(get_calibration))
        .routes(routes!(activate_calibration))
        .routes(routes!(events))
        .routes(routes!(stop_robot))
        .merge(super::validations::router())
        .merge(super::kinematics::router())
        .merge(super::calibrations::router())
        .merge(super::schedules::router())
        .routes(routes!(super::whoami::whoami))
        .fallback(not_found)
}

pub(super) async fn not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no_route",
        format!(
            "no route {}; see /api/v1/openapi.json for the routes",
            uri.path()
        ),
    )
}

pub(super) async fn audit(
    state: &AppState,
    caller: &Caller,
    action: &str,
    target: String,
    detail: Value,
) {
    if let Err(e) = state
        .service
        .store()
        .audit(&caller.name, action, Some(&target), detail)
        .await
    {
        eprintln!("armcal api: writing the audit log failed: {e}");
    }
}

/// `GET /health`.
#[derive(Serialize, ToSchema)]
pub(super) struct Health {
    /// Always `ok` when the daemon answers.
    status: &'static str,
    /// armcal's version.
    version: &'static str,
}

/// Liveness and version
#[utoipa::path(
    get,
    path = "/health",
    tag = "meta",
    responses((status = 200, body = Health))
)]
async fn health() -> Json<Health> {
    Json(Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
    })
}

/// This document (OpenAPI 3.1)
#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "meta",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object))
)]
async fn openapi() -> Json<&'static utoipa::openapi::OpenApi> {
    Json(super::openapi::document())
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

async fn control(
    st: &AppState,
    caller: &Caller,
    id: i64,
    action: &str,
) -> ApiResult<Json<SessionView>> {
    let id = SessionId(id);
    let svc = &st.service;
    match action {
        "start" => svc.start_session(id).await?,
        "pause" => svc.pause_session(id).await?,
        "resume" => svc.resume_session(id).await?,
        _ => svc.abort_session(id).await?,
    };
    audit(
        st,
        caller,
        &format!("session.{action}"),
        format!("session/{id}"),
        json!({}),
    )
    .await;
    Ok(Json(svc.session(id).await?))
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

/// Start a created session (takes the arm)
#[utoipa::path(
    post,
    path = "/sessions/{id}/start",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "Not startable now, or the arm is busy", body = ErrorBody),
    )
)]
async fn start_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SessionView>> {
    control(&st, &c, id, "start").await
}

/// Pause after the current capture
#[utoipa::path(
    post,
    path = "/sessions/{id}/pause",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "Not running", body = ErrorBody),
    )
)]
async fn pause_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SessionView>> {
    control(&st, &c, id, "pause").await
}

/// Resume a paused session
#[utoipa::path(
    post,
    path = "/sessions/{id}/resume",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "Not paused, or the arm is busy", body = ErrorBody),
    )
)]
async fn resume_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SessionView>> {
    control(&st, &c, id, "resume").await
}

/// Abort; stored captures are kept
#[utoipa::path(
    post,
    path = "/sessions/{id}/abort",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = SessionView),
        (status = 404, description = "No such session", body = ErrorBody),
        (status = 409, description = "Already ended", body = ErrorBody),
    )
)]
async fn abort_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SessionView>> {
    control(&st, &c, id, "abort").await
}

/// A stored capture with the URL of its image.
#[derive(Serialize, ToSchema)]
pub(super) struct CaptureView {
    /// The stored capture.
    #[serde(flatten)]
    capture: CaptureRecord,
    /// `GET` this for the image.
    image_url: String,
}

impl From<CaptureRecord> for CaptureView {
    fn from(capture: CaptureRecord) -> Self {
        let image_url = format!("/api/v1/captures/{}/image", capture.id);
        CaptureView { capture, image_url }
    }
}

/// Captures of a session in order
#[utoipa::path(
    get,
    path = "/sessions/{id}/captures",
    tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = Vec<CaptureView>),
        (status = 404, description = "No such session", body = ErrorBody),
    )
)]
async fn list_captures(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Vec<CaptureView>>> {
    let list = st.service.store().list_captures(SessionId(id)).await?;
    Ok(Json(list.into_iter().map(CaptureView::from).collect()))
}

/// The capture's image (PNG or JPEG as captured)
#[utoipa::path(
    get,
    path = "/captures/{id}/image",
    tag = "sessions",
    params(("id" = i64, Path, description = "Capture id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, description = "The image (binary); ETag is its SHA-256", content(
            ("image/png"),
            ("image/jpeg"),
        )),
        (status = 404, description = "No such capture", body = ErrorBody),
    )
)]
async fn capture_image(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Response> {
    let store = st.service.store();
    let c = store.get_capture(CaptureId(id)).await?;
    let path = store.file_path(&c.image_path);
    let bytes = tokio::fs::read(&path)
        .await
        .map_err(|e| ApiError::internal(format!("{}: {e}", path.display())))?;
    let mime = if c.image_path.ends_with(".jpg") || c.image_path.ends_with(".jpeg") {
        "image/jpeg"
    } else {
        "image/png"
    };
    Ok((
        [
            (header::CONTENT_TYPE, mime.to_string()),
            (header::ETAG, format!("\"{}\"", c.image_sha256)),
            (
                header::CACHE_CONTROL,
                "private, max-age=31536000, immutable".into(),
            ),
        ],
        bytes,
    )
        .into_response())
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct ThumbnailQuery {
    /// Width of the thumbnail, px (32 to 1920; default 320).
    width: Option<u32>,
}

/// The capture scaled with the detected corners drawn (PNG)
///
/// Scaled to `?width=` (default 320 px); the order line is green, corners red, row
/// starts blue, the first corner yellow.
#[utoipa::path(
    get,
    path = "/captures/{id}/thumbnail",
    tag = "sessions",
    params(("id" = i64, Path, description = "Capture id"), ThumbnailQuery),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, description = "The thumbnail (binary)", content(("image/png"))),
        (status = 400, description = "Width out of range or an unknown query parameter", body = ErrorBody),
        (status = 404, description = "No such capture", body = ErrorBody),
    )
)]
async fn capture_thumbnail(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ThumbnailQuery>,
) -> ApiResult<Response> {
    let width = q.width.unwrap_or(DEFAULT_THUMBNAIL_WIDTH);
    if !THUMBNAIL_WIDTHS.contains(&width) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "invalid_query",
            format!(
                "width {width} is outside {}..={} px",
                THUMBNAIL_WIDTHS.start(),
                THUMBNAIL_WIDTHS.end()
            ),
        ));
    }
    let png = st.service.thumbnail(CaptureId(id), width).await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_string()),
            (header::CACHE_CONTROL, "private, max-age=3600".into()),
        ],
        png,
    )
        .into_response())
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

/// List calibrations (summaries)
#[utoipa::path(
    get,
    path = "/calibrations",
    tag = "calibrations",
    security(("bearer" = ["viewer"])),
    responses((status = 200, body = Vec<CalibrationSummary>))
)]
async fn list_calibrations(
    _: Viewer,
    State(st): State<AppState>,
) -> ApiResult<Json<Vec<CalibrationSummary>>> {
    let list = st.service.store().list_calibrations(None).await?;
    Ok(Json(list.iter().map(CalibrationSummary::from).collect()))
}

/// One kinematic parameter of a calibration, in display units.
#[derive(Serialize, ToSchema)]
pub(super) struct ParameterRow {
    /// `joint3.d`, ...
    name: String,
    /// `mm` or `deg`.
    unit: &'static str,
    /// The model's nominal value.
    nominal: f64,
    /// The calibrated value.
    calibrated: f64,
    /// `calibrated - nominal`.
    delta: f64,
    /// Standard deviation, when estimated.
    std: Option<f64>,
    /// Why the parameter was held fixed, if it was.
    fixed: Option<String>,
}

/// The kinematic parameter table: nominal, calibrated, delta, std, fixed and why.
fn parameter_table(c: &CalibrationRecord) -> Vec<ParameterRow> {
    let Ok(model) = RobotModel::load_with(&c.calibration.robot, c.calibration.nominal.as_ref())
    else {
        return Vec::new();
    };
    let nominal = &model.nominal;
    let mut rows = Vec::new();
    for (row, kind) in nominal.parameters() {
        let Some(cal) = c.calibration.mdh.get(row) else {
            continue;
        };
        let name = format!("{}.{}", nominal.row_name(row), kind.name());
        let (n, v) = (nominal.rows[row].get(kind), cal.get(kind));
        let (unit, scale) = if kind.is_angle() {
            ("deg", 180.0 / std::f64::consts::PI)
        } else {
            ("mm", 1e3)
        };
        let fixed = c
            .calibration
            .fixed
            .iter()
            .find(|f| f.name == name)
            .map(|f| f.reason.clone());
        let std = c.calibration.std.get(&name).map(|s| s * scale);
        rows.push(ParameterRow {
            name,
            unit,
            nominal: n * scale,
            calibrated: v * scale,
            delta: (v - n) * scale,
            std,
            fixed,
        });
    }
    rows
}

/// A calibration with its parameter table and the whole calibration document.
#[derive(Serialize, ToSchema)]
pub(super) struct CalibrationDetail {
    /// The short form.
    #[serde(flatten)]
    summary: CalibrationSummary,
    /// Kinematic parameters in display units.
    parameters: Vec<ParameterRow>,
    /// The calibration as `armcal solve` writes it (`calibration.json`).
    #[schema(value_type = Object)]
    calibration: crate::calib::Calibration,
}

/// A calibration with its parameter table
#[utoipa::path(
    get,
    path = "/calibrations/{id}",
    tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = CalibrationDetail),
        (status = 404, description = "No such calibration", body = ErrorBody),
    )
)]
async fn get_calibration(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<CalibrationDetail>> {
    let c = st
        .service
        .store()
        .get_calibration(CalibrationId(id))
        .await?;
    Ok(Json(CalibrationDetail {
        summary: CalibrationSummary::from(&c),
        parameters: parameter_table(&c),
        calibration: c.calibration,
    }))
}

/// Make it the robot's active calibration
#[utoipa::path(
    post,
    path = "/calibrations/{id}/activate",
    tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id")),
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, body = CalibrationSummary),
        (status = 404, description = "No such calibration", body = ErrorBody),
    )
)]
async fn activate_calibration(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<CalibrationSummary>> {
    let c = st
        .service
        .activate_calibration(CalibrationId(id), &caller.name)
        .await?;
    Ok(Json(CalibrationSummary::from(&c)))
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

/// Server-sent events: session, solve, validation, robot, schedule
///
/// Each event's name is its kind and its data one `ServiceEvent` as JSON. `EventSource`
/// cannot send headers, so the token may also be given as `?access_token=`.
#[utoipa::path(
    get,
    path = "/events",
    tag = "events",
    params(("access_token" = Option<String>, Query, description = "The bearer token, for clients that cannot send headers")),
    security(("bearer" = ["viewer"])),
    responses((status = 200, description = "An endless `text/event-stream`; each `data:` line is a ServiceEvent", body = ServiceEvent, content_type = "text/event-stream"))
)]
async fn events(
    _: Viewer,
    State(st): State<AppState>,
) -> Sse<impl futures::Stream<Item = Result<Event, Infallible>>> {
    let rx = st.service.subscribe();
    let stream = tokio_stream::wrappers::BroadcastStream::new(rx)
        .filter_map(|item| async move {
            // A lagging client misses events; it can re-read the resources.
            let ev: ServiceEvent = item.ok()?;
            Event::default()
                .event(ev.kind())
                .json_data(&ev)
                .ok()
                .map(Ok)
        })
        .take_until(st.shutdown_signal());
    Sse::new(stream).keep_alive(KeepAlive::default())
}
