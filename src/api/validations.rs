//! `/api/v1/validations`: the approach validation move (paper Fig. 7) and its records.

use super::AppState;
use super::audit::audit;
use super::auth::{Operator, Viewer};
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use crate::service::ValidationRequest;
use crate::store::{CalibrationId, ValidationId};
use crate::store::{Validation, ValidationStatus};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create, list))
        .routes(routes!(one))
}

/// The API's shape of a validation: the stored record with `result` = its metrics.
#[derive(Serialize, utoipa::ToSchema)]
pub(super) struct ValidationView {
    /// Id.
    id: ValidationId,
    /// The calibration validated.
    calibration_id: CalibrationId,
    /// Outcome.
    status: ValidationStatus,
    /// Measured offsets and the tolerance they were judged by.
    #[schema(value_type = Object)]
    result: Value,
    /// Made, ms since the epoch.
    created_at_ms: i64,
}

fn view(v: &Validation) -> ValidationView {
    ValidationView {
        id: v.id,
        calibration_id: v.calibration,
        status: v.status,
        result: v.metrics.clone(),
        created_at_ms: v.created_at_ms,
    }
}

/// Run the approach validation move with the active calibration
///
/// `placement` (simulated cell only) first moves to a view of that board placement.
#[utoipa::path(
    post,
    path = "/validations",
    operation_id = "create_validation",
    tag = "validations",
    request_body = ValidationRequest,
    security(("bearer" = ["operator"])),
    responses(
        (status = 201, description = "Done (passed, failed or error)", body = ValidationView),
        (status = 409, description = "No active calibration, or the arm is busy", body = ErrorBody),
        (status = 422, description = "Bad body", body = ErrorBody),
        (status = 503, description = "The robot cannot be reached", body = ErrorBody),
    )
)]
async fn create(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<ValidationRequest>,
) -> ApiResult<(StatusCode, Json<ValidationView>)> {
    let v = st.service.run_validation(req.clone(), &caller.name).await?;
    audit(
        &st,
        &caller,
        "validation.create",
        format!("validation/{}", v.id),
        json!({"standoff_m": req.standoff_m, "placement": req.placement}),
    )
    .await;
    Ok((StatusCode::CREATED, Json(view(&v))))
}

/// A validation: status and measured offsets
#[utoipa::path(
    get,
    path = "/validations/{id}",
    operation_id = "get_validation",
    tag = "validations",
    params(("id" = i64, Path, description = "Validation id")),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = ValidationView),
        (status = 404, description = "No such validation", body = ErrorBody),
    )
)]
async fn one(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<ValidationView>> {
    let v = st.service.store().get_validation(ValidationId(id)).await?;
    Ok(Json(view(&v)))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct ListQuery {
    /// Calibration id (default: the active calibration).
    calibration: Option<i64>,
}

/// Validations of a calibration (default the active one)
#[utoipa::path(
    get,
    path = "/validations",
    operation_id = "list_validations",
    tag = "validations",
    params(ListQuery),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, description = "Oldest first; empty without an active calibration", body = Vec<ValidationView>),
        (status = 400, description = "Bad query", body = ErrorBody),
        (status = 404, description = "No such calibration", body = ErrorBody),
    )
)]
async fn list(
    _: Viewer,
    State(st): State<AppState>,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> ApiResult<Json<Vec<ValidationView>>> {
    let list = st
        .service
        .validations_of(q.calibration.map(CalibrationId))
        .await?;
    Ok(Json(list.iter().map(view).collect()))
}
