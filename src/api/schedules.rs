//! `/api/v1/schedules`: scheduled re-calibration ([`crate::service::Service`] does the
//! work, [`crate::jobs`] decides when).
//!
//! - `GET /schedules` (viewer): every schedule with `last_run` (time, verdict, drift).
//! - `POST /schedules` (admin): `{"name", "cron", "method"?, "placements"?,
//!   "poses_per_placement"?, "test_poses"?, "enabled"?, "auto_activate"?}` → 201.
//!   A bad cron expression is 422 `invalid_cron` with the parser's message and
//!   examples; a name in use is 409.
//! - `GET /schedules/{id}` (viewer), `PUT /schedules/{id}` (admin, the fields given
//!   change), `DELETE /schedules/{id}` (admin, 204; its runs go with it).
//! - `POST /schedules/{id}/run` (admin): run now; 202 with the run (verdict pending).
//! - `GET /schedules/{id}/runs?limit=N` (viewer): runs newest first (default 50).
//!
//! Every mutating call is audit-logged.

use super::auth::{Admin, Viewer};
use super::routes::{ApiJson, ApiPath, ApiQuery, audit};
use super::{ApiError, AppState};
use crate::service::{ScheduleChange, ScheduleRequest};
use crate::store::{RunTrigger, ScheduleId};
use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};

/// Most runs one list request returns.
const MAX_RUNS: u32 = 500;

pub(super) fn router() -> Router<AppState> {
    Router::new()
        .route("/schedules", get(list).post(create))
        .route("/schedules/{id}", get(one).put(update).delete(remove))
        .route("/schedules/{id}/run", post(run_now))
        .route("/schedules/{id}/runs", get(runs))
}

type ApiResult<T> = Result<T, ApiError>;

async fn list(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.service.schedule_views().await?)))
}

async fn create(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<ScheduleRequest>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let v = st.service.create_schedule(req).await?;
    audit(
        &st,
        &caller,
        "schedule.create",
        format!("schedule/{}", v.id),
        json!({"name": v.name, "cron": v.cron, "plan": v.plan, "enabled": v.enabled}),
    )
    .await;
    Ok((StatusCode::CREATED, Json(json!(v))))
}

async fn one(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(st.service.schedule_view(ScheduleId(id)).await?)))
}

async fn update(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(change): ApiJson<ScheduleChange>,
) -> ApiResult<Json<Value>> {
    let v = st
        .service
        .update_schedule(ScheduleId(id), change.clone())
        .await?;
    audit(
        &st,
        &caller,
        "schedule.update",
        format!("schedule/{id}"),
        json!({"name": change.name, "cron": change.cron, "method": change.method,
               "placements": change.placements, "poses_per_placement": change.poses_per_placement,
               "test_poses": change.test_poses, "enabled": change.enabled,
               "auto_activate": change.auto_activate}),
    )
    .await;
    Ok(Json(json!(v)))
}

async fn remove(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<StatusCode> {
    st.service.delete_schedule(ScheduleId(id)).await?;
    audit(
        &st,
        &caller,
        "schedule.delete",
        format!("schedule/{id}"),
        json!({}),
    )
    .await;
    Ok(StatusCode::NO_CONTENT)
}

async fn run_now(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let id = ScheduleId(id);
    let run = st
        .service
        .start_schedule_run(id, RunTrigger::Manual, None)
        .await?;
    audit(
        &st,
        &caller,
        "schedule.run_now",
        format!("schedule/{id}"),
        json!({"run": run.id}),
    )
    .await;
    let name = st.service.store().get_schedule(id).await?.name;
    Ok((
        StatusCode::ACCEPTED,
        Json(json!(st.service.run_view(&name, run))),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RunsQuery {
    limit: Option<u32>,
}

async fn runs(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<RunsQuery>,
) -> ApiResult<Json<Value>> {
    let limit = q.limit.unwrap_or(50);
    if limit == 0 || limit > MAX_RUNS {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "invalid_query",
            format!("limit must be in 1..={MAX_RUNS}"),
        ));
    }
    Ok(Json(json!(
        st.service.schedule_runs(ScheduleId(id), limit).await?
    )))
}
