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

use super::audit::audit;
use super::auth::{Admin, Viewer};
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::{ApiError, AppState};
use crate::service::{ScheduleChange, ScheduleRequest, ScheduleRunView, ScheduleView};
use crate::store::{RunTrigger, ScheduleId};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;
use serde_json::json;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Most runs one list request returns.
const MAX_RUNS: u32 = 500;

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list, create))
        .routes(routes!(one, update, remove))
        .routes(routes!(run_now))
        .routes(routes!(runs))
}

/// Scheduled re-calibrations with their last run (time, verdict, drift mm)
#[utoipa::path(
    get,
    path = "/schedules",
    operation_id = "list_schedules",
    tag = "schedules",
    security(("bearer" = ["viewer"])),
    responses((status = 200, body = Vec<ScheduleView>))
)]
async fn list(_: Viewer, State(st): State<AppState>) -> ApiResult<Json<Vec<ScheduleView>>> {
    Ok(Json(st.service.schedule_views().await?))
}

/// Add a schedule
///
/// `cron` is UTC, 5 fields or 6 with seconds first.
#[utoipa::path(
    post,
    path = "/schedules",
    operation_id = "create_schedule",
    tag = "schedules",
    request_body = ScheduleRequest,
    security(("bearer" = ["admin"])),
    responses(
        (status = 201, description = "Created", body = ScheduleView),
        (status = 409, description = "The name is in use", body = ErrorBody),
        (status = 422, description = "Bad body, plan or cron expression (`invalid_cron` with examples)", body = ErrorBody),
    )
)]
async fn create(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<ScheduleRequest>,
) -> ApiResult<(StatusCode, Json<ScheduleView>)> {
    let v = st.service.create_schedule(req).await?;
    audit(
        &st,
        &caller,
        "schedule.create",
        format!("schedule/{}", v.id),
        json!({"name": v.name, "cron": v.cron, "plan": v.plan, "enabled": v.enabled}),
    )
    .await;
    Ok((StatusCode::CREATED, Json(v)))
}

/// A schedule with its plan, next due time and last run
#[utoipa::path(
    get,
    path = "/schedules/{id}",
    operation_id = "get_schedule",
    tag = "schedules",
    params(("id" = i64, Path, description = "Schedule id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = ScheduleView),
        (status = 404, description = "No such schedule", body = ErrorBody),
    )
)]
async fn one(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<ScheduleView>> {
    Ok(Json(st.service.schedule_view(ScheduleId(id)).await?))
}

/// Change a schedule: any of the fields of POST /schedules
#[utoipa::path(
    put,
    path = "/schedules/{id}",
    operation_id = "update_schedule",
    tag = "schedules",
    params(("id" = i64, Path, description = "Schedule id")),
    request_body = ScheduleChange,
    security(("bearer" = ["admin"])),
    responses(
        (status = 200, body = ScheduleView),
        (status = 404, description = "No such schedule", body = ErrorBody),
        (status = 409, description = "The new name is in use", body = ErrorBody),
        (status = 422, description = "Bad body, plan or cron expression", body = ErrorBody),
    )
)]
async fn update(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(change): ApiJson<ScheduleChange>,
) -> ApiResult<Json<ScheduleView>> {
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
    Ok(Json(v))
}

/// Delete a schedule and its runs
#[utoipa::path(
    delete,
    path = "/schedules/{id}",
    operation_id = "delete_schedule",
    tag = "schedules",
    params(("id" = i64, Path, description = "Schedule id")),
    security(("bearer" = ["admin"])),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such schedule", body = ErrorBody),
    )
)]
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

/// Run a schedule now (capture, solve, compare with the active calibration)
#[utoipa::path(
    post,
    path = "/schedules/{id}/run",
    operation_id = "run_schedule",
    tag = "schedules",
    params(("id" = i64, Path, description = "Schedule id")),
    security(("bearer" = ["admin"])),
    responses(
        (status = 202, description = "Started; the verdict follows on the event stream and in its runs", body = ScheduleRunView),
        (status = 404, description = "No such schedule", body = ErrorBody),
        (status = 409, description = "A run is in progress, or the arm is busy", body = ErrorBody),
    )
)]
async fn run_now(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<(StatusCode, Json<ScheduleRunView>)> {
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
    Ok((StatusCode::ACCEPTED, Json(st.service.run_view(&name, run))))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct RunsQuery {
    /// Most runs to return, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    limit: Option<u32>,
}

/// Runs of a schedule, newest first: verdict, drift and error (mm), webhook delivery
#[utoipa::path(
    get,
    path = "/schedules/{id}/runs",
    operation_id = "list_schedule_runs",
    tag = "schedules",
    params(("id" = i64, Path, description = "Schedule id"), RunsQuery),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = Vec<ScheduleRunView>),
        (status = 400, description = "Bad limit or query", body = ErrorBody),
        (status = 404, description = "No such schedule", body = ErrorBody),
    )
)]
async fn runs(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<RunsQuery>,
) -> ApiResult<Json<Vec<ScheduleRunView>>> {
    let limit = q.limit.unwrap_or(50);
    if limit == 0 || limit > MAX_RUNS {
        return Err(ApiError::bad_query(format!(
            "limit must be in 1..={MAX_RUNS}"
        )));
    }
    Ok(Json(st.service.schedule_runs(ScheduleId(id), limit).await?))
}
