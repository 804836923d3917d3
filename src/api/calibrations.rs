//! `/api/v1/calibrations`: stored calibrations.
//!
//! - `GET /calibrations` (viewer): summaries, each with the model check's `verdict`
//!   and the solve's `noise` levels (null for calibrations stored before them), so a
//!   client can filter without reading the whole file. `GET /calibrations/{id}`
//!   (viewer): one with its parameter table and the whole `calibration.json`.
//! - `POST /calibrations/{id}/activate` (operator): make it the robot's active one.
//! - `GET /calibrations/{id}/export?format=json|ros|opencv|urdf|ur[&width=&height=]`
//!   (viewer): the file as an attachment. The camera formats need the image size the
//!   intrinsics belong to: `width` and `height` if given, else the calibration's
//!   session camera, else the cell's camera.
//! - `GET /calibrations/diff?a=ID&b=ID[&samples=N&seed=S]` (viewer): per-parameter
//!   differences `b - a` and the prediction drift ([`crate::export::diff`]).
//! - `POST /calibrations/rollback` `{"robot"?: name}` (operator): activates the version
//!   before the active one (default robot: the cell's); audit-logged.
//!
//! The service does the work ([`crate::service::Service::export_calibration`], ...);
//! only built-in robot models are loaded, so a stored name can never make the daemon
//! read a file.

use super::audit::audit;
use super::auth::{Operator, Viewer};
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::{ApiError, AppState};
use crate::export::{DriftOptions, ExportFormat};
use crate::service::{CalibrationComparison, CalibrationDetail, CalibrationSummary};
use crate::store::CalibrationId;
use crate::target::ImageSize;
use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_calibrations))
        .routes(routes!(get_calibration))
        .routes(routes!(activate_calibration))
        .routes(routes!(diff))
        .routes(routes!(rollback))
        .routes(routes!(export_calibration))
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
    Ok(Json(st.service.calibration_summaries().await?))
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
    Ok(Json(
        st.service.calibration_detail(CalibrationId(id)).await?,
    ))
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

fn format_names() -> Vec<&'static str> {
    ExportFormat::ALL.iter().map(|f| f.name()).collect()
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct ExportQuery {
    /// `json`, `ros`, `opencv`, `urdf` or `ur`. Optional for serde, so that a missing
    /// one is answered with the format names, but required in the document.
    #[param(required = true, value_type = FormatName, inline)]
    format: Option<String>,
    /// Image width the intrinsics belong to, px (ros, opencv; with `height`).
    #[param(minimum = 1)]
    width: Option<u32>,
    /// Image height, px (with `width`).
    #[param(minimum = 1)]
    height: Option<u32>,
}

/// The schema of `?format=`: one of the export format names ([`ExportFormat::ALL`]).
/// Never built; utoipa's `schema_with` would drop the parameter's `required`, a value
/// type keeps it.
pub(super) struct FormatName;

impl utoipa::PartialSchema for FormatName {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::schema::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::String)
            .enum_values(Some(format_names()))
            .into()
    }
}

impl ToSchema for FormatName {}

impl ExportQuery {
    /// The format, or 400 `invalid_query` with the format names.
    fn format(&self) -> ApiResult<ExportFormat> {
        let formats = format_names();
        let Some(name) = self.format.as_deref() else {
            return Err(ApiError::bad_query(format!(
                "missing ?format=; one of {}",
                formats.join(", ")
            ))
            .with_detail(json!({"formats": formats})));
        };
        ExportFormat::parse(name).ok_or_else(|| {
            ApiError::bad_query(format!(
                "unknown format '{name}'; one of {}",
                formats.join(", ")
            ))
            .with_detail(json!({"formats": formats}))
        })
    }

    /// The image size asked for: both `width` and `height`, or neither.
    fn image_size(&self) -> ApiResult<Option<ImageSize>> {
        match (self.width, self.height) {
            (Some(width), Some(height)) if width > 0 && height > 0 => {
                Ok(Some(ImageSize { width, height }))
            }
            (None, None) => Ok(None),
            _ => Err(ApiError::bad_query(
                "give both width and height (pixels, positive), or neither to use the session's camera",
            )),
        }
    }
}

/// The schema of the `ros` export (`application/yaml`): the `camera_calibration_parsers`
/// layout [`crate::export::camera::ros_camera_info`] writes, every key required and no
/// other, each matrix with its fixed shape. Never built; the YAML is written as text.
pub(super) struct RosCameraInfo;

/// `{rows, cols, data}` of a `rows` x `cols` matrix, row-major.
fn ros_matrix(rows: usize, cols: usize, what: &str) -> utoipa::openapi::schema::ObjectBuilder {
    use utoipa::openapi::schema::{AdditionalProperties, ArrayBuilder, ObjectBuilder, Type};
    let int = |n: usize| {
        ObjectBuilder::new()
            .schema_type(Type::Integer)
            .enum_values(Some([n]))
    };
    ObjectBuilder::new()
        .schema_type(Type::Object)
        .description(Some(format!("{what}, {rows}x{cols}, row-major")))
        .property("rows", int(rows))
        .required("rows")
        .property("cols", int(cols))
        .required("cols")
        .property(
            "data",
            ArrayBuilder::new()
                .items(ObjectBuilder::new().schema_type(Type::Number))
                .min_items(Some(rows * cols))
                .max_items(Some(rows * cols)),
        )
        .required("data")
        .additional_properties(Some(AdditionalProperties::FreeForm(false)))
}

