//! The daemon over real HTTP on a random port, on a small simulated cell with a temp
//! data directory: a whole session → solve → activate flow, error shapes, the auth
//! matrix, abort, and resuming a session left running by a crash.

use armcal::api;
use armcal::dataset::Split;
use armcal::service::SessionPlan;
use armcal::sim::WorldOptions;
use armcal::store::{NewCapture, NewSession, Role, SessionState, Store};
use serde_json::json;
use std::time::{Duration, Instant};

use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_session_solve_activate_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;

    let (s, v) = srv.get("/health").await;
    assert_eq!((s, v["status"].as_str()), (200, Some("ok")));
    let (s, v) = srv.get("/openapi.json").await;
    assert_eq!(s, 200);
    assert!(v["paths"]["/api/v1/sessions/{id}/{action}"]["post"].is_object());
    let page = reqwest::get(format!("http://{}/", srv.addr)).await.unwrap();
    assert_eq!(page.status(), 200);
    assert!(page.text().await.unwrap().contains("STOP"));

    let (s, cell) = srv.get("/cell").await;
    assert_eq!(s, 200, "{cell}");
    assert_eq!(cell["robot"], "panda");
    assert_eq!(cell["camera"]["width"], IMAGE.width);
    assert!(cell["active_calibration"].is_null());

    let (s, created) = srv
        .post(
            "/sessions",
            json!({"name": "it", "placements": 3, "poses_per_placement": 6, "test_poses": 1}),
        )
        .await;
    assert_eq!(s, 201, "{created}");
    assert_eq!(created["state"], "created");
    let id = created["id"].as_i64().unwrap();

    let mut events = open_events(srv.addr).await;
    read_until(&mut events, "\r\n\r\n").await;
    let (s, v) = srv.post(&format!("/sessions/{id}/start"), json!({})).await;
    assert_eq!(s, 200, "{v}");
    let text = read_until(&mut events, "event: session").await;
    assert!(text.contains("\"type\":\"session\""), "{text}");

    let done = srv
        .wait_session(id, |v| v["state"] != "running", "the session to end")
        .await;
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["progress"]["total"], 21, "{done}");

    let (s, caps) = srv.get(&format!("/sessions/{id}/captures")).await;
    assert_eq!(s, 200);
    let caps = caps.as_array().unwrap().clone();
    let skipped = done["progress"]["skipped"].as_array().unwrap().len();
    assert_eq!(caps.len() + skipped, 21, "{done}");
    assert!(caps.len() >= 18, "{} captures, {done}", caps.len());
    let mut keys: Vec<&str> = caps.iter().map(|c| c["key"].as_str().unwrap()).collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), caps.len(), "keys are unique");
    let found = caps
        .iter()
        .filter(|c| c["detection"]["found"] == true)
        .count();
    assert!(
        found * 10 >= caps.len() * 8,
        "board found in {found}/{}",
        caps.len()
    );
    for c in caps.iter().take(3) {
        let url = format!("http://{}{}", srv.addr, c["image_url"].as_str().unwrap());
        let r = reqwest::get(url).await.unwrap();
        assert_eq!(r.status(), 200);
        assert_eq!(r.headers()["content-type"], "image/png");
        let img = image::load_from_memory(&r.bytes().await.unwrap()).expect("decodes");
        assert_eq!((img.width(), img.height()), (IMAGE.width, IMAGE.height));
        // The thumbnail: scaled, with the corners drawn in colour on the grey image.
        let id = c["id"].as_i64().unwrap();
        let url = format!(
            "http://{}/api/v1/captures/{id}/thumbnail?width=200",
            srv.addr
        );
        let r = reqwest::get(url).await.unwrap();
        assert_eq!(r.status(), 200);
        let thumb = image::load_from_memory(&r.bytes().await.unwrap())
            .expect("decodes")
            .to_rgb8();
        assert_eq!(thumb.width(), 200);
        let coloured = thumb
            .pixels()
            .filter(|p| p[0] != p[1] || p[1] != p[2])
            .count();
        if c["detection"]["found"] == true {
            assert!(coloured > 50, "corners drawn: {coloured} coloured pixels");
        }
        let url = format!("http://{}/api/v1/captures/{id}/thumbnail?width=5", srv.addr);
        assert_eq!(reqwest::get(url).await.unwrap().status(), 400);
        // The default width (rendered in the background after the capture, or now),
        // then the same bytes again from the cache.
        let url = format!("http://{}/api/v1/captures/{id}/thumbnail", srv.addr);
        let first = reqwest::get(&url).await.unwrap().bytes().await.unwrap();
        let again = reqwest::get(&url).await.unwrap().bytes().await.unwrap();
        assert_eq!(first, again);
        let img = image::load_from_memory(&first).expect("decodes");
        assert_eq!(img.width(), 320);
    }
    let url = format!("http://{}/api/v1/captures/999999/thumbnail", srv.addr);
    assert_eq!(reqwest::get(url).await.unwrap().status(), 404);

    let (s, solve) = srv
        .post("/solves", json!({"session_id": id, "method": "ba"}))
        .await;
    assert_eq!(s, 202, "{solve}");
    let solve_id = solve["id"].as_i64().unwrap();
    let deadline = Instant::now() + Duration::from_secs(240);
    let solved = loop {
        let (s, v) = srv.get(&format!("/solves/{solve_id}")).await;
        assert_eq!(s, 200);
        if v["status"] != "queued" && v["status"] != "running" && !v["calibration_id"].is_null()
            || v["status"] == "failed"
        {
            break v;
        }
        assert!(Instant::now() < deadline, "solve timed out: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(solved["status"], "done", "{solved}");
    let cal_id = solved["calibration_id"].as_i64().unwrap();
    let (s, cal) = srv.get(&format!("/calibrations/{cal_id}")).await;
    assert_eq!(s, 200);
    let rms = cal["rms_px"].as_f64().unwrap();
    assert!(rms < 1.0, "RMS {rms} px");
    assert_eq!(cal["version"], 1);
    assert_eq!(cal["session"], id);
    assert_eq!(cal["solve"], solve_id);
    assert!(!cal["parameters"].as_array().unwrap().is_empty());

    let (s, v) = srv
        .post(&format!("/calibrations/{cal_id}/activate"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["active"], true);
    let (_, cell) = srv.get("/cell").await;
    assert_eq!(cell["active_calibration"]["id"], cal_id, "{cell}");
    let (_, list) = srv.get("/calibrations").await;
    assert_eq!(list.as_array().unwrap().len(), 1);

    drop(events);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_have_the_documented_shape_and_status() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;

    let (s, v) = srv.get("/sessions/999").await;
    assert_error(s, &v, 404, "not_found");
    let (s, v) = srv.get("/sessions/abc").await;
    assert_error(s, &v, 422, "invalid_path");
    let (s, v) = srv.get("/captures/5/image").await;
    assert_error(s, &v, 404, "not_found");
    let (s, v) = srv.get("/no/such/route").await;
    assert_error(s, &v, 404, "no_route");

    let (s, v) = srv.post("/sessions", json!({"placements": "three"})).await;
    assert_error(s, &v, 422, "invalid_body");
    let r = srv
        .req(reqwest::Method::POST, "/sessions")
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 422, "invalid_body");
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 99, "poses_per_placement": 3}),
        )
        .await;
    assert_error(s, &v, 422, "invalid_request");
    let big = "x".repeat(api::MAX_BODY_BYTES + 10);
    let (s, v) = srv.post("/sessions", json!({"name": big})).await;
    assert_error(s, &v, 413, "payload_too_large");

    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().unwrap();
    let (s, v) = srv.post(&format!("/sessions/{id}/resume"), json!({})).await;
    assert_error(s, &v, 409, "invalid_transition");
    assert_eq!(v["detail"]["from"], "created");
    let (s, v) = srv
        .post("/solves", json!({"session_id": id, "method": "ba"}))
        .await;
    assert_error(s, &v, 409, "conflict");
    let (s, v) = srv
        .post("/solves", json!({"session_id": 999, "method": "ba"}))
        .await;
    assert_error(s, &v, 404, "not_found");
    let (s, v) = srv.post(&format!("/sessions/{id}/abort"), json!({})).await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = srv
        .post("/solves", json!({"session_id": id, "method": "magic"}))
        .await;
    assert_error(s, &v, 422, "invalid_request");
    let (s, v) = srv.post(&format!("/sessions/{id}/start"), json!({})).await;
    assert_error(s, &v, 409, "invalid_transition");
    let (s, v) = srv.post("/calibrations/42/activate", json!({})).await;
    assert_error(s, &v, 404, "not_found");
    srv.stop().await;
}

