//! What the integration test binaries (`tests/*/main.rs`) share, included by each as
//! `#[path = "../common/mod.rs"] mod common;`. Here: the API test harness, the daemon
//! on a small simulated cell with a temp data directory, served over real HTTP on a
//! random loopback port, and waiting for a condition ([`eventually`]). In submodules:
//! the `armcal` binary as a child process ([`cli`]), the fake UR controller with the
//! driver on it ([`ur`]), the chessboard renderer and vision helpers ([`vision`]).
//!
//! Helpers live here, not in the test files: a second copy of one in a test file is a
//! bug waiting to differ.
#![allow(dead_code)] // each test binary uses a different part

pub mod cli;
pub mod ur;
pub mod vision;

use armcal::api::{self, AppState};
use armcal::config::ArmcalConfig;
use armcal::dataset::ImageSize;
use armcal::hardware::sim::SimOptions;
use armcal::service::{Service, ServiceOptions};
use armcal::sim::WorldOptions;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

pub const IMAGE: ImageSize = ImageSize {
    width: 800,
    height: 450,
};

pub fn options(data: &Path) -> ServiceOptions {
    let mut cfg = ArmcalConfig::default();
    cfg.sim.placements = 3;
    cfg.sim.seed = 7;
    let mut o = ServiceOptions::new(cfg.clone(), data);
    o.world = Some(WorldOptions {
        image: IMAGE,
        distance: (0.3, 0.7),
        image_margin: 20.0,
        ..cfg.world_options()
    });
    o.sim = Some(SimOptions {
        time_scale: 0.002,
        ..cfg.sim_options()
    });
    o.settle = Duration::from_millis(1);
    o
}

/// [`options`] on an exact arm with clean frames (`[sim] ideal = true`), for tests
/// whose accuracy bounds only an exact cell meets.
pub fn ideal_options(data: &Path) -> ServiceOptions {
    let mut o = options(data);
    o.config.sim.ideal = true;
    let ideal = o.config.sim_options();
    o.sim = o.sim.map(|s| SimOptions {
        imperfections: ideal.imperfections,
        render: ideal.render,
        ..s
    });
    o
}