impl utoipa::PartialSchema for RosCameraInfo {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, Type};
        let size = |what: &str| {
            ObjectBuilder::new()
                .schema_type(Type::Integer)
                .minimum(Some(1))
                .description(Some(format!("Image {what}, px")))
        };
        ObjectBuilder::new()
            .schema_type(Type::Object)
            .description(Some(
                "ROS camera_info YAML (camera_calibration_parsers layout): pinhole camera \
                 matrix K, plumb_bob distortion (OpenCV k1 k2 p1 p2 k3), identity \
                 rectification and projection [K | 0]",
            ))
            .property("image_width", size("width"))
            .required("image_width")
            .property("image_height", size("height"))
            .required("image_height")
            .property(
                "camera_name",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .description(Some("`<robot>_camera`")),
            )
            .required("camera_name")
            .property("camera_matrix", ros_matrix(3, 3, "K, px"))
            .required("camera_matrix")
            .property(
                "distortion_model",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(["plumb_bob"])),
            )
            .required("distortion_model")
            .property(
                "distortion_coefficients",
                ros_matrix(1, 5, "k1 k2 p1 p2 k3"),
            )
            .required("distortion_coefficients")
            .property("rectification_matrix", ros_matrix(3, 3, "R (identity)"))
            .required("rectification_matrix")
            .property("projection_matrix", ros_matrix(3, 4, "P = [K | 0], px"))
            .required("projection_matrix")
            .additional_properties(Some(AdditionalProperties::FreeForm(false)))
            .into()
    }
}

impl ToSchema for RosCameraInfo {}

/// Download in a tool's format
///
/// The camera formats (ros, opencv) need the image size the intrinsics belong to:
/// `width` and `height` if given, else the calibration's session camera, else the
/// cell's camera. The content type says the format: `application/json` for json
/// (calibration.json), `application/yaml` for ros (ROS camera_info, the
/// `RosCameraInfo` schema), `application/xml` for urdf, and `text/plain` for opencv
/// (OpenCV FileStorage YAML, whose `%YAML:1.0` first line and `!!opencv-matrix` tags
/// only OpenCV's `cv::FileStorage` reads, not a generic YAML parser) and ur
/// (calibration.conf).
#[utoipa::path(
    get,
    path = "/calibrations/{id}/export",
    tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id"), ExportQuery),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, description = "The file as an attachment", content(
            (Object = "application/json"),
            (RosCameraInfo = "application/yaml"),
            (String = "application/xml"),
            (String = "text/plain"),
        )),
        (status = 400, description = "Missing or unknown format, bad size, or ur for a non-UR robot", body = ErrorBody),
        (status = 404, description = "No such calibration", body = ErrorBody),
        (status = 422, description = "The calibration cannot be exported (not a built-in model)", body = ErrorBody),
    )
)]
async fn export_calibration(
    _: Viewer,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    let format = q.format()?;
    let image = q.image_size()?;
    let file = st
        .service
        .export_calibration(CalibrationId(id), format, image)
        .await?;
    Ok((
        [
            (header::CONTENT_TYPE, file.content_type().to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{}\"", file.file_name),
            ),
        ],
        file.text,
    )
        .into_response())
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct DiffQuery {
    /// First calibration id.
    a: i64,
    /// Second calibration id.
    b: i64,
    /// Drift samples, 1 to 20000 (default 500).
    #[param(minimum = 1, maximum = 20000)]
    samples: Option<usize>,
    /// Seed of the drift sampler.
    seed: Option<u64>,
}

/// Parameter differences b - a and prediction drift (mm)
#[utoipa::path(
    get,
    path = "/calibrations/diff",
    operation_id = "diff_calibrations",
    tag = "calibrations",
    params(DiffQuery),
    security(("bearer" = ["viewer"])),
    responses(
        (status = 200, body = CalibrationComparison),
        (status = 400, description = "Missing ids or bad query", body = ErrorBody),
        (status = 404, description = "No such calibration", body = ErrorBody),
        (status = 422, description = "Different robots, or not a built-in model", body = ErrorBody),
    )
)]
async fn diff(
    _: Viewer,
    State(st): State<AppState>,
    ApiQuery(q): ApiQuery<DiffQuery>,
) -> ApiResult<Json<CalibrationComparison>> {
    let mut opts = DriftOptions::default();
    if let Some(n) = q.samples {
        opts.samples = n;
    }
    if let Some(seed) = q.seed {
        opts.seed = seed;
    }
    Ok(Json(
        st.service
            .compare_calibrations(CalibrationId(q.a), CalibrationId(q.b), opts)
            .await?,
    ))
}

/// `POST /calibrations/rollback`.
#[derive(Deserialize, Default, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct RollbackRequest {
    /// Robot identity (default: the cell's robot).
    #[serde(default)]
    robot: Option<String>,
}

/// Activate the version before the active one
#[utoipa::path(
    post,
    path = "/calibrations/rollback",
    operation_id = "rollback_calibration",
    tag = "calibrations",
    request_body = RollbackRequest,
    security(("bearer" = ["operator"])),
    responses(
        (status = 200, description = "The calibration now active", body = CalibrationSummary),
        (status = 404, description = "No active calibration, or none before it", body = ErrorBody),
        (status = 422, description = "Bad body", body = ErrorBody),
    )
)]
async fn rollback(
    Operator(caller): Operator,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<RollbackRequest>,
) -> ApiResult<Json<CalibrationSummary>> {
    let r = st
        .service
        .rollback_calibration(req.robot.as_deref())
        .await?;
    audit(
        &st,
        &caller,
        "calibration.rollback",
        format!("calibration/{}", r.to.id),
        json!({"robot": r.to.robot, "version": r.to.version, "from": r.from}),
    )
    .await;
    Ok(Json(CalibrationSummary::from(&r.to)))
}
