//! Handlers of `/api/v1`. Each takes the role extractor it needs, validated input
//! ([`ApiJson`], [`ApiPath`]: their rejections are [`ApiError`]s) and returns JSON.

use super::auth::{Caller, Operator, Viewer};
use super::{ApiError, AppState};
use crate::kinematics::RobotModel;
use crate::service::{CalibrationSummary, ServiceEvent, SessionRequest};
use crate::store::{
    CalibrationId, CalibrationRecord, CaptureId, CaptureRecord, SessionId, SolveId,
};
use axum::extract::{FromRequest, FromRequestParts, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures::StreamExt;
use serde::Deserialize;
use serde_json::{Value, json};
use std::convert::Infallible;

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

pub(super) fn router() -> Router<AppState> {
    Router::new()
        .route("/health", get(health))
        .route("/openapi.json", get(openapi))
        .route("/cell", get(cell))
        .route("/sessions", get(list_sessions).post(create_session))
        .route("/sessions/{id}", get(get_session))
        .route("/sessions/{id}/start", post(start_session))
        .route("/sessions/{id}/pause", post(pause_session))
        .route("/sessions/{id}/resume", post(resume_session))
        .route("/sessions/{id}/abort", post(abort_session))
        .route("/sessions/{id}/captures", get(list_captures))
        .route(
            "/sessions/{id}/placements/{placement}/confirm",
            post(confirm_placement),
        )
        .route("/captures/{id}/image", get(capture_image))
        .route("/captures/{id}/thumbnail", get(capture_thumbnail))
        .route("/solves", post(create_solve))
        .route("/solves/{id}", get(get_solve))
        .route("/solves/{id}/cancel", post(cancel_solve))
        .route("/calibrations", get(list_calibrations))
        .route("/calibrations/{id}", get(get_calibration))
        .route("/calibrations/{id}/activate", post(activate_calibration))
        .route("/events", get(events))
        .route("/robot/stop", post(stop_robot))
        .merge(super::validations::router())
        .merge(super::kinematics::router())
        .merge(super::calibrations::router())
        .merge(super::schedules::router())
        .route("/whoami", get(super::whoami::whoami))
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

async fn health() -> Json<Value> {
    Json(json!({"status": "ok", "version": env!("CARGO_PKG_VERSION")}))
}

async fn openapi() -> Json<Value> {
    Json(super::openapi::document())
}

async fn cell(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    let c = st.service.cell().await?;
    Ok(Json(json!(c)))
}

async fn list_sessions(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.service.store().list_sessions().await?)))
}

async fn create_session(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SessionRequest>,
) -> ApiResult<(StatusCode, Json<Value>)> {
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
    Ok((StatusCode::CREATED, Json(json!(view))))
}

async fn get_session(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.service.session(SessionId(id)).await?)))
}

async fn control(st: &AppState, caller: &Caller, id: i64, action: &str) -> ApiResult<Json<Value>> {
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
    Ok(Json(json!(svc.session(id).await?)))
}

async fn confirm_placement(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath((id, placement)): ApiPath<(i64, usize)>,
) -> ApiResult<Json<Value>> {
    st.service
        .confirm_placement(SessionId(id), placement, &c.name)
        .await?;
    let view = st.service.session(SessionId(id)).await?;
    Ok(Json(json!(view)))
}

async fn start_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    control(&st, &c, id, "start").await
}

async fn pause_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    control(&st, &c, id, "pause").await
}

async fn resume_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    control(&st, &c, id, "resume").await
}

async fn abort_session(
    Operator(c): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    control(&st, &c, id, "abort").await
}

fn capture_json(c: &CaptureRecord) -> Value {
    let mut v = json!(c);
    if let Some(o) = v.as_object_mut() {
        o.insert(
            "image_url".into(),
            json!(format!("/api/v1/captures/{}/image", c.id)),
        );
    }
    v
}

async fn list_captures(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let list = st.service.store().list_captures(SessionId(id)).await?;
    Ok(Json(Value::Array(list.iter().map(capture_json).collect())))
}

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

/// Widths a thumbnail may have, px.
const THUMBNAIL_WIDTHS: std::ops::RangeInclusive<u32> = 32..=1920;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ThumbnailQuery {
    width: Option<u32>,
}