/// Checks the security headers of one answer (`what` names it in the messages).
fn assert_security_headers(headers: &reqwest::header::HeaderMap, what: &str) {
    let get = |name: &str| {
        headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or_else(|| panic!("{what}: no {name} header in {headers:?}"))
    };
    let csp = get("content-security-policy");
    for directive in [
        "default-src 'self'",
        "script-src 'self'",
        "style-src 'self'",
        "img-src 'self' data: blob:",
        "connect-src 'self'",
        "frame-ancestors 'none'",
        "base-uri 'none'",
        "form-action 'self'",
    ] {
        assert!(
            csp.split(';').any(|d| d.trim().starts_with(directive)),
            "{what}: {directive} missing from {csp}"
        );
    }
    assert!(
        !csp.contains("unsafe") && !csp.contains('*'),
        "{what}: {csp}"
    );
    assert_eq!(get("x-frame-options"), "DENY", "{what}");
    assert_eq!(get("x-content-type-options"), "nosniff", "{what}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_answer_carries_the_security_headers() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let root = format!("http://{}", srv.addr);
    for (method, url, status) in [
        ("GET", format!("{root}/"), 200),
        ("GET", format!("{root}/js/main.js"), 200),
        ("GET", format!("{root}/style.css"), 200),
        ("GET", format!("{root}/api-docs"), 200),
        ("GET", format!("{root}/metrics"), 200),
        ("GET", format!("{}/health", srv.base), 200),
        ("GET", format!("{}/sessions/999", srv.base), 404),
        ("GET", format!("{}/sessions/abc", srv.base), 422),
        ("GET", format!("{}/no/such/route", srv.base), 404),
        ("GET", format!("{root}/no-such-file.js"), 404),
        ("DELETE", format!("{}/health", srv.base), 405),
    ] {
        let r = srv
            .http
            .request(method.parse().unwrap(), &url)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), status, "{method} {url}");
        assert_security_headers(r.headers(), &format!("{method} {url}"));
    }
    let big = "x".repeat(api::MAX_BODY_BYTES + 10);
    let r = srv
        .req(reqwest::Method::POST, "/sessions")
        .json(&json!({ "name": big }))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 413);
    assert_security_headers(r.headers(), "a body too large");

    // The event stream: its head, read off the socket (the body never ends).
    let mut events = open_events(srv.addr).await;
    let head = read_until(&mut events, "\r\n\r\n").await;
    let head = head.split("\r\n\r\n").next().unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: text/event-stream"),
        "{head}"
    );
    let mut headers = reqwest::header::HeaderMap::new();
    for line in head.lines().skip(1) {
        if let Some((k, v)) = line.split_once(':') {
            headers.insert(
                reqwest::header::HeaderName::from_bytes(k.trim().as_bytes()).unwrap(),
                v.trim().parse().unwrap(),
            );
        }
    }
    assert_security_headers(&headers, "the event stream");
    drop(events);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_matrix() {
    let dir = tempfile::tempdir().unwrap();
    let mut srv = Server::start(&dir.path().join("data"), true).await;
    let store = srv.service.store().clone();
    let (_, viewer) = store.add_token("viewer", Role::Viewer).await.unwrap();
    let (_, operator) = store.add_token("operator", Role::Operator).await.unwrap();
    let (_, admin) = store.add_token("admin", Role::Admin).await.unwrap();

    let (s, _) = srv.get("/health").await;
    assert_eq!(s, 200, "health is public");
    let (s, v) = srv.get("/cell").await;
    assert_error(s, &v, 401, "unauthorized");
    srv.token = Some("armcal_not-a-token".into());
    let (s, v) = srv.get("/cell").await;
    assert_error(s, &v, 401, "unauthorized");

    srv.token = Some(viewer);
    let (s, _) = srv.get("/cell").await;
    assert_eq!(s, 200);
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_error(s, &v, 403, "forbidden");

    srv.token = Some(operator);
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().unwrap();
    // Operators activate calibrations (authorised; there is none yet).
    let (s, v) = srv.post("/calibrations/1/activate", json!({})).await;
    assert_error(s, &v, 404, "not_found");

    let op = srv.token.take();
    srv.token = store
        .add_token("viewer2", Role::Viewer)
        .await
        .ok()
        .map(|t| t.1);
    let (s, v) = srv.post(&format!("/sessions/{id}/start"), json!({})).await;
    assert_error(s, &v, 403, "forbidden");
    let (s, v) = srv.post("/robot/stop", json!({})).await;
    assert_error(s, &v, 403, "forbidden");
    srv.token = op;
    let (s, v) = srv.post(&format!("/sessions/{id}/abort"), json!({})).await;
    assert_eq!(s, 200, "{v}");

    srv.token = Some(admin);
    let (s, v) = srv.post("/calibrations/1/activate", json!({})).await;
    assert_error(s, &v, 404, "not_found");
    // Every mutating call above that succeeded is in the audit log under its token.
    let audit = store.list_audit(100, None).await.unwrap();
    assert!(
        audit
            .iter()
            .any(|a| a.actor == "operator" && a.action == "session.abort")
    );
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abort_mid_session_keeps_stored_captures() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 2, "poses_per_placement": 20}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().unwrap();
    let (s, _) = srv.post(&format!("/sessions/{id}/start"), json!({})).await;
    assert_eq!(s, 200);
    srv.wait_session(
        id,
        |v| v["progress"]["captured"].as_u64().unwrap_or(0) >= 3,
        "three captures",
    )
    .await;
    // A second session cannot take the arm meanwhile.
    let (_, other) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    let (s, v) = srv
        .post(&format!("/sessions/{}/start", other["id"]), json!({}))
        .await;
    assert_error(s, &v, 409, "conflict");

    let (s, v) = srv.post(&format!("/sessions/{id}/abort"), json!({})).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["state"], "aborted");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (_, caps1) = srv.get(&format!("/sessions/{id}/captures")).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (_, caps2) = srv.get(&format!("/sessions/{id}/captures")).await;
    let n = caps1.as_array().unwrap().len();
    assert!((3..40).contains(&n), "{n} captures");
    assert_eq!(caps1, caps2, "nothing is added after the abort");
    for c in caps2.as_array().unwrap() {
        let url = format!("http://{}{}", srv.addr, c["image_url"].as_str().unwrap());
        let bytes = reqwest::get(url).await.unwrap().bytes().await.unwrap();
        image::load_from_memory(&bytes).expect("stored image decodes");
    }
    // The arm is free again.
    let (s, v) = srv
        .post(&format!("/sessions/{}/start", other["id"]), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    let v = srv
        .wait_session(
            other["id"].as_i64().unwrap(),
            |v| v["state"] != "running",
            "the second session",
        )
        .await;
    assert_eq!(v["state"], "done", "{v}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_session_resumes_after_a_restart_without_repeating_captures() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // What a crash leaves: a running session with its first capture stored.
    let plan = SessionPlan {
        placements: 1,
        poses_per_placement: 4,
        test_poses: 0,
        seed: 3,
        confirm_placements: false,
    };
    let first_sha;
    let id;
    {
        let store = Store::open(&data).await.unwrap();
        id = store
            .create_session(NewSession {
                name: "crashed".into(),
                robot: "panda".into(),
                board: WorldOptions::default().board,
                camera: IMAGE,
                parameters: serde_json::to_value(&plan).unwrap(),
                nominal: None,
            })
            .await
            .unwrap();
        store
            .set_session_state(id, SessionState::Running)
            .await
            .unwrap();
        let img = image::GrayImage::from_pixel(IMAGE.width, IMAGE.height, image::Luma([90]));
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png).unwrap();
        let c = store
            .add_capture(
                id,
                NewCapture {
                    key: SessionPlan::key(0, 0),
                    placement: 0,
                    split: Split::Train,
                    joints: Some(vec![0.0; 7]),
                    flange_pose: None,
                    image_bytes: png.into_inner(),
                    depth_bytes: None,
                    captured_at_ms: None,
                    detection: None,
                },
            )
            .await
            .unwrap();
        first_sha = store.get_capture(c).await.unwrap().image_sha256;
        store.close().await;
    }
    let srv = Server::start(&data, false).await;
    let v = srv
        .wait_session(id.0, |v| v["state"] != "running", "the resumed session")
        .await;
    assert_eq!(v["state"], "done", "{v}");
    let (_, caps) = srv.get(&format!("/sessions/{}/captures", id.0)).await;
    let caps = caps.as_array().unwrap();
    let keys: Vec<&str> = caps.iter().map(|c| c["key"].as_str().unwrap()).collect();
    assert_eq!(keys, ["p0-0", "p0-1", "p0-2", "p0-3"], "{v}");
    assert_eq!(caps[0]["image_sha256"], first_sha.as_str(), "p0-0 was kept");
    srv.stop().await;
}

