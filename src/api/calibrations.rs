//! Calibration routes beyond list / get / activate: exports in other tools' formats,
//! the difference between two calibrations, and rollback.
//!
//! - `GET /calibrations/{id}/export?format=json|ros|opencv|urdf|ur[&width=&height=]`
//!   (viewer): the file as an attachment. The camera formats need the image size the
//!   intrinsics belong to: `width` and `height` if given, else the calibration's
//!   session camera, else the cell's camera.
//! - `GET /calibrations/diff?a=ID&b=ID[&samples=N&seed=S]` (viewer): per-parameter
//!   differences `b - a` and the prediction drift ([`crate::export::diff`]).
//! - `POST /calibrations/rollback` `{"robot"?: name}` (operator): activates the version
//!   before the active one (default robot: the cell's); audit-logged.
//!
//! Calibrations name their robot model; only built-in models are loaded here, so a
//! stored name can never make the daemon read a file.

use super::auth::{Caller, Operator, Viewer};
use super::routes::{ApiJson, ApiPath, ApiQuery};
use super::{ApiError, AppState};
use crate::calib::Calibration;
use crate::dataset::ImageSize;
use crate::export::{self, DriftOptions, ExportError, ExportFormat};
use crate::kinematics::{RobotModel, builtin_models};
use crate::service::CalibrationSummary;
use crate::store::{CalibrationId, CalibrationRecord};
use axum::Json;
use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::{Value, json};

/// Most drift samples one request may ask for.
const MAX_DRIFT_SAMPLES: usize = 20_000;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> Router<AppState> {
    Router::new()
        .route("/calibrations/diff", get(diff))
        .route("/calibrations/rollback", post(rollback))
        .route("/calibrations/{id}/export", get(export_calibration))
}

type ApiResult<T> = Result<T, ApiError>;

fn bad_query(message: impl Into<String>) -> ApiError {
    ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", message)
}

fn format_names() -> Vec<&'static str> {
    ExportFormat::ALL.iter().map(|f| f.name()).collect()
}

impl From<ExportError> for ApiError {
    fn from(e: ExportError) -> Self {
        match e {
            ExportError::NotUr { ref robot } => {
                let robot = robot.clone();
                ApiError::new(StatusCode::BAD_REQUEST, "unsupported_format", e.to_string())
                    .with_detail(json!({"robot": robot, "formats": format_names()}))
            }
            ExportError::Options(_) => bad_query(e.to_string()),
            ExportError::DifferentRobots { .. }
            | ExportError::Calibration(_)
            | ExportError::ModelMismatch { .. }
            | ExportError::Unsupported { .. }
            | ExportError::Intrinsics(_)
            | ExportError::HandEye(_) => ApiError::invalid(e.to_string()),
            ExportError::Kinematics(_) | ExportError::Json(_) | ExportError::Parse { .. } => {
                ApiError::internal(e)
            }
        }
    }
}