/// The capture scaled to `?width=` (default 320 px) as PNG, with the detected corners
/// drawn (order line green, corners red, row starts blue, the first corner yellow).
async fn capture_thumbnail(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ThumbnailQuery>,
) -> ApiResult<Response> {
    let width = q.width.unwrap_or(320);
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
    let store = st.service.store();
    let c = store.get_capture(CaptureId(id)).await?;
    let session = store.get_session(c.session).await?;
    let path = store.file_path(&c.image_path);
    let png = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, String> {
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let img = image::load_from_memory(&bytes).map_err(|e| format!("decoding: {e}"))?;
        let scale = f64::from(width) / f64::from(img.width().max(1));
        let height = ((f64::from(img.height()) * scale).round() as u32).max(1);
        let small = img.resize_exact(width, height, image::imageops::FilterType::Triangle);
        let corners: Vec<[f64; 2]> = c
            .detection
            .as_ref()
            .and_then(|d| d.corners.as_ref())
            .map(|cs| {
                cs.iter()
                    .map(|p| [(p[0] + 0.5) * scale - 0.5, (p[1] + 0.5) * scale - 0.5])
                    .collect()
            })
            .unwrap_or_default();
        let drawn = crate::vision::draw_corners(&small, &corners, session.board.cols);
        let mut out = std::io::Cursor::new(Vec::new());
        drawn
            .write_to(&mut out, image::ImageFormat::Png)
            .map_err(|e| format!("encoding: {e}"))?;
        Ok(out.into_inner())
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(ApiError::internal)?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_string()),
            (header::CACHE_CONTROL, "private, max-age=3600".into()),
        ],
        png,
    )
        .into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SolveRequest {
    session_id: i64,
    #[serde(default = "default_method")]
    method: String,
}

fn default_method() -> String {
    "ba".into()
}

async fn create_solve(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SolveRequest>,
) -> ApiResult<(StatusCode, Json<Value>)> {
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
    Ok((StatusCode::ACCEPTED, Json(json!(solve))))
}

async fn cancel_solve(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let solve = st.service.cancel_solve(SolveId(id), &caller.name).await?;
    Ok(Json(json!(solve)))
}

async fn get_solve(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let (solve, progress, calibration) = st.service.solve(SolveId(id)).await?;
    let mut v = json!(solve);
    if let Some(o) = v.as_object_mut() {
        o.insert("progress".into(), json!(progress));
        o.insert("calibration_id".into(), json!(calibration));
    }
    Ok(Json(v))
}

async fn list_calibrations(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    let list = st.service.store().list_calibrations(None).await?;
    Ok(Json(json!(
        list.iter()
            .map(CalibrationSummary::from)
            .collect::<Vec<_>>()
    )))
}

/// The kinematic parameter table: nominal, calibrated, delta, std, fixed and why.
fn parameter_table(c: &CalibrationRecord) -> Value {
    let Ok(model) = RobotModel::load(&c.calibration.robot) else {
        return json!([]);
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
        rows.push(json!({
            "name": name,
            "unit": unit,
            "nominal": n * scale,
            "calibrated": v * scale,
            "delta": (v - n) * scale,
            "std": c.calibration.std.get(&name).map(|s| s * scale),
            "fixed": fixed,
        }));
    }
    Value::Array(rows)
}

async fn get_calibration(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let c = st
        .service
        .store()
        .get_calibration(CalibrationId(id))
        .await?;
    let mut v = json!(CalibrationSummary::from(&c));
    if let Some(o) = v.as_object_mut() {
        o.insert("parameters".into(), parameter_table(&c));
        o.insert("calibration".into(), json!(c.calibration));
    }
    Ok(Json(v))
}

async fn activate_calibration(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let c = st
        .service
        .activate_calibration(CalibrationId(id), &caller.name)
        .await?;
    Ok(Json(json!(CalibrationSummary::from(&c))))
}

async fn stop_robot(
    Operator(caller): Operator,
    State(st): State<AppState>,
) -> ApiResult<Json<Value>> {
    let paused = st.service.stop_robot().await?;
    audit(
        &st,
        &caller,
        "robot.stop",
        "robot".into(),
        json!({"paused_session": paused}),
    )
    .await;
    Ok(Json(json!({"stopped": true, "paused_session": paused})))
}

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
