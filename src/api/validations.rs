//! `/api/v1/validations`: the approach validation move (paper Fig. 7) and its records.

use super::auth::{Operator, Viewer};
use super::routes::{ApiJson, ApiPath, ApiQuery, audit};
use super::{ApiError, AppState};
use crate::service::ValidationRequest;
use crate::store::{CalibrationId, ValidationId};
use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};

pub(super) fn router() -> Router<AppState> {
    Router::new()
        .route("/validations", post(create).get(list))
        .route("/validations/{id}", get(one))
}

/// The API's shape of a validation: the stored record with `result` = its metrics.
fn view(v: &crate::store::Validation) -> Value {
    json!({
        "id": v.id,
        "calibration_id": v.calibration,
        "status": v.status,
        "result": v.metrics,
        "created_at_ms": v.created_at_ms,
    })
}

async fn create(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<ValidationRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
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

async fn one(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Value>, ApiError> {
    let v = st.service.store().get_validation(ValidationId(id)).await?;
    Ok(Json(view(&v)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    calibration: Option<i64>,
}

async fn list(
    _: Viewer,
    State(st): State<AppState>,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> Result<Json<Value>, ApiError> {
    let store = st.service.store();
    let calibration = match q.calibration {
        Some(c) => CalibrationId(c),
        None => match store.active_calibration(st.service.robot_name()).await? {
            Some(c) => c.id,
            None => return Ok(Json(json!([]))),
        },
    };
    let list = store.list_validations(calibration).await?;
    Ok(Json(json!(list.iter().map(view).collect::<Vec<_>>())))
}