/// One operation of the served OpenAPI document: method (lowercase), path, least role.
struct Route {
    method: String,
    path: String,
    role: String,
}

/// Every operation of the document with its `x-armcal-role`; panics on an operation
/// without one (every route must state its role).
fn documented_routes(doc: &serde_json::Value) -> Vec<Route> {
    let paths = doc["paths"].as_object().expect("the document has paths");
    let mut routes = Vec::new();
    for (path, item) in paths {
        for (method, op) in item.as_object().expect("a path item is an object") {
            let role = op[api::openapi::ROLE_EXTENSION]
                .as_str()
                .unwrap_or_else(|| panic!("{method} {path} has no role: {op}"));
            routes.push(Route {
                method: method.clone(),
                path: path.clone(),
                role: role.to_string(),
            });
        }
    }
    routes
}

/// A request to a documented route with its ids filled in (`{id}` = 1, `{placement}`
/// = 0, `{action}` = pause), an empty JSON body where the method takes one, and `token`
/// when given.
fn route_request(srv: &Server, r: &Route, token: Option<&str>) -> reqwest::RequestBuilder {
    // Token 1 is one the auth matrix uses: revoking it would change later answers.
    let id = if r.path.starts_with("/api/v1/tokens/") {
        "999"
    } else {
        "1"
    };
    let path = r
        .path
        .replace("{id}", id)
        .replace("{placement}", "0")
        .replace("{action}", "pause");
    let method = reqwest::Method::from_bytes(r.method.to_uppercase().as_bytes()).unwrap();
    let mut req = srv
        .http
        .request(method.clone(), format!("http://{}{path}", srv.addr));
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    if method != reqwest::Method::GET && method != reqwest::Method::DELETE {
        req = req.json(&json!({}));
    }
    req
}