pub struct Server {
    pub base: String,
    pub addr: std::net::SocketAddr,
    pub http: reqwest::Client,
    pub token: Option<String>,
    pub service: Service,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl Server {
    pub async fn start(data: &Path, auth: bool) -> Server {
        Self::start_with(options(data), auth).await
    }

    /// [`Server::start`] with other service options (e.g. a changed configuration).
    pub async fn start_with(opts: ServiceOptions, auth: bool) -> Server {
        // As `armcal serve` does: the limiter takes `[server] auth_failure_limit`.
        let auth_failure_limit = opts.config.server.auth_failure_limit;
        let service = Service::start_with(opts).await.expect("service");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let state =
            AppState::new(service.clone(), auth).with_auth_failure_limit(auth_failure_limit);
        let task = tokio::spawn(api::serve(listener, state, async move {
            let _ = rx.await;
        }));
        Server {
            base: format!("http://{addr}/api/v1"),
            addr,
            http: reqwest::Client::new(),
            token: None,
            service,
            stop: Some(tx),
            task: Some(task),
        }
    }

    /// A request to `path` under `/api/v1`, with the token when one is set.
    pub fn req(&self, method: reqwest::Method, path: &str) -> reqwest::RequestBuilder {
        let r = self.http.request(method, format!("{}{path}", self.base));
        match &self.token {
            Some(t) => r.bearer_auth(t),
            None => r,
        }
    }

    /// Sends a request with an optional JSON body; the whole answer.
    pub async fn send(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> Reply {
        let mut r = self.req(method.clone(), path);
        if let Some(b) = body {
            r = r.json(&b);
        }
        let resp = r
            .send()
            .await
            .unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        Reply {
            status: resp.status().as_u16(),
            headers: resp.headers().clone(),
            text: resp.text().await.expect("body"),
        }
    }

    /// Sends a request; the status and the body as JSON (`Null` when it is not).
    async fn call(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> (u16, Value) {
        let r = self.send(method, path, body).await;
        let json = r.json();
        (r.status, json)
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        self.call(reqwest::Method::GET, path, None).await
    }

    pub async fn post(&self, path: &str, body: Value) -> (u16, Value) {
        self.call(reqwest::Method::POST, path, Some(body)).await
    }

    pub async fn put(&self, path: &str, body: Value) -> (u16, Value) {
        self.call(reqwest::Method::PUT, path, Some(body)).await
    }

    pub async fn delete(&self, path: &str) -> (u16, Value) {
        self.call(reqwest::Method::DELETE, path, None).await
    }

    /// `GET`, the whole answer (headers, body as text).
    pub async fn get_reply(&self, path: &str) -> Reply {
        self.send(reqwest::Method::GET, path, None).await
    }

    /// `POST` with a JSON body, the whole answer.
    pub async fn post_reply(&self, path: &str, body: Value) -> Reply {
        self.send(reqwest::Method::POST, path, Some(body)).await
    }

    pub async fn wait_session(&self, id: i64, pred: impl Fn(&Value) -> bool, what: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(240);
        loop {
            let (s, v) = self.get(&format!("/sessions/{id}")).await;
            assert_eq!(s, 200, "{v}");
            if pred(&v) {
                return v;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}: {v}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            t.await.expect("server task").expect("server");
        }
        self.service.shutdown().await;
    }
}

/// A whole answer: status, headers and the body as text (for routes that do not
/// answer JSON, or tests of headers).
pub struct Reply {
    pub status: u16,
    pub headers: reqwest::header::HeaderMap,
    pub text: String,
}

impl Reply {
    /// The body as JSON (`Null` when it is not).
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.text).unwrap_or(Value::Null)
    }

    /// A header's value ("" when absent).
    pub fn header(&self, name: &str) -> &str {
        self.headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }

    /// Asserts the documented error shape with `status` and `code`; returns the body.
    pub fn assert_error(&self, status: u16, code: &str) -> Value {
        let body = self.json();
        assert_error(self.status, &body, status, code);
        body
    }
}

/// Asserts an answer has the documented error shape `{"error", "message", "detail"}`
/// with `want_status` and `want_code`.
pub fn assert_error(status: u16, body: &Value, want_status: u16, want_code: &str) {
    assert_eq!(status, want_status, "{body}");
    assert_eq!(body["error"], want_code, "{body}");
    // Every code is one of the documented enumeration, with its one status.
    let code = armcal::api::ErrorCode::ALL
        .into_iter()
        .find(|c| c.as_str() == want_code)
        .unwrap_or_else(|| panic!("{want_code} is not an ErrorCode"));
    assert_eq!(code.status().as_u16(), want_status, "{want_code}");
    assert!(
        body["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{body}"
    );
    assert!(body["detail"].is_object(), "{body}");
}

/// Reads the raw event stream until an event named `name` is complete; returns its
/// `data` (axum writes each event as `event: NAME\ndata: JSON\n\n`).
pub async fn read_event(s: &mut tokio::net::TcpStream, name: &str) -> String {
    let marker = format!("event: {name}\n");
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let text = String::from_utf8_lossy(&buf);
        if let Some(i) = text.find(&marker) {
            let rest = &text[i + marker.len()..];
            if let Some(end) = rest.find("\n\n") {
                let data: Vec<&str> = rest[..end]
                    .lines()
                    .filter_map(|l| l.strip_prefix("data:"))
                    .map(|l| l.strip_prefix(' ').unwrap_or(l))
                    .collect();
                return data.join("\n");
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        let n = tokio::time::timeout(left, s.read(&mut chunk))
            .await
            .unwrap_or_else(|_| panic!("timed out waiting for a {name} event"))
            .expect("read");
        assert!(n > 0, "event stream closed");
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// A validator of `schema` whose `$ref`s resolve in the served document's components.
fn document_validator(doc: &Value, schema: &Value) -> jsonschema::Validator {
    let mut root = schema.clone();
    root["components"] = doc["components"].clone();
    jsonschema::validator_for(&root).expect("the document's schema compiles")
}

/// Checks a streamed event against the served document as an SSE client (and
/// schemathesis) reads it: `{"event", "data"}` against the `text/event-stream` schema
/// of `GET /events`, then the data, parsed, against the `contentSchema` of the branch
/// for its name. Errors name what does not match.
pub fn check_event(doc: &Value, event: &str, data: &str) -> Result<(), String> {
    let stream = &doc["paths"]["/api/v1/events"]["get"]["responses"]["200"]["content"]["text/event-stream"]
        ["schema"];
    let object = serde_json::json!({"event": event, "data": data});
    document_validator(doc, stream)
        .validate(&object)
        .map_err(|e| format!("event object: {e}"))?;
    let name = stream["$ref"]
        .as_str()
        .and_then(|r| r.rsplit('/').next())
        .expect("the stream schema is a component");
    let branches = doc["components"]["schemas"][name]["allOf"][1]["oneOf"]
        .as_array()
        .expect("one branch per event name");
    let mine: Vec<&Value> = branches
        .iter()
        .filter(|b| b["properties"]["event"]["enum"] == serde_json::json!([event]))
        .collect();
    let [branch] = mine[..] else {
        return Err(format!("{} branches for event {event}", mine.len()));
    };
    let content = &branch["properties"]["data"]["contentSchema"];
    let parsed: Value = serde_json::from_str(data).map_err(|e| format!("data: {e}"))?;
    document_validator(doc, content)
        .validate(&parsed)
        .map_err(|e| format!("data of a {event} event: {e}"))
}

/// Opens `GET /events` on a raw socket and returns it once the headers are in.
pub async fn open_events(addr: std::net::SocketAddr) -> tokio::net::TcpStream {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    s.write_all(b"GET /api/v1/events HTTP/1.1\r\nHost: test\r\nAccept: text/event-stream\r\n\r\n")
        .await
        .expect("write");
    s
}

pub async fn read_until(s: &mut tokio::net::TcpStream, needle: &str) -> String {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(60);
    while !String::from_utf8_lossy(&buf).contains(needle) {
        let left = deadline.saturating_duration_since(Instant::now());
        let n = tokio::time::timeout(left, s.read(&mut chunk))
            .await
            .expect("timed out reading events")
            .expect("read");
        assert!(n > 0, "event stream closed");
        buf.extend_from_slice(&chunk[..n]);
    }
    String::from_utf8_lossy(&buf).into_owned()
}

impl Server {
    /// Adds an API token with `role` straight to the store; returns its secret.
    pub async fn add_token(&self, name: &str, role: armcal::store::Role) -> String {
        self.service
            .store()
            .add_token(name, role)
            .await
            .expect("add a token")
            .1
    }

    /// Creates a session from `body` and starts it; returns its id.
    pub async fn start_session(&self, body: Value) -> i64 {
        let (s, created) = self.post("/sessions", body).await;
        assert_eq!(s, 201, "{created}");
        let id = created["id"].as_i64().expect("session id");
        let (s, v) = self
            .post(&format!("/sessions/{id}/start"), serde_json::json!({}))
            .await;
        assert_eq!(s, 200, "{v}");
        id
    }

    /// Creates and runs a session to completion; returns its id.
    pub async fn run_session(&self, placements: usize, poses: usize, test_poses: usize) -> i64 {
        let id = self
            .start_session(serde_json::json!({"placements": placements, "poses_per_placement": poses, "test_poses": test_poses}))
            .await;
        let done = self
            .wait_session(id, |v| v["state"] != "running", "the session to end")
            .await;
        assert_eq!(done["state"], "done", "{done}");
        id
    }

    /// Solves a session with a method and waits; returns the calibration id.
    pub async fn solve(&self, session: i64, method: &str) -> i64 {
        let (s, solve) = self
            .post(
                "/solves",
                serde_json::json!({"session_id": session, "method": method}),
            )
            .await;
        assert_eq!(s, 202, "{solve}");
        let id = solve["id"].as_i64().expect("solve id");
        let deadline = Instant::now() + Duration::from_secs(240);
        loop {
            let (s, v) = self.get(&format!("/solves/{id}")).await;
            assert_eq!(s, 200, "{v}");
            if v["status"] == "failed" {
                panic!("solve failed: {v}");
            }
            if v["status"] == "done" && !v["calibration_id"].is_null() {
                return v["calibration_id"].as_i64().expect("calibration id");
            }
            assert!(Instant::now() < deadline, "solve timed out: {v}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

/// SHA-256 of bytes, lower-case hex (as the store records it).
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

/// Every file under `dir`, recursively (none when `dir` does not exist).
pub fn files_under(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Checks the captures of `sessions` in the store of data directory `data`: keys are
/// unique per session; every image file exists, hashes to its stored SHA-256 and
/// decodes; the image files on disk are exactly the referenced ones (no orphans) and
/// `tmp/` is empty. Returns the captures per session.
pub async fn assert_captures_intact(
    store: &armcal::store::Store,
    data: &Path,
    sessions: &[i64],
) -> Vec<Vec<armcal::store::CaptureRecord>> {
    let mut referenced = std::collections::BTreeSet::new();
    let mut all = Vec::new();
    for &id in sessions {
        let caps = store
            .list_captures(armcal::store::SessionId(id))
            .await
            .expect("captures");
        let keys: std::collections::HashSet<&str> = caps.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys.len(), caps.len(), "session {id}: duplicated keys");
        for c in &caps {
            let path = data.join(&c.image_path);
            let bytes = std::fs::read(&path)
                .unwrap_or_else(|e| panic!("capture {} image {}: {e}", c.key, path.display()));
            assert_eq!(
                sha256_hex(&bytes),
                c.image_sha256,
                "capture {} image hash",
                c.key
            );
            image::load_from_memory(&bytes).expect("the stored image decodes");
            referenced.insert(path);
        }
        all.push(caps);
    }
    let on_disk: std::collections::BTreeSet<_> =
        files_under(&data.join("images")).into_iter().collect();
    assert_eq!(
        on_disk, referenced,
        "image files without rows, or rows without files"
    );
    let temps = files_under(&data.join("tmp"));
    assert!(temps.is_empty(), "temp files left: {temps:?}");
    all
}

/// How long a test waits for a state it expects before it fails: far above what a
/// loaded CI machine needs, so only a real fault runs into it.
pub const PATIENCE: Duration = Duration::from_secs(10);

/// Polls `f` every few milliseconds until it holds (true) or `within` has passed
/// (then one last try).
pub fn eventually(within: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    f()
}
