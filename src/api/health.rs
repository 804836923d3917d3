//! `GET /api/v1/health` (liveness and version) and `GET /api/v1/openapi.json` (the
//! OpenAPI document, [`super::openapi`]; without its token requirements when the daemon
//! checks none); both public.

use super::AppState;
use axum::Json;
use axum::extract::State;
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(health))
        .routes(routes!(openapi))
}

/// `GET /health`.
#[derive(Serialize, ToSchema)]
pub(super) struct Health {
    /// Always `ok` when the daemon answers.
    status: &'static str,
    /// armcal's version.
    version: &'static str,
}

/// Liveness and version
#[utoipa::path(
    get,
    path = "/health",
    tag = "meta",
    responses((status = 200, body = Health))
)]
async fn health() -> Json<Health> {
    Json(Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
    })
}

/// This document (OpenAPI 3.1)
///
/// Without auth (`--no-auth`) the document has no security requirements, as no token is
/// checked.
#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "meta",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object))
)]
async fn openapi(State(st): State<AppState>) -> Json<&'static utoipa::openapi::OpenApi> {
    Json(if st.auth {
        super::openapi::document()
    } else {
        super::openapi::document_without_auth()
    })
}
