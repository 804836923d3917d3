//! [`ApiError`]: the one error type of the HTTP API. Every failure becomes
//! `{"error": code, "message": text, "detail": {...}}` with the matching status;
//! internal errors are logged and answered with a generic message (no internals leak).

use crate::service::ServiceError;
use crate::store::StoreError;
use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

/// An API failure: status, stable code, human message and structured detail.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Stable machine-readable code (`not_found`, `conflict`, …).
    pub code: &'static str,
    /// What went wrong and what to do.
    pub message: String,
    /// Structured detail (an object, possibly empty).
    pub detail: Value,
}

impl ApiError {
    /// An error with an empty detail.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            message: message.into(),
            detail: json!({}),
        }
    }

    /// Adds structured detail.
    pub fn with_detail(mut self, detail: Value) -> Self {
        self.detail = detail;
        self
    }

    /// 422: the request body or parameters do not fit.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_request", message)
    }

    /// 404.
    pub fn not_found(what: &str, id: impl std::fmt::Display) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("{what} {id} not found: check the id, or list the {what}s to see which exist"),
        )
        .with_detail(json!({"what": what, "id": id.to_string()}))
    }

    /// 500 with a generic message; the cause goes to the log only.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        eprintln!("armcal api: internal error: {cause}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "internal error; the daemon log has the details",
        )
    }
}

/// The JSON body of every error answer (the `Error` schema of the OpenAPI document).
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
#[schema(as = Error)]
pub struct ErrorBody {
    /// Stable machine-readable code: `not_found`, `no_route`, `conflict`,
    /// `invalid_transition`, `invalid_request`, `invalid_body`, `invalid_path`,
    /// `invalid_query`, `invalid_cron`, `unauthorized`, `forbidden`,
    /// `too_many_auth_failures`, `payload_too_large`, `no_active_calibration`,
    /// `unsupported_format`, `robot`, `internal`, ...
    pub error: &'static str,
    /// What went wrong and what to do.
    pub message: String,
    /// Structured detail (an object, possibly empty).
    #[schema(value_type = Object)]
    pub detail: Value,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: self.code,
            message: self.message,
            detail: self.detail,
        };
        let mut resp = (self.status, Json(body)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            resp.headers_mut().insert(
                axum::http::header::WWW_AUTHENTICATE,
                axum::http::HeaderValue::from_static("Bearer"),
            );
        }
        resp
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { what, ref id } => {
                let id = id.clone();
                ApiError::new(StatusCode::NOT_FOUND, "not_found", e.to_string())
                    .with_detail(json!({"what": what, "id": id}))
            }
            StoreError::NotAcceptingCaptures { session, .. } => {
                ApiError::new(StatusCode::CONFLICT, "conflict", e.to_string())
                    .with_detail(json!({"what": "session", "id": session}))
            }
            StoreError::Conflict { ref what, .. } => {
                let what = what.clone();
                ApiError::new(StatusCode::CONFLICT, "conflict", e.to_string())
                    .with_detail(json!({"what": what}))
            }
            StoreError::InvalidTransition {
                what,
                id,
                ref from,
                ref to,
                ref allowed,
            } => {
                let detail =
                    json!({"what": what, "id": id, "from": from, "to": to, "allowed": allowed});
                ApiError::new(StatusCode::CONFLICT, "invalid_transition", e.to_string())
                    .with_detail(detail)
            }
            StoreError::Invalid { ref what, .. } => {
                let what = what.clone();
                ApiError::invalid(e.to_string()).with_detail(json!({"what": what}))
            }
            ref e if e.is_busy() => ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "store_busy",
                format!(
                    "{e}; another program holds a lock on the database: retry in a moment, and close that program if this persists"
                ),
            ),
            ref e if e.is_storage_full() => ApiError::new(
                StatusCode::INSUFFICIENT_STORAGE,
                "storage_full",
                format!("{e}; nothing was stored: free space in the data directory and retry"),
            ),
            other => ApiError::internal(other),
        }
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        match e {
            ServiceError::Store(s) => s.into(),
            ServiceError::Invalid { .. } => ApiError::invalid(e.to_string()),
            ServiceError::Conflict { .. } => {
                ApiError::new(StatusCode::CONFLICT, "conflict", e.to_string())
            }
            ServiceError::Cron(ref c) => {
                let detail = json!({
                    "expr": c.expr,
                    "parser": c.message,
                    "examples": crate::jobs::cron::EXAMPLES,
                });
                ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "invalid_cron",
                    format!("{e}; examples: {}", crate::jobs::cron::EXAMPLES),
                )
                .with_detail(detail)
            }
            ServiceError::Robot(_) => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "robot", e.to_string())
            }
            ServiceError::Cell(_) | ServiceError::Internal(_) => ApiError::internal(e),
        }
    }
}

impl From<axum::extract::rejection::QueryRejection> for ApiError {
    fn from(r: axum::extract::rejection::QueryRejection) -> Self {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            "invalid_query",
            format!("query string: {}", r.body_text()),
        )
    }
}

impl From<axum::extract::rejection::JsonRejection> for ApiError {
    fn from(r: axum::extract::rejection::JsonRejection) -> Self {
        use axum::extract::rejection::JsonRejection as J;
        let (status, code) = match &r {
            J::MissingJsonContentType(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
            }
            J::BytesRejection(_) if r.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large")
            }
            _ => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
        };
        ApiError::new(status, code, format!("request body: {}", r.body_text()))
    }
}

impl From<axum::extract::rejection::PathRejection> for ApiError {
    fn from(r: axum::extract::rejection::PathRejection) -> Self {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_path",
            format!("path parameter: {}; ids are integers", r.body_text()),
        )
    }
}
