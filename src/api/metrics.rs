//! `GET /metrics`: Prometheus text exposition format (version 0.0.4) of the daemon's
//! state (sessions, captures, solves and their durations from the store; the robot's
//! mode) and of the HTTP server (requests and latency by route class and status).
//! Written by hand: a dozen series do not justify a metrics framework.

use super::AppState;
use super::auth::Viewer;
use axum::extract::{MatchedPath, Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::time::Instant;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The route, `/metrics` (outside `/api/v1`: where Prometheus looks).
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(metrics))
}

/// Upper bounds of the latency histogram buckets, seconds.
const BUCKETS_S: [f64; 10] = [0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0, 5.0];

/// One latency histogram.
#[derive(Debug, Default, Clone)]
struct Histogram {
    counts: [u64; BUCKETS_S.len()],
    count: u64,
    sum_s: f64,
}

/// HTTP request counters and latencies keyed by (method, route, status).
#[derive(Debug, Default)]
pub struct HttpMetrics {
    by_key: Mutex<BTreeMap<(String, String, u16), Histogram>>,
}

impl HttpMetrics {
    fn record(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let mut m = self.by_key.lock().unwrap_or_else(|p| p.into_inner());
        let h = m
            .entry((method.to_string(), route.to_string(), status))
            .or_default();
        h.count += 1;
        h.sum_s += seconds;
        for (i, b) in BUCKETS_S.iter().enumerate() {
            if seconds <= *b {
                h.counts[i] += 1;
            }
        }
    }
}

/// Middleware: times every request. The route label is the matched route template
/// (`/api/v1/sessions/{id}`), never the raw path, so ids do not explode the series.
pub(super) async fn track(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let method = req.method().as_str().to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let t = Instant::now();
    let resp = next.run(req).await;
    st.http.record(
        &method,
        &route,
        resp.status().as_u16(),
        t.elapsed().as_secs_f64(),
    );
    resp
}

fn esc(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Prometheus text format: sessions, captures, solves, HTTP latency, robot
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "meta",
    security(("bearer" = ["viewer"])),
    responses((status = 200, description = "Prometheus text exposition format 0.0.4", body = String, content_type = "text/plain"))
)]
async fn metrics(_: Viewer, State(st): State<AppState>) -> Response {
    let mut out = String::new();
    match st.service.store().metric_counts().await {
        Ok(c) => {
            let _ = writeln!(out, "# HELP armcal_sessions Capture sessions by state.");
            let _ = writeln!(out, "# TYPE armcal_sessions gauge");
            for (state, n) in &c.sessions {
                let _ = writeln!(out, "armcal_sessions{{state=\"{}\"}} {n}", esc(state));
            }
            let _ = writeln!(out, "# HELP armcal_captures Captures stored.");
            let _ = writeln!(out, "# TYPE armcal_captures gauge");
            let _ = writeln!(out, "armcal_captures {}", c.captures);
            let _ = writeln!(out, "# HELP armcal_solves Solves by status.");
            let _ = writeln!(out, "# TYPE armcal_solves gauge");
            for (status, n) in &c.solves {
                let _ = writeln!(out, "armcal_solves{{status=\"{}\"}} {n}", esc(status));
            }
            let _ = writeln!(
                out,
                "# HELP armcal_solve_duration_seconds Wall-clock of finished solves by method."
            );
            let _ = writeln!(out, "# TYPE armcal_solve_duration_seconds summary");
            for (method, (n, sum)) in &c.solve_seconds {
                let m = esc(method);
                let _ = writeln!(
                    out,
                    "armcal_solve_duration_seconds_sum{{method=\"{m}\"}} {sum}"
                );
                let _ = writeln!(
                    out,
                    "armcal_solve_duration_seconds_count{{method=\"{m}\"}} {n}"
                );
            }
            let _ = writeln!(out, "# HELP armcal_calibrations Calibrations stored.");
            let _ = writeln!(out, "# TYPE armcal_calibrations gauge");
            let _ = writeln!(out, "armcal_calibrations {}", c.calibrations);
        }
        Err(e) => {
            let _ = writeln!(out, "# store unavailable: {}", esc(&e.to_string()));
        }
    }
    let robot_ok = st.service.cell().await.map(|c| c.robot_status.is_ok());
    let _ = writeln!(
        out,
        "# HELP armcal_robot_up Whether the robot controller answers (1) or not (0)."
    );
    let _ = writeln!(out, "# TYPE armcal_robot_up gauge");
    let _ = writeln!(
        out,
        "armcal_robot_up {}",
        u8::from(matches!(robot_ok, Ok(true)))
    );
    let _ = writeln!(
        out,
        "# HELP armcal_http_request_duration_seconds HTTP requests by method, route and status."
    );
    let _ = writeln!(out, "# TYPE armcal_http_request_duration_seconds histogram");
    let snapshot = st
        .http
        .by_key
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    for ((method, route, status), h) in &snapshot {
        let labels = format!(
            "method=\"{}\",route=\"{}\",status=\"{status}\"",
            esc(method),
            esc(route)
        );
        for (b, n) in BUCKETS_S.iter().zip(h.counts) {
            let _ = writeln!(
                out,
                "armcal_http_request_duration_seconds_bucket{{{labels},le=\"{b}\"}} {n}"
            );
        }
        let _ = writeln!(
            out,
            "armcal_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} {}",
            h.count
        );
        let _ = writeln!(
            out,
            "armcal_http_request_duration_seconds_sum{{{labels}}} {}",
            h.sum_s
        );
        let _ = writeln!(
            out,
            "armcal_http_request_duration_seconds_count{{{labels}}} {}",
            h.count
        );
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
        .into_response()
}
