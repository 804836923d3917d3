//! The dashboard: static files from `web/`, embedded in the binary with `include_str!`
//! (a short table; the vendored libraries in `web/vendor/` are a handful of files, so
//! an embedding crate would add a dependency for no gain).

use super::AppState;
use axum::Router;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;

const HTML: &str = "text/html; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";

/// URL path, content type, body.
const FILES: &[(&str, &str, &str)] = &[
    ("/", HTML, include_str!("../../web/index.html")),
    ("/app.js", JS, include_str!("../../web/app.js")),
    ("/style.css", CSS, include_str!("../../web/style.css")),
    ("/api-docs", HTML, include_str!("../../web/api-docs.html")),
    (
        "/vendor/swagger-ui/swagger-ui-bundle.js",
        JS,
        include_str!("../../web/vendor/swagger-ui/swagger-ui-bundle.js"),
    ),
    (
        "/vendor/swagger-ui/swagger-ui.css",
        CSS,
        include_str!("../../web/vendor/swagger-ui/swagger-ui.css"),
    ),
    (
        "/vendor/uplot/uPlot.iife.min.js",
        JS,
        include_str!("../../web/vendor/uplot/uPlot.iife.min.js"),
    ),
    (
        "/vendor/uplot/uPlot.min.css",
        CSS,
        include_str!("../../web/vendor/uplot/uPlot.min.css"),
    ),
    (
        "/vendor/three/three.module.min.js",
        JS,
        include_str!("../../web/vendor/three/three.module.min.js"),
    ),
    (
        "/vendor/three/three.core.min.js",
        JS,
        include_str!("../../web/vendor/three/three.core.min.js"),
    ),
    (
        "/vendor/three/OrbitControls.js",
        JS,
        include_str!("../../web/vendor/three/OrbitControls.js"),
    ),
];

pub(super) fn router() -> Router<AppState> {
    FILES
        .iter()
        .fold(Router::new(), |router, &(path, mime, body)| {
            router.route(
                path,
                get(move || async move {
                    (
                        [
                            (header::CONTENT_TYPE, mime),
                            (header::CACHE_CONTROL, "no-cache"),
                        ],
                        body,
                    )
                        .into_response()
                }),
            )
        })
}
