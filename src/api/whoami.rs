//! `GET /api/v1/whoami`: the caller's token name and role (`dev`/`admin` without auth),
//! so a client such as the dashboard can disable the controls its role may not use.

use super::AppState;
use super::auth::Viewer;
use crate::store::Role;
use axum::Json;
use serde::Serialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The route, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(whoami))
}

/// The caller.
#[derive(Serialize, utoipa::ToSchema)]
pub(super) struct WhoAmI {
    /// Token name (`dev` without auth).
    name: String,
    /// The token's role.
    role: Role,
}

/// The caller's token name and role
#[utoipa::path(
    get,
    path = "/whoami",
    tag = "meta",
    security(("bearer" = ["viewer"])),
    responses((status = 200, body = WhoAmI))
)]
async fn whoami(Viewer(caller): Viewer) -> Json<WhoAmI> {
    Json(WhoAmI {
        name: caller.name,
        role: caller.role,
    })
}
