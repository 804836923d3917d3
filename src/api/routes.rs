//! The routes of `/api/v1`, assembled from the resource files: each resource file has
//! its handlers, their documentation and its `router()`; this file only merges them
//! (see [`super::openapi`] for how a route is added).

use super::AppState;
use super::error::not_found;
use utoipa_axum::router::OpenApiRouter;

/// The routes of `/api/v1`, each with its documentation.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .merge(super::health::router())
        .merge(super::whoami::router())
        .merge(super::cell::router())
        .merge(super::sessions::router())
        .merge(super::captures::router())
        .merge(super::solves::router())
        .merge(super::calibrations::router())
        .merge(super::validations::router())
        .merge(super::kinematics::router())
        .merge(super::schedules::router())
        .merge(super::tokens::router())
        .merge(super::events::router())
        .fallback(not_found)
}