/// The generated document and the router agree: every documented route answers
/// (anything but the router's own `no_route` 404), the document has every route the
/// daemon had before it was generated, and `/metrics` speaks Prometheus text with the
/// request just made.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_route_answers_and_metrics_count_them() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (_, doc) = srv.get("/openapi.json").await;
    let routes = documented_routes(&doc);
    assert_eq!(routes.len(), 39, "operations in the document");
    for (method, path) in [
        ("get", "/metrics"),
        ("get", "/api/v1/health"),
        ("get", "/api/v1/openapi.json"),
        (
            "post",
            "/api/v1/sessions/{id}/placements/{placement}/confirm",
        ),
        ("get", "/api/v1/captures/{id}/thumbnail"),
        ("post", "/api/v1/solves/{id}/cancel"),
        ("post", "/api/v1/sessions/{id}/{action}"),
        ("get", "/api/v1/events"),
        ("post", "/api/v1/kinematics/ik"),
        ("delete", "/api/v1/schedules/{id}"),
        ("get", "/api/v1/whoami"),
        ("delete", "/api/v1/tokens/{id}"),
    ] {
        assert!(
            doc["paths"][path][method].is_object(),
            "{method} {path} missing from the document"
        );
    }
    for r in &routes {
        if r.path.ends_with("/events") {
            continue; // a stream; covered by the session test
        }
        let resp = route_request(&srv, r, None).send().await.unwrap();
        let status = resp.status().as_u16();
        let body: serde_json::Value = resp.json().await.unwrap_or_default();
        assert!(
            !(status == 404 && body["error"] == "no_route"),
            "{} {} is documented but not routed",
            r.method,
            r.path
        );
        assert_ne!(status, 500, "{} {}: {body}", r.method, r.path);
    }
    let text = reqwest::get(format!("http://{}/metrics", srv.addr))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        text.contains("# TYPE armcal_http_request_duration_seconds histogram"),
        "{text}"
    );
    assert!(text.contains("armcal_captures 0"), "{text}");
    assert!(
        text.contains("route=\"/api/v1/sessions/{id}\""),
        "route templates, not raw paths: {text}"
    );
    assert!(text.contains("armcal_robot_up 1"), "{text}");
    // The interactive docs are served from the binary (no CDN) and read the document.
    let page = reqwest::get(format!("http://{}/api-docs", srv.addr))
        .await
        .unwrap();
    assert_eq!(page.status(), 200);
    let html = page.text().await.unwrap();
    assert!(
        html.contains("/js/api-docs.js") && !html.contains("https://"),
        "{html}"
    );
    // The page's module (no inline script under the security policy) reads the document.
    let module = reqwest::get(format!("http://{}/js/api-docs.js", srv.addr))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        module.contains("/api/v1/openapi.json") && !module.contains("https://"),
        "{module}"
    );
    for asset in [
        "/vendor/swagger-ui/swagger-ui-bundle.js",
        "/vendor/swagger-ui/swagger-ui.css",
    ] {
        let r = reqwest::get(format!("http://{}{asset}", srv.addr))
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{asset}");
        assert!(r.bytes().await.unwrap().len() > 100_000, "{asset}");
    }
    srv.stop().await;
}

