//! The HTTP API (axum, under `/api/v1`) and the embedded dashboard (at `/`).
//!
//! [`app`] builds the router from an [`AppState`]; [`serve`] runs it on a listener the
//! caller binds (tests bind `127.0.0.1:0`) until the `shutdown` future resolves, then
//! ends the event streams and waits for in-flight requests. Every error is an
//! [`ApiError`]; roles are checked by the [`auth`] extractors. The OpenAPI document is
//! generated from the same routers that serve the routes ([`openapi`]).

mod audit;
pub mod auth;
mod calibrations;
mod captures;
mod cell;
pub mod error;
mod events;
mod extract;
mod health;
mod kinematics;
mod metrics;
pub mod openapi;
mod request_span;
mod routes;
mod schedules;
mod sessions;
mod solves;
mod tokens;
mod validations;
mod web;
mod whoami;

pub use error::{ApiError, ErrorCode};

use crate::service::Service;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use std::future::Future;
use std::sync::Arc;
use tokio::sync::watch;
use utoipa::OpenApi as _;
use utoipa_axum::router::OpenApiRouter;

/// Largest request body accepted, bytes (requests are small JSON documents).
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// State shared by the handlers.
#[derive(Clone)]
pub struct AppState {
    /// The service.
    pub service: Service,
    /// Whether bearer tokens are checked (false only in `--no-auth` dev mode).
    pub auth: bool,
    /// Flips to true when the server shuts down (ends SSE streams).
    shutdown: Arc<watch::Sender<bool>>,
    /// Request counters and latencies for `/metrics`.
    http: Arc<metrics::HttpMetrics>,
    /// Failed token checks per client address (rate limit).
    auth_failures: Arc<auth::AuthFailures>,
}

impl AppState {
    /// State for a service; `auth = false` lets every caller act as admin. Failed
    /// token checks are limited to [`auth::MAX_FAILURES`] per address and minute.
    pub fn new(service: Service, auth: bool) -> Self {
        AppState {
            service,
            auth,
            shutdown: Arc::new(watch::channel(false).0),
            http: Arc::new(metrics::HttpMetrics::default()),
            auth_failures: Arc::new(auth::AuthFailures::default()),
        }
    }

    /// The same state with failed token checks limited to `limit` per address within
    /// [`auth::FAILURE_WINDOW`] (`[server] auth_failure_limit`; at least 1).
    pub fn with_auth_failure_limit(mut self, limit: u32) -> Self {
        self.auth_failures = Arc::new(auth::AuthFailures::new(limit));
        self
    }

    pub(crate) fn shutdown_signal(&self) -> impl Future<Output = ()> + Send + 'static + use<> {
        let mut rx = self.shutdown.subscribe();
        async move {
            let _ = rx.wait_for(|v| *v).await;
        }
    }
}

/// The documented routes, `/api/v1/...` and `/metrics`, with the document they make
/// (before [`openapi::Roles`] is applied).
fn documented_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .nest("/api/v1", routes::router())
        .merge(metrics::router())
}

/// The router: `/api/v1/...`, `/metrics` and the dashboard.
pub fn app(state: AppState) -> Router {
    let (documented, _) = documented_router().split_for_parts();
    documented
        .fallback(error::not_found)
        .merge(web::router())
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            metrics::track,
        ))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(axum::middleware::map_response(web::security_headers))
        .layer(axum::middleware::from_fn(request_span::trace))
        .with_state(state)
}

/// Serves [`app`] on `listener` until `shutdown` resolves, then ends the event streams
/// and waits for open requests to finish.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let flag = state.shutdown.clone();
    let router = app(state);
    axum::serve(
        listener,
        router.into_make_service_with_connect_info::<std::net::SocketAddr>(),
    )
    .with_graceful_shutdown(async move {
        shutdown.await;
        flag.send_replace(true);
    })
    .await
}
