//! [`ApiError`]: the one error type of the HTTP API. Every failure becomes
//! `{"error": code, "message": text, "detail": {...}}` with the matching status;
//! internal errors are logged and answered with a generic message (no internals leak).
//! The codes are the [`ErrorCode`] enumeration, each with its one HTTP status, and the
//! `Error` schema of the OpenAPI document lists them.

use crate::export::{ExportError, ExportFormat};
use crate::service::ServiceError;
use crate::store::StoreError;
use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

/// Every `error` code the API answers. Each has one HTTP status ([`ErrorCode::status`]);
/// on the wire it is its snake_case name ([`ErrorCode::as_str`]), and these names are
/// stable: clients match on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// 404: the id names no record (`detail`: `what`, `id`).
    NotFound,
    /// 404: no route has this path, or no such session action (`detail.actions`).
    NoRoute,
    /// 409: the request conflicts with what is going on (the arm is busy, a name in use).
    Conflict,
    /// 409: the state change does not apply to the current state (`detail`: `from`,
    /// `to`, `allowed`).
    InvalidTransition,
    /// 409: the robot has no active calibration (solve and activate one first).
    NoActiveCalibration,
    /// 422: the request is well formed but does not fit the cell, the session or the
    /// calibration.
    InvalidRequest,
    /// 422: the body is not JSON of the documented shape.
    InvalidBody,
    /// 422: a path parameter does not parse (ids are integers).
    InvalidPath,
    /// 422: the cron expression does not parse (`detail`: `expr`, `parser`,
    /// `examples`).
    InvalidCron,
    /// 400: a query parameter is missing, unknown or out of range.
    InvalidQuery,
    /// 400: the export format does not apply to this robot (`detail.formats`).
    UnsupportedFormat,
    /// 401: no bearer token, or an unknown or revoked one.
    Unauthorized,
    /// 403: the token's role is below the operation's least role (`detail`: `role`,
    /// `needed`).
    Forbidden,
    /// 429: too many failed token checks from this address (`detail.retry_after_s`).
    TooManyAuthFailures,
    /// 413: the body is larger than the limit.
    PayloadTooLarge,
    /// 415: the body is not sent as `application/json`.
    UnsupportedMediaType,
    /// 503: a robot command failed (the controller cannot be reached, …).
    Robot,
    /// 503: another program holds a lock on the database; retry.
    StoreBusy,
    /// 507: the data disk is full; nothing was stored.
    StorageFull,
    /// 500: something that should not happen; the daemon log has the cause.
    Internal,
}

impl ErrorCode {
    /// Every code, in documentation order.
    pub const ALL: [ErrorCode; 20] = [
        ErrorCode::NotFound,
        ErrorCode::NoRoute,
        ErrorCode::Conflict,
        ErrorCode::InvalidTransition,
        ErrorCode::NoActiveCalibration,
        ErrorCode::InvalidRequest,
        ErrorCode::InvalidBody,
        ErrorCode::InvalidPath,
        ErrorCode::InvalidCron,
        ErrorCode::InvalidQuery,
        ErrorCode::UnsupportedFormat,
        ErrorCode::Unauthorized,
        ErrorCode::Forbidden,
        ErrorCode::TooManyAuthFailures,
        ErrorCode::PayloadTooLarge,
        ErrorCode::UnsupportedMediaType,
        ErrorCode::Robot,
        ErrorCode::StoreBusy,
        ErrorCode::StorageFull,
        ErrorCode::Internal,
    ];