/// Every request body is a JSON object, as the document says: an array (which serde
/// would read as the struct's fields in order), or any other non-object, is 422
/// `invalid_body` on every operation that takes a body, before the handler runs. The
/// array `[null, 1, 2]` is a valid session by position, so the check has teeth.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_bodies_must_be_json_objects() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (_, doc) = srv.get("/openapi.json").await;
    let mut with_body = 0;
    for r in documented_routes(&doc) {
        let op = &doc["paths"][&r.path][&r.method];
        let Some(body) = op.get("requestBody") else {
            continue;
        };
        with_body += 1;
        let what = format!("{} {}", r.method, r.path);
        // What the document promises: an object.
        let schema = &body["content"]["application/json"]["schema"];
        let schema = match schema["$ref"].as_str() {
            Some(r) => r
                .strip_prefix('#')
                .and_then(|p| doc.pointer(p))
                .unwrap_or_else(|| panic!("{what}: {r} does not resolve")),
            None => schema,
        };
        assert_eq!(schema["type"], "object", "{what}: {schema}");
        let path = r
            .path
            .trim_start_matches("/api/v1")
            .replace("{id}", "1")
            .replace("{placement}", "0")
            .replace("{action}", "pause");
        let method = reqwest::Method::from_bytes(r.method.to_uppercase().as_bytes()).unwrap();
        for bad in [
            json!([null, 1, 2]),
            json!([]),
            json!("x"),
            json!(3),
            json!(null),
        ] {
            let reply = srv.send(method.clone(), &path, Some(bad.clone())).await;
            let v = reply.json();
            assert_error(reply.status, &v, 422, "invalid_body");
            assert!(
                v["message"]
                    .as_str()
                    .unwrap()
                    .contains("expected a JSON object"),
                "{what} {bad}: {v}"
            );
        }
    }
    assert!(with_body >= 6, "{with_body} operations take a body");
    // The same fields as an object are a session.
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"name": null, "placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    srv.stop().await;
}

/// Guessing tokens is rate limited per client address: after 10 failed token checks
/// within a minute the address gets 429 (even with a valid token) until the minute ends.
/// Path-traversal attempts on the image and export routes are 4xx, never a file.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_failures_are_rate_limited_and_paths_do_not_traverse() {
    let dir = tempfile::tempdir().unwrap();
    let mut srv = Server::start(&dir.path().join("data"), true).await;
    let viewer = srv.add_token("viewer", Role::Viewer).await;
    srv.token = Some(viewer.clone());
    for path in [
        "/captures/..%2F..%2Fdata.sqlite/image",
        "/captures/1%2F..%2F..%2Fetc%2Fpasswd/image",
        "/calibrations/..%2F1/export?format=json",
        "/calibrations/1/export?format=..%2F..%2Fetc%2Fpasswd",
    ] {
        let r = srv.req(reqwest::Method::GET, path).send().await.unwrap();
        let s = r.status().as_u16();
        assert!((400..500).contains(&s), "{path}: {s}");
    }
    srv.token = Some("armcal_wrong".into());
    for i in 0..armcal::api::auth::MAX_FAILURES {
        let (s, v) = srv.get("/cell").await;
        assert_eq!(s, 401, "attempt {i}: {v}");
    }
    let (s, v) = srv.get("/cell").await;
    assert_error(s, &v, 429, "too_many_auth_failures");
    assert!(v["detail"]["retry_after_s"].as_u64().unwrap() <= 60, "{v}");
    srv.token = Some(viewer);
    let (s, v) = srv.get("/cell").await;
    assert_error(s, &v, 429, "too_many_auth_failures");
    let (s, _) = srv.get("/health").await;
    assert_eq!(s, 200, "public routes stay open");
    srv.stop().await;
}

/// `[server] auth_failure_limit` moves the lock-out: with a limit of 25, the 25 failures
/// after the default limit (10) are still 401 and a valid token still works; the 26th
/// failure is 429, and the message names the configured limit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_failure_limit_is_configurable() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(&dir.path().join("data"));
    opts.config.server.auth_failure_limit = 25;
    let mut srv = Server::start_with(opts, true).await;
    let viewer = srv.add_token("viewer", Role::Viewer).await;
    srv.token = Some("armcal_wrong".into());
    for i in 0..25 {
        let (s, v) = srv.get("/cell").await;
        assert_eq!(s, 401, "attempt {i}: {v}");
        if i == armcal::api::auth::MAX_FAILURES {
            // Past the default limit, a valid token is still let in.
            srv.token = Some(viewer.clone());
            let (s, v) = srv.get("/cell").await;
            assert_eq!(s, 200, "{v}");
            srv.token = Some("armcal_wrong".into());
        }
    }
    let (s, v) = srv.get("/cell").await;
    assert_error(s, &v, 429, "too_many_auth_failures");
    assert!(
        v["message"]
            .as_str()
            .unwrap()
            .starts_with("25 failed token checks"),
        "{v}"
    );
    srv.stop().await;
}

/// The whole auth matrix, from the served document's `x-armcal-role`s: every route x
/// (no token, viewer, operator, admin). Below the route's role: 401 without a token,
/// 403 with a weaker one; at or above it: anything but 401/403. So a role in the
/// document that is wrong either way fails here.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_matrix_every_route_and_role() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), true).await;
    let store = srv.service.store().clone();
    let mut tokens = vec![(0u8, None)];
    for (rank, name, role) in [
        (1u8, "v", Role::Viewer),
        (2, "o", Role::Operator),
        (3, "a", Role::Admin),
    ] {
        tokens.push((rank, Some(store.add_token(name, role).await.unwrap().1)));
    }
    let need = |role: &str| match role {
        "none" => 0u8,
        "viewer" => 1,
        "operator" => 2,
        "admin" => 3,
        other => panic!("unknown role {other} in the document"),
    };
    let mut checked = 0;
    let (_, doc) = srv.get("/openapi.json").await;
    for r in documented_routes(&doc) {
        if r.path.ends_with("/events") {
            continue; // a stream: its auth is checked in auth_matrix
        }
        for (rank, token) in &tokens {
            let resp = route_request(&srv, &r, token.as_deref())
                .send()
                .await
                .unwrap();
            let status = resp.status().as_u16();
            let want = need(&r.role);
            let what = format!(
                "{} {} with rank {rank} (needs {})",
                r.method, r.path, r.role
            );
            if *rank < want {
                let expected = if *rank == 0 { 401 } else { 403 };
                assert_eq!(status, expected, "{what}");
            } else {
                assert!(
                    status != 401 && status != 403 && status != 500,
                    "{what}: {status}"
                );
            }
            checked += 1;
        }
    }
    assert!(checked >= 4 * 25, "{checked} checks");
    srv.stop().await;
}

