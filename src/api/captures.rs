//! Captures: `GET /api/v1/sessions/{id}/captures` (a session's captures in order),
//! `GET /api/v1/captures/{id}/image` (the stored image, immutable, ETag its SHA-256)
//! and `GET /api/v1/captures/{id}/thumbnail?width=` (scaled, with the detected corners
//! drawn). All viewer.

use super::auth::Viewer;
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::{ApiError, AppState};
use crate::service::{DEFAULT_THUMBNAIL_WIDTH, THUMBNAIL_WIDTHS};
use crate::store::{CaptureId, CaptureRecord, SessionId};
use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_captures))
        .routes(routes!(capture_image))
        .routes(routes!(capture_thumbnail))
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
    let img = st.service.capture_image(CaptureId(id)).await?;
    Ok((
        [
            (header::CONTENT_TYPE, img.content_type.to_string()),
            (header::ETAG, format!("\"{}\"", img.sha256)),
            (
                header::CACHE_CONTROL,
                "private, max-age=31536000, immutable".into(),
            ),
        ],
        img.bytes,
    )
        .into_response())
}

#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct ThumbnailQuery {
    /// Width of the thumbnail, px (32 to 1920; default 320).
    #[param(minimum = 32, maximum = 1920)]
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
        return Err(ApiError::bad_query(format!(
            "width {width} is outside {}..={} px",
            THUMBNAIL_WIDTHS.start(),
            THUMBNAIL_WIDTHS.end()
        )));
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
