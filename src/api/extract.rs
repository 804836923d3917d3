//! The input extractors of the handlers: JSON bodies, path and query parameters whose
//! rejections are [`ApiError`]s (with the codes [`super::error`] maps them to), so a
//! malformed request gets the same `{"error", "message", "detail"}` shape as any other
//! failure.

use super::ApiError;
use axum::extract::{FromRequest, FromRequestParts};

/// JSON body whose rejection is an [`ApiError`] (422 `invalid_body` for a bad body, 413,
/// 415).
#[derive(FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

/// Path parameters whose rejection is an [`ApiError`] (422 `invalid_path`).
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

/// Query parameters whose rejection is an [`ApiError`] (400 `invalid_query`).
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);