/// A session that asks for the technician's confirmation waits at each placement
/// (progress says which), captures after the confirmation, and refuses bad ones.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn placements_wait_for_the_technicians_confirmation() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 2, "poses_per_placement": 2, "confirm_placements": true}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().unwrap();
    let (s, v) = srv
        .post(&format!("/sessions/{id}/placements/5/confirm"), json!({}))
        .await;
    assert_error(s, &v, 422, "invalid_request");
    let (s, v) = srv.post(&format!("/sessions/{id}/start"), json!({})).await;
    assert_eq!(s, 200, "{v}");
    let waiting = srv
        .wait_session(
            id,
            |v| v["progress"]["awaiting_placement"] == 0,
            "the first prompt",
        )
        .await;
    assert_eq!(waiting["progress"]["captured"], 0, "{waiting}");
    assert!(
        waiting["progress"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("position 1")),
        "{waiting}"
    );
    let (s, v) = srv
        .post(&format!("/sessions/{id}/placements/0/confirm"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    let second = srv
        .wait_session(
            id,
            |v| v["progress"]["awaiting_placement"] == 1,
            "the second prompt",
        )
        .await;
    assert_eq!(second["progress"]["captured"], 2, "{second}");
    let (s, v) = srv
        .post(&format!("/sessions/{id}/placements/1/confirm"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    let done = srv
        .wait_session(id, |v| v["state"] != "running", "the session to end")
        .await;
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["progress"]["captured"], 4, "{done}");
    // Fixed-board sessions ask nothing and refuse confirmations.
    let (_, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    let other = v["id"].as_i64().unwrap_or_else(|| panic!("{v}"));
    let (s, v) = srv
        .post(
            &format!("/sessions/{other}/placements/0/confirm"),
            json!({}),
        )
        .await;
    assert_error(s, &v, 409, "conflict");
    srv.stop().await;
}

/// The generated document, as served.
async fn served_document() -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), true).await;
    let (s, doc) = srv.get("/openapi.json").await;
    assert_eq!(s, 200, "the document is public: {doc}");
    srv.stop().await;
    doc
}

/// The official OpenAPI 3.1 JSON Schema (tests/data/openapi/README.md).
fn openapi_3_1_validator() -> jsonschema::Validator {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/openapi/schema-3.1.json"
    );
    let text = std::fs::read_to_string(path).expect("the OpenAPI 3.1 schema is in tests/data");
    let schema: serde_json::Value = serde_json::from_str(&text).expect("the schema is JSON");
    jsonschema::options()
        .should_validate_formats(true)
        .build(&schema)
        .expect("the OpenAPI 3.1 schema compiles")
}

fn schema_errors(v: &jsonschema::Validator, doc: &serde_json::Value) -> Vec<String> {
    v.iter_errors(doc)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect()
}

/// The served document is OpenAPI 3.1 by the official schema; the check has teeth
/// (documents broken in typical ways are rejected).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_document_is_valid_openapi_3_1() {
    let doc = served_document().await;
    let validator = openapi_3_1_validator();
    let errors = schema_errors(&validator, &doc);
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    assert!(
        doc["openapi"].as_str().unwrap().starts_with("3.1."),
        "{}",
        doc["openapi"]
    );
    assert_eq!(doc["info"]["title"], "armcal");
    assert_eq!(doc["info"]["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    let mut broken = Vec::new();
    let mut d = doc.clone();
    d.as_object_mut().unwrap().remove("info");
    broken.push(("no info", d));
    let mut d = doc.clone();
    d["paths"]["/api/v1/health"]["get"]["responses"] = json!([]);
    broken.push(("responses not an object", d));
    let mut d = doc.clone();
    d["paths"]["/api/v1/sessions/{id}"]["get"]["parameters"][0]["in"] = json!("body");
    broken.push(("a parameter in the body", d));
    let mut d = doc.clone();
    d["openapi"] = json!("3.0.3");
    broken.push(("another version", d));
    for (what, d) in broken {
        assert!(
            !schema_errors(&validator, &d).is_empty(),
            "{what} passes the schema"
        );
    }
}

/// A daemon without auth (`--no-auth`) serves the document without the token: no
/// operation has a security requirement or the token check's 401/403/429 answers (so a
/// client or contract test does not expect a refusal that never comes); each keeps its
/// role, and the rest of the document is the one served with auth.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_auth_the_document_requires_no_token() {
    let with = served_document().await;
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (s, without) = srv.get("/openapi.json").await;
    assert_eq!(s, 200, "{without}");
    srv.stop().await;
    let errors = schema_errors(&openapi_3_1_validator(), &without);
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    let routes = documented_routes(&without);
    assert_eq!(routes.len(), documented_routes(&with).len());
    let mut token_routes = 0;
    for r in &routes {
        let what = format!("{} {}", r.method, r.path);
        let (a, b) = (
            &with["paths"][&r.path][&r.method],
            &without["paths"][&r.path][&r.method],
        );
        assert_eq!(
            a[api::openapi::ROLE_EXTENSION],
            b[api::openapi::ROLE_EXTENSION],
            "{what}"
        );
        assert!(b.get("security").is_none(), "{what}: {b}");
        for s in ["401", "403", "429"] {
            assert!(b["responses"].get(s).is_none(), "{what}: {s}");
        }
        if r.role != "none" {
            token_routes += 1;
            assert!(a["responses"]["401"].is_object(), "{what}");
        }
        assert_eq!(a["requestBody"], b["requestBody"], "{what}");
        assert_eq!(a["responses"]["200"], b["responses"]["200"], "{what}");
    }
    assert!(token_routes > 20, "{token_routes}");
    assert_eq!(
        with["components"]["schemas"],
        without["components"]["schemas"]
    );
}

