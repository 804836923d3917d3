//! One `tracing` span per HTTP request: `request{request_id, method, path}`, with the
//! answer's `status` recorded when the handler returns; every event a handler logs
//! (an internal error, a failed audit write) carries it. The path is logged without
//! its query, which may hold an `access_token`; headers are never logged. A `debug`
//! event per answer (status, latency) is off at the default level, which keeps polling
//! dashboards out of the log.

use axum::extract::Request;
use axum::middleware::Next;
use axum::response::Response;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;
use tracing::Instrument;

/// Ids of this process's requests, from 1, to tell interleaved requests apart.
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// The middleware (outermost, so `status` is the one the client gets).
pub(super) async fn trace(req: Request, next: Next) -> Response {
    let span = tracing::info_span!(
        "request",
        request_id = NEXT_ID.fetch_add(1, Ordering::Relaxed),
        method = %req.method(),
        path = %req.uri().path(),
        status = tracing::field::Empty,
    );
    let t = Instant::now();
    let resp = next.run(req).instrument(span.clone()).await;
    let status = resp.status().as_u16();
    span.record("status", status);
    span.in_scope(|| {
        tracing::debug!(
            status,
            latency_ms = t.elapsed().as_secs_f64() * 1e3,
            "answered"
        )
    });
    resp
}