    /// The wire spelling (what serde writes).
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::NotFound => "not_found",
            ErrorCode::NoRoute => "no_route",
            ErrorCode::Conflict => "conflict",
            ErrorCode::InvalidTransition => "invalid_transition",
            ErrorCode::NoActiveCalibration => "no_active_calibration",
            ErrorCode::InvalidRequest => "invalid_request",
            ErrorCode::InvalidBody => "invalid_body",
            ErrorCode::InvalidPath => "invalid_path",
            ErrorCode::InvalidCron => "invalid_cron",
            ErrorCode::InvalidQuery => "invalid_query",
            ErrorCode::UnsupportedFormat => "unsupported_format",
            ErrorCode::Unauthorized => "unauthorized",
            ErrorCode::Forbidden => "forbidden",
            ErrorCode::TooManyAuthFailures => "too_many_auth_failures",
            ErrorCode::PayloadTooLarge => "payload_too_large",
            ErrorCode::UnsupportedMediaType => "unsupported_media_type",
            ErrorCode::Robot => "robot",
            ErrorCode::StoreBusy => "store_busy",
            ErrorCode::StorageFull => "storage_full",
            ErrorCode::Internal => "internal",
        }
    }

    /// The HTTP status every answer with this code has.
    pub fn status(self) -> StatusCode {
        match self {
            ErrorCode::NotFound | ErrorCode::NoRoute => StatusCode::NOT_FOUND,
            ErrorCode::Conflict | ErrorCode::InvalidTransition | ErrorCode::NoActiveCalibration => {
                StatusCode::CONFLICT
            }
            ErrorCode::InvalidRequest
            | ErrorCode::InvalidBody
            | ErrorCode::InvalidPath
            | ErrorCode::InvalidCron => StatusCode::UNPROCESSABLE_ENTITY,
            ErrorCode::InvalidQuery | ErrorCode::UnsupportedFormat => StatusCode::BAD_REQUEST,
            ErrorCode::Unauthorized => StatusCode::UNAUTHORIZED,
            ErrorCode::Forbidden => StatusCode::FORBIDDEN,
            ErrorCode::TooManyAuthFailures => StatusCode::TOO_MANY_REQUESTS,
            ErrorCode::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            ErrorCode::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ErrorCode::Robot | ErrorCode::StoreBusy => StatusCode::SERVICE_UNAVAILABLE,
            ErrorCode::StorageFull => StatusCode::INSUFFICIENT_STORAGE,
            ErrorCode::Internal => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The codes answered with `status`, as their wire spellings.
    pub fn with_status(status: StatusCode) -> Vec<&'static str> {
        Self::ALL
            .into_iter()
            .filter(|c| c.status() == status)
            .map(ErrorCode::as_str)
            .collect()
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

// By hand rather than derived: the schema lists the wire spellings from `as_str` and
// says which status each code comes with.
impl utoipa::PartialSchema for ErrorCode {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, Type};
        let table: Vec<String> = Self::ALL
            .iter()
            .map(|c| format!("`{}` ({})", c.as_str(), c.status().as_u16()))
            .collect();
        ObjectBuilder::new()
            .schema_type(Type::String)
            .description(Some(format!(
                "Stable machine-readable error code, with the HTTP status it comes with: {}.",
                table.join(", ")
            )))
            .enum_values(Some(Self::ALL.map(ErrorCode::as_str)))
            .into()
    }
}

impl utoipa::ToSchema for ErrorCode {}

/// What handlers return.
pub(super) type ApiResult<T> = Result<T, ApiError>;

/// An API failure: stable code (which fixes the status), human message and structured
/// detail.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ApiError {
    /// Stable machine-readable code; its [`ErrorCode::status`] is the HTTP status.
    pub code: ErrorCode,
    /// What went wrong and what to do.
    pub message: String,
    /// Structured detail (an object, possibly empty).
    pub detail: Value,
}

impl ApiError {
    /// An error with an empty detail.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ApiError {
            code,
            message: message.into(),
            detail: json!({}),
        }
    }

    /// The HTTP status of the answer.
    pub fn status(&self) -> StatusCode {
        self.code.status()
    }

    /// Adds structured detail.
    pub fn with_detail(mut self, detail: Value) -> Self {
        self.detail = detail;
        self
    }

    /// 422: the request body or parameters do not fit.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::InvalidRequest, message)
    }

    /// 400: a query parameter is missing, unknown or out of range.
    pub fn bad_query(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::InvalidQuery, message)
    }

    /// 404.
    pub fn not_found(what: &str, id: impl std::fmt::Display) -> Self {
        Self::new(
            ErrorCode::NotFound,
            format!("{what} {id} not found: check the id, or list the {what}s to see which exist"),
        )
        .with_detail(json!({"what": what, "id": id.to_string()}))
    }

    /// 500 with a generic message; the cause goes to the log only (an error event,
    /// inside the request's span).
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        tracing::error!(cause = %cause, "internal error");
        Self::new(
            ErrorCode::Internal,
            "internal error; the daemon log has the details",
        )
    }
}

/// The fallback of every router: 404 `no_route`, pointing at the document.
pub(super) async fn not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        ErrorCode::NoRoute,
        format!(
            "no route {}; see /api/v1/openapi.json for the routes",
            uri.path()
        ),
    )
}