/// The built-in model a calibration names.
fn model_for(c: &Calibration) -> ApiResult<RobotModel> {
    if !builtin_models().contains(&c.robot.as_str()) {
        return Err(ApiError::invalid(format!(
            "the calibration's robot model '{}' is not a built-in model ({}); export and compare it offline",
            c.robot,
            builtin_models().join(", ")
        )));
    }
    RobotModel::load(&c.robot).map_err(ApiError::internal)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportQuery {
    format: Option<String>,
    width: Option<u32>,
    height: Option<u32>,
}

/// Image size for the camera formats (see the module doc).
async fn image_size(
    st: &AppState,
    rec: &CalibrationRecord,
    q: &ExportQuery,
) -> ApiResult<ImageSize> {
    match (q.width, q.height) {
        (Some(width), Some(height)) if width > 0 && height > 0 => {
            return Ok(ImageSize { width, height });
        }
        (None, None) => {}
        _ => {
            return Err(bad_query(
                "give both width and height (pixels, positive), or neither to use the session's camera",
            ));
        }
    }
    if let Some(s) = rec.session {
        return Ok(st.service.store().get_session(s).await?.camera);
    }
    let cam = st.service.cell().await?.camera;
    Ok(ImageSize {
        width: cam.width,
        height: cam.height,
    })
}

async fn export_calibration(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    let formats = format_names();
    let Some(name) = q.format.as_deref() else {
        return Err(
            bad_query(format!("missing ?format=; one of {}", formats.join(", ")))
                .with_detail(json!({"formats": formats})),
        );
    };
    let Some(format) = ExportFormat::parse(name) else {
        return Err(bad_query(format!(
            "unknown format '{name}'; one of {}",
            formats.join(", ")
        ))
        .with_detail(json!({"formats": formats})));
    };
    let rec = st
        .service
        .store()
        .get_calibration(CalibrationId(id))
        .await?;
    let model = model_for(&rec.calibration)?;
    if format == ExportFormat::Ur && !export::ur::is_ur(&model.name) {
        return Err(ExportError::NotUr {
            robot: model.name.clone(),
        }
        .into());
    }
    let image = match format {
        ExportFormat::Ros | ExportFormat::OpenCv => image_size(&st, &rec, &q).await?,
        // Not used by the other formats.
        _ => ImageSize {
            width: 1,
            height: 1,
        },
    };
    let text = export::export(format, &rec.calibration, &model, image)?;
    let file = format.file_name(&rec.robot, rec.version);
    Ok((
        [
            (header::CONTENT_TYPE, format.content_type().to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{file}\""),
            ),
        ],
        text,
    )
        .into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DiffQuery {
    a: i64,
    b: i64,
    samples: Option<usize>,
    seed: Option<u64>,
}

async fn diff(
    _: Viewer,
    State(st): State<AppState>,
    ApiQuery(q): ApiQuery<DiffQuery>,
) -> ApiResult<Json<Value>> {
    let mut opts = DriftOptions::default();
    if let Some(n) = q.samples {
        if n == 0 || n > MAX_DRIFT_SAMPLES {
            return Err(bad_query(format!(
                "samples must be 1..={MAX_DRIFT_SAMPLES}, got {n}"
            )));
        }
        opts.samples = n;
    }
    if let Some(seed) = q.seed {
        opts.seed = seed;
    }
    let store = st.service.store();
    let a = store.get_calibration(CalibrationId(q.a)).await?;
    let b = store.get_calibration(CalibrationId(q.b)).await?;
    let model = model_for(&a.calibration)?;
    let (ca, cb) = (a.calibration.clone(), b.calibration.clone());
    let d = tokio::task::spawn_blocking(move || export::diff(&model, &ca, &cb, &opts))
        .await
        .map_err(|e| ApiError::internal(format!("diff task: {e}")))??;
    let changed = d
        .kinematics
        .iter()
        .chain(&d.intrinsics)
        .filter(|p| p.delta != 0.0)
        .count();
    Ok(Json(json!({
        "a": CalibrationSummary::from(&a),
        "b": CalibrationSummary::from(&b),
        "robot": d.robot,
        "parameters": {
            "kinematics": d.kinematics,
            "hand_eye": d.hand_eye,
            "intrinsics": d.intrinsics,
        },
        "summary": {
            "prediction_drift": d.drift,
            "changed_parameters": changed,
            "sampling": {
                "samples": opts.samples,
                "seed": opts.seed,
                "depth_m": [opts.min_depth_m, opts.max_depth_m],
                "max_tan": opts.max_tan,
                "description": "per sample: a joint vector uniform within the limits and a point in the camera frame at that depth; drift = distance in mm between the point's base-frame positions under a and b",
            },
        },
    })))
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RollbackRequest {
    #[serde(default)]
    robot: Option<String>,
}

async fn audit(st: &AppState, caller: &Caller, action: &str, target: String, detail: Value) {
    if let Err(e) = st
        .service
        .store()
        .audit(&caller.name, action, Some(&target), detail)
        .await
    {
        eprintln!("armcal api: writing the audit log failed: {e}");
    }
}

async fn rollback(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<RollbackRequest>,
) -> ApiResult<Json<Value>> {
    let robot = req
        .robot
        .unwrap_or_else(|| st.service.robot_name().to_string());
    let store = st.service.store();
    let from = store.active_calibration(&robot).await?.map(|c| c.id);
    let c = store.rollback_calibration(&robot).await?;
    audit(
        &st,
        &caller,
        "calibration.rollback",
        format!("calibration/{}", c.id),
        json!({"robot": c.robot, "version": c.version, "from": from}),
    )
    .await;
    Ok(Json(json!(CalibrationSummary::from(&c))))
}