/// Every `"$ref"` in `v` (JSON pointer into the document, with its location).
fn refs(v: &serde_json::Value, at: &str, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(o) => {
            for (k, x) in o {
                if k == "$ref" {
                    out.push((at.to_string(), x.as_str().unwrap_or_default().to_string()));
                } else {
                    refs(x, &format!("{at}/{k}"), out);
                }
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                refs(x, &format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
}

/// Every `$ref` resolves inside the document; every operation states a known role that
/// matches its security requirement, has its path parameters, a 2xx answer with a
/// schema for each body it returns, and JSON errors of the `Error` schema.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_document_is_complete_and_consistent() {
    let doc = served_document().await;
    // Wire enumerations are spelled as serialised (found by schemathesis: the derive
    // once documented the Rust variant names, "Created" for "created").
    let schemas = &doc["components"]["schemas"];
    assert_eq!(
        schemas["SessionState"]["enum"],
        serde_json::json!(["created", "running", "paused", "done", "aborted", "failed"])
    );
    // The cell's robot status is the serialised Result: {"Ok": RobotStatus} | {"Err": text}.
    let status = &schemas["CellStatus"]["properties"]["robot_status"]["oneOf"];
    assert_eq!(status[0]["required"], json!(["Ok"]), "{status}");
    assert_eq!(status[1]["required"], json!(["Err"]), "{status}");
    assert_eq!(
        status[0]["properties"]["Ok"]["$ref"],
        "#/components/schemas/RobotStatus"
    );
    // The store's text enumerations are lowercase on the wire.
    for name in [
        "SessionState",
        "SolveStatus",
        "Role",
        "ValidationStatus",
        "ScheduleKind",
        "RunResult",
        "Verdict",
        "RunTrigger",
        "WebhookStatus",
    ] {
        let schema = &schemas[name];
        for v in schema["enum"].as_array().into_iter().flatten() {
            let v = v.as_str().unwrap_or_default();
            assert!(
                !v.starts_with(|c: char| c.is_ascii_uppercase()),
                "{name}: enum value {v:?} is a Rust variant name, not the wire spelling"
            );
        }
    }
    let mut all = Vec::new();
    refs(&doc, "", &mut all);
    assert!(all.len() > 50, "{} refs", all.len());
    for (at, r) in &all {
        let target = r
            .strip_prefix('#')
            .and_then(|p| doc.pointer(p))
            .unwrap_or_else(|| panic!("{at}: $ref {r:?} does not resolve"));
        assert!(target.is_object(), "{at}: {r} is not a schema");
    }
    let tags: Vec<&str> = doc["tags"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t["name"].as_str())
        .collect();
    let mut ids = std::collections::HashSet::new();
    for r in documented_routes(&doc) {
        let what = format!("{} {}", r.method, r.path);
        let op = &doc["paths"][&r.path][&r.method];
        assert!(
            ["none", "viewer", "operator", "admin"].contains(&r.role.as_str()),
            "{what}: role {}",
            r.role
        );
        if r.role == "none" {
            assert!(op.get("security").is_none(), "{what}: public but {op}");
        } else {
            assert_eq!(op["security"], json!([{"bearer": [r.role]}]), "{what}");
            assert!(
                op["description"].as_str().unwrap().contains(&r.role),
                "{what}"
            );
            for s in ["401", "403"] {
                assert!(op["responses"][s].is_object(), "{what}: no {s}");
            }
        }
        assert!(
            op["summary"].as_str().is_some_and(|s| !s.is_empty()),
            "{what}"
        );
        let tag = op["tags"][0].as_str().unwrap_or_default();
        assert!(
            tags.contains(&tag),
            "{what}: tag {tag:?} not among {tags:?}"
        );
        assert!(
            ids.insert(op["operationId"].to_string()),
            "{what}: operationId"
        );
        // The extractors' and the store's answers (schemathesis found them missing).
        let mut expected: Vec<&str> = Vec::new();
        if op.get("requestBody").is_some() {
            expected.extend(["413", "415", "422"]);
        }
        if r.path.contains('{') {
            expected.push("422");
        }
        if r.method != "get" {
            expected.extend(["503", "507"]);
        }
        for s in expected {
            assert_eq!(
                op["responses"][s]["content"]["application/json"]["schema"]["$ref"],
                "#/components/schemas/Error",
                "{what}: {s}"
            );
        }
        for name in r
            .path
            .split('{')
            .skip(1)
            .filter_map(|s| s.split('}').next())
        {
            let declared = op["parameters"].as_array().is_some_and(|ps| {
                ps.iter()
                    .any(|p| p["name"] == name && p["in"] == "path" && p["required"] == true)
            });
            assert!(declared, "{what}: path parameter {name} not declared");
        }
        let responses = op["responses"].as_object().unwrap();
        let mut ok = 0;
        for (status, resp) in responses {
            let content = resp["content"].as_object();
            if status.starts_with('2') {
                ok += 1;
                if status == "204" {
                    assert!(content.is_none(), "{what}: 204 with a body");
                    continue;
                }
                let content = content.unwrap_or_else(|| panic!("{what}: {status} has no body"));
                for (mime, media) in content {
                    // Binary images need none (OpenAPI 3.1, "Working with Binary Data").
                    assert!(
                        mime.starts_with("image/") || media["schema"].is_object(),
                        "{what}: {status} {mime} has no schema"
                    );
                }
            } else {
                assert_eq!(
                    resp["content"]["application/json"]["schema"]["$ref"],
                    "#/components/schemas/Error",
                    "{what}: {status}"
                );
            }
        }
        assert!(ok >= 1, "{what}: no 2xx answer");
    }
    // JSON answers are described, not just typed `object`.
    let session = &doc["components"]["schemas"]["SessionView"];
    assert!(session.to_string().contains("progress"), "{session}");
    let cal = &doc["paths"]["/api/v1/calibrations/{id}"]["get"]["responses"]["200"];
    assert_eq!(
        cal["content"]["application/json"]["schema"]["$ref"],
        "#/components/schemas/CalibrationDetail"
    );
}

/// Session actions are one typed path parameter: the document lists them (an enum
/// schema), each is routed, and an unknown one is a 404 `no_route` that lists them,
/// never a silent abort (the session stays as it was).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_actions_are_typed_and_unknown_ones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (_, doc) = srv.get("/openapi.json").await;
    let actions = json!(["start", "pause", "resume", "abort"]);
    assert_eq!(
        doc["components"]["schemas"]["SessionAction"]["enum"],
        actions
    );
    let op = &doc["paths"]["/api/v1/sessions/{id}/{action}"]["post"];
    let param = op["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "action")
        .unwrap_or_else(|| panic!("no action parameter: {op}"));
    assert_eq!(param["in"], "path");
    assert_eq!(
        param["schema"]["$ref"],
        "#/components/schemas/SessionAction"
    );

    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().unwrap();
    for bad in ["frobnicate", "Abort", "stop", "abort%20"] {
        let (s, v) = srv.post(&format!("/sessions/{id}/{bad}"), json!({})).await;
        assert_error(s, &v, 404, "no_route");
        assert_eq!(v["detail"]["actions"], actions, "{bad}: {v}");
    }
    let (_, v) = srv.get(&format!("/sessions/{id}")).await;
    assert_eq!(
        v["state"], "created",
        "an unknown action changed nothing: {v}"
    );
    // A known action that does not apply is the state machine's 409, with what is allowed.
    let (s, v) = srv.post(&format!("/sessions/{id}/pause"), json!({})).await;
    assert_error(s, &v, 409, "invalid_transition");
    let (s, v) = srv.post(&format!("/sessions/{id}/abort"), json!({})).await;
    assert_eq!((s, v["state"].as_str()), (200, Some("aborted")), "{v}");
    srv.stop().await;
}

/// The constraints the server enforces on query parameters are in the document (the
/// ranges of `samples`, `limit` and `width`, the required `format` and its names), every
/// operation with a path id documents its 404 and every write its 409, and a JSON export
/// is typed as JSON.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_document_states_the_constraints_and_answers() {
    let doc = served_document().await;
    let param = |path: &str, name: &str| -> serde_json::Value {
        doc["paths"][path]["get"]["parameters"]
            .as_array()
            .unwrap_or_else(|| panic!("no parameters on {path}"))
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no {name} on {path}"))
            .clone()
    };
    let range = |p: &serde_json::Value| {
        (
            p["schema"]["minimum"].as_f64(),
            p["schema"]["maximum"].as_f64(),
        )
    };
    let samples = param("/api/v1/calibrations/diff", "samples");
    assert_eq!(range(&samples), (Some(1.0), Some(20000.0)), "{samples}");
    let limit = param("/api/v1/schedules/{id}/runs", "limit");
    assert_eq!(range(&limit), (Some(1.0), Some(500.0)), "{limit}");
    let width = param("/api/v1/captures/{id}/thumbnail", "width");
    assert_eq!(range(&width), (Some(32.0), Some(1920.0)), "{width}");
    let format = param("/api/v1/calibrations/{id}/export", "format");
    assert_eq!(format["required"], true, "{format}");
    assert_eq!(
        format["schema"]["enum"],
        json!(["json", "ros", "opencv", "urdf", "ur"]),
        "{format}"
    );
    let export = &doc["paths"]["/api/v1/calibrations/{id}/export"]["get"]["responses"]["200"];
    assert_eq!(
        export["content"]["application/json"]["schema"]["type"], "object",
        "{export}"
    );
    // The bodies' ranges the service checks (schemathesis sent 0 placements, 0 m).
    let schemas = &doc["components"]["schemas"];
    for (schema, field) in [
        ("SessionRequest", "placements"),
        ("SessionRequest", "poses_per_placement"),
        ("ScheduleRequest", "placements"),
        ("ScheduleRequest", "poses_per_placement"),
        ("ScheduleChange", "placements"),
        ("ScheduleChange", "poses_per_placement"),
    ] {
        let p = &schemas[schema]["properties"][field];
        assert_eq!(p["minimum"], 1, "{schema}.{field}: {p}");
    }
    let standoff = &schemas["ValidationRequest"]["properties"]["standoff_m"];
    assert_eq!(standoff["exclusiveMinimum"], 0.0, "{standoff}");
    assert_eq!(standoff["maximum"], 0.5, "{standoff}");
    for r in documented_routes(&doc) {
        let op = &doc["paths"][&r.path][&r.method];
        if r.path.contains('{') {
            assert!(
                op["responses"]["404"].is_object(),
                "{} {}",
                r.method,
                r.path
            );
        }
        if r.method != "get" {
            assert!(
                op["responses"]["409"].is_object(),
                "{} {}",
                r.method,
                r.path
            );
        }
    }
}