/// The JSON body of every error answer (the `Error` schema of the OpenAPI document).
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
#[schema(as = Error)]
pub struct ErrorBody {
    /// Stable machine-readable code.
    pub error: ErrorCode,
    /// What went wrong and what to do.
    pub message: String,
    /// Structured detail (an object, possibly empty).
    #[schema(value_type = Object)]
    pub detail: Value,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let body = ErrorBody {
            error: self.code,
            message: self.message,
            detail: self.detail,
        };
        let mut resp = (status, Json(body)).into_response();
        if status == StatusCode::UNAUTHORIZED {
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
                ApiError::new(ErrorCode::NotFound, e.to_string())
                    .with_detail(json!({"what": what, "id": id}))
            }
            StoreError::NotAcceptingCaptures { session, .. } => {
                ApiError::new(ErrorCode::Conflict, e.to_string())
                    .with_detail(json!({"what": "session", "id": session}))
            }
            StoreError::Conflict { ref what, .. } => {
                let what = what.clone();
                ApiError::new(ErrorCode::Conflict, e.to_string()).with_detail(json!({"what": what}))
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
                ApiError::new(ErrorCode::InvalidTransition, e.to_string()).with_detail(detail)
            }
            StoreError::Invalid { ref what, .. } => {
                let what = what.clone();
                ApiError::invalid(e.to_string()).with_detail(json!({"what": what}))
            }
            ref e if e.is_busy() => ApiError::new(
                ErrorCode::StoreBusy,
                format!(
                    "{e}; another program holds a lock on the database: retry in a moment, and close that program if this persists"
                ),
            ),
            ref e if e.is_storage_full() => ApiError::new(
                ErrorCode::StorageFull,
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
            ServiceError::Export(x) => x.into(),
            ServiceError::NoActiveCalibration { ref robot } => {
                let robot = robot.clone();
                ApiError::new(ErrorCode::NoActiveCalibration, e.to_string())
                    .with_detail(json!({"robot": robot}))
            }
            ServiceError::Invalid { .. } => ApiError::invalid(e.to_string()),
            ServiceError::Conflict { .. } => ApiError::new(ErrorCode::Conflict, e.to_string()),
            ServiceError::Cron(ref c) => {
                let detail = json!({
                    "expr": c.expr,
                    "parser": c.message,
                    "examples": crate::jobs::cron::EXAMPLES,
                });
                ApiError::new(
                    ErrorCode::InvalidCron,
                    format!("{e}; examples: {}", crate::jobs::cron::EXAMPLES),
                )
                .with_detail(detail)
            }
            ServiceError::Robot(_) => ApiError::new(ErrorCode::Robot, e.to_string()),
            ServiceError::Cell(_) | ServiceError::Internal(_) => ApiError::internal(e),
        }
    }
}

impl From<ExportError> for ApiError {
    fn from(e: ExportError) -> Self {
        match e {
            ExportError::NotUr { ref robot } => {
                let robot = robot.clone();
                let formats: Vec<&str> = ExportFormat::ALL.iter().map(|f| f.name()).collect();
                ApiError::new(ErrorCode::UnsupportedFormat, e.to_string())
                    .with_detail(json!({"robot": robot, "formats": formats}))
            }
            ExportError::Options(_) => ApiError::bad_query(e.to_string()),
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

impl From<axum::extract::rejection::QueryRejection> for ApiError {
    fn from(r: axum::extract::rejection::QueryRejection) -> Self {
        ApiError::new(
            ErrorCode::InvalidQuery,
            format!("query string: {}", r.body_text()),
        )
    }
}

impl From<axum::extract::rejection::JsonRejection> for ApiError {
    fn from(r: axum::extract::rejection::JsonRejection) -> Self {
        use axum::extract::rejection::JsonRejection as J;
        let code = match &r {
            J::MissingJsonContentType(_) => ErrorCode::UnsupportedMediaType,
            J::BytesRejection(_) if r.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                ErrorCode::PayloadTooLarge
            }
            _ => ErrorCode::InvalidBody,
        };
        ApiError::new(code, format!("request body: {}", r.body_text()))
    }
}

impl From<axum::extract::rejection::PathRejection> for ApiError {
    fn from(r: axum::extract::rejection::PathRejection) -> Self {
        ApiError::new(
            ErrorCode::InvalidPath,
            format!("path parameter: {}; ids are integers", r.body_text()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The wire spelling is serde's, so `as_str`, the schema and the JSON body agree;
    /// each code is unique and an error status.
    #[test]
    fn codes_serialise_as_their_names_and_are_unique() {
        let mut seen = std::collections::HashSet::new();
        for c in ErrorCode::ALL {
            assert_eq!(serde_json::to_value(c).unwrap(), json!(c.as_str()), "{c:?}");
            assert!(seen.insert(c.as_str()), "{c:?} twice");
            assert!(c.status().is_client_error() || c.status().is_server_error());
        }
    }

    /// The error schema lists every code: the `error` property refers to `ErrorCode`,
    /// whose enumeration is every variant's wire name, each described with its status.
    #[test]
    fn the_error_schema_lists_every_code() {
        let doc = serde_json::to_value(super::super::openapi::document()).unwrap();
        let schemas = &doc["components"]["schemas"];
        assert_eq!(
            schemas["Error"]["properties"]["error"]["$ref"],
            "#/components/schemas/ErrorCode"
        );
        let listed: Vec<&str> = schemas["ErrorCode"]["enum"]
            .as_array()
            .unwrap_or_else(|| panic!("{}", schemas["ErrorCode"]))
            .iter()
            .filter_map(Value::as_str)
            .collect();
        assert_eq!(listed, ErrorCode::ALL.map(ErrorCode::as_str).to_vec());
        let description = schemas["ErrorCode"]["description"].as_str().unwrap();
        for c in ErrorCode::ALL {
            let entry = format!("`{}` ({})", c.as_str(), c.status().as_u16());
            assert!(description.contains(&entry), "{entry} not in {description}");
        }
    }
}
