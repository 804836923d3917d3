//! Load on loopback: `armcal serve` (this build's binary) on the simulated cell with a
//! temp data directory and bearer auth, a capture session running the whole time (a
//! new one is started whenever one ends), `--sse` clients on `/api/v1/events`
//! counting the events they receive, and an open-loop schedule of `--rate` mixed reads
//! per second for `--seconds`. Issue target: 200 reads/s for 60 s with zero errors and
//! p99 latency under 20 ms, with 50 event-stream clients.
//!
//! Open loop: request `i` is due at `start + i / rate` whether or not earlier ones
//! have been answered, and its latency is measured from that due time to the last
//! byte of the body, so a stall of the server (or of this client) shows up in the
//! latency of every request that was due during it instead of being hidden by a
//! client that waits (coordinated omission).
//!
//! `cargo bench --bench load [-- --seconds N --rate R --sse N]` runs the release
//! binary and prints requests sent, errors by kind, latency percentiles per route and
//! overall, the event-stream clients still connected and their events, and the
//! captures made during the run. Without `--bench` (under `cargo test --all-targets`)
//! it is a 3-second smoke run at 40 reads/s with 5 event clients, asserting no errors.

use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use tokio::time::Instant;

/// Issue targets.
const TARGET_P99_MS: f64 = 20.0;

/// The read routes of the mix, in the round-robin order of the schedule.
const ROUTES: [&str; 8] = [
    "health",
    "cell",
    "sessions",
    "session",
    "captures",
    "thumbnail",
    "calibrations",
    "metrics",
];

/// Run parameters.
struct Opts {
    seconds: f64,
    rate: f64,
    sse: usize,
    full: bool,
}

fn parse_args() -> Result<Opts, String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let full = args.iter().any(|a| a == "--bench");
    let mut o = if full {
        Opts {
            seconds: 60.0,
            rate: 200.0,
            sse: 50,
            full,
        }
    } else {
        Opts {
            seconds: 3.0,
            rate: 40.0,
            sse: 5,
            full,
        }
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |name: &str| -> Result<f64, String> {
            let v = it.next().ok_or_else(|| format!("{name} needs a value"))?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| format!("{name} {v}: expected a positive number"))
        };
        match a.as_str() {
            "--seconds" => o.seconds = value("--seconds")?,
            "--rate" => o.rate = value("--rate")?,
            "--sse" => o.sse = value("--sse")? as usize,
            _ => {} // `--bench` and whatever else cargo passes
        }
    }
    Ok(o)
}

/// The daemon process; killed when dropped.
struct Daemon {
    child: Child,
    base: String,
    token: String,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `armcal serve` with auth on a random port; reads the admin token it prints
/// on first start and the address it listens on.
fn start_daemon(data: &Path) -> Result<Daemon, String> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(["serve", "--listen", "127.0.0.1:0", "--data"])
        .arg(data)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| format!("starting armcal serve: {e}"))?;
    let stdout = child.stdout.take().ok_or("no stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    let mut token = None;
    let base = loop {
        let line = match lines.next() {
            Some(Ok(l)) => l,
            Some(Err(e)) => return Err(format!("reading armcal's stdout: {e}")),
            None => return Err("armcal serve exited before listening".into()),
        };
        if line.contains("admin token") {
            token = line.rsplit(": ").next().map(|t| t.trim().to_string());
        }
        if let Some(rest) = line.split("on http://").nth(1) {
            let addr = rest.split('/').next().unwrap_or_default();
            break format!("http://{addr}");
        }
    };
    // Keep draining stdout so the daemon never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines.by_ref() {});
    let token = token.ok_or("armcal serve printed no admin token")?;
    Ok(Daemon { child, base, token })
}

/// One HTTP call with the token; the body as JSON (or null).
async fn call(
    http: &reqwest::Client,
    d: &(String, String),
    method: reqwest::Method,
    path: &str,
    body: Option<Value>,
) -> Result<(u16, Value), String> {
    let mut r = http
        .request(method, format!("{}{path}", d.0))
        .bearer_auth(&d.1);
    if let Some(b) = body {
        r = r.json(&b);
    }
    let resp = r.send().await.map_err(|e| format!("{path}: {e}"))?;
    let status = resp.status().as_u16();
    Ok((status, resp.json().await.unwrap_or(Value::Null)))
}

/// What the keeper tracks: the running session and the captures to thumbnail.
#[derive(Default)]
struct Shared {
    session: AtomicI64,
    capture_ids: RwLock<Vec<i64>>,
    sessions_started: AtomicUsize,
}

/// Creates and starts a capture session; returns its id.
async fn new_session(http: &reqwest::Client, d: &(String, String)) -> Result<i64, String> {
    let body = serde_json::json!({"name": "load", "placements": 3, "poses_per_placement": 40, "test_poses": 2});
    let (s, v) = call(
        http,
        d,
        reqwest::Method::POST,
        "/api/v1/sessions",
        Some(body),
    )
    .await?;
    let id = v["id"]
        .as_i64()
        .filter(|_| s == 201)
        .ok_or_else(|| format!("creating a session: {s} {v}"))?;
    let (s, v) = call(
        http,
        d,
        reqwest::Method::POST,
        &format!("/api/v1/sessions/{id}/start"),
        Some(serde_json::json!({})),
    )
    .await?;
    if s != 200 {
        return Err(format!("starting session {id}: {s} {v}"));
    }
    Ok(id)
}

/// Keeps a session capturing (a new one when the current one ends) and the list of
/// capture ids fresh, every 500 ms until `stop`.
async fn keeper(
    http: reqwest::Client,
    d: (String, String),
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
) -> Result<(), String> {
    while !stop.load(Ordering::Relaxed) {
        let id = shared.session.load(Ordering::Relaxed);
        let (_, v) = call(
            &http,
            &d,
            reqwest::Method::GET,
            &format!("/api/v1/sessions/{id}"),
            None,
        )
        .await?;
        if v["state"] != "running" {
            if v["state"] != "done" {
                eprintln!("load: session {id} ended {}: {v}", v["state"]);
            }
            let id = new_session(&http, &d).await?;
            shared.session.store(id, Ordering::Relaxed);
            shared.sessions_started.fetch_add(1, Ordering::Relaxed);
        }
        let (_, caps) = call(
            &http,
            &d,
            reqwest::Method::GET,
            &format!("/api/v1/sessions/{id}/captures"),
            None,
        )
        .await?;
        let ids: Vec<i64> = caps
            .as_array()
            .map(|a| a.iter().filter_map(|c| c["id"].as_i64()).collect())
            .unwrap_or_default();
        if !ids.is_empty() {
            *shared
                .capture_ids
                .write()
                .map_err(|_| "capture id lock poisoned")? = ids;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    Ok(())
}

/// Captures stored in all sessions.
async fn total_captures(http: &reqwest::Client, d: &(String, String)) -> Result<usize, String> {
    let (_, sessions) = call(http, d, reqwest::Method::GET, "/api/v1/sessions", None).await?;
    let mut n = 0;
    for s in sessions.as_array().into_iter().flatten() {
        let id = s["id"]
            .as_i64()
            .ok_or_else(|| format!("session without id: {s}"))?;
        let (_, caps) = call(
            http,
            d,
            reqwest::Method::GET,
            &format!("/api/v1/sessions/{id}/captures"),
            None,
        )
        .await?;
        n += caps.as_array().map_or(0, Vec::len);
    }
    Ok(n)
}

/// One event-stream client's counters.
#[derive(Default)]
struct SseClient {
    connected: AtomicBool,
    events: AtomicU64,
    ended: Mutex<Option<String>>,
}

/// Reads `/api/v1/events` until `stop`, counting `event:` lines.
async fn sse_client(
    http: reqwest::Client,
    d: (String, String),
    me: Arc<SseClient>,
    stop: Arc<AtomicBool>,
) {
    let why = async {
        let mut resp = http
            .get(format!("{}/api/v1/events", d.0))
            .bearer_auth(&d.1)
            .header("accept", "text/event-stream")
            .send()
            .await
            .map_err(|e| format!("connect: {e}"))?;
        if resp.status() != 200 {
            return Err(format!("status {}", resp.status()));
        }
        me.connected.store(true, Ordering::Relaxed);
        let mut line = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            let chunk = tokio::time::timeout(Duration::from_millis(250), resp.chunk()).await;
            let Ok(chunk) = chunk else { continue };
            let Some(bytes) = chunk.map_err(|e| format!("read: {e}"))? else {
                return Err("stream ended".into());
            };
            for &b in bytes.iter() {
                if b == b'\n' {
                    if line.starts_with(b"event:") {
                        me.events.fetch_add(1, Ordering::Relaxed);
                    }
                    line.clear();
                } else {
                    line.push(b);
                }
            }
        }
        Ok::<(), String>(())
    }
    .await;
    if let Err(e) = why {
        me.connected.store(false, Ordering::Relaxed);
        if let Ok(mut g) = me.ended.lock() {
            *g = Some(e);
        }
    }
}

/// One scheduled read's outcome.
struct Sample {
    route: usize,
    latency_ms: f64,
    error: Option<String>,
}

/// The path of read `i` (route `i % 8`).
fn path_of(i: u64, shared: &Shared) -> (usize, String) {
    let route = (i % ROUTES.len() as u64) as usize;
    let session = shared.session.load(Ordering::Relaxed);
    let path = match ROUTES[route] {
        "health" => "/api/v1/health".to_string(),
        "cell" => "/api/v1/cell".to_string(),
        "sessions" => "/api/v1/sessions".to_string(),
        "session" => format!("/api/v1/sessions/{session}"),
        "captures" => format!("/api/v1/sessions/{session}/captures"),
        "thumbnail" => {
            let ids = shared
                .capture_ids
                .read()
                .map(|g| g.clone())
                .unwrap_or_default();
            let n = i / ROUTES.len() as u64;
            let id = ids
                .get((n % ids.len().max(1) as u64) as usize)
                .copied()
                .unwrap_or(1);
            format!("/api/v1/captures/{id}/thumbnail")
        }
        "calibrations" => "/api/v1/calibrations".to_string(),
        _ => "/metrics".to_string(),
    };
    (route, path)
}

async fn one_read(
    http: reqwest::Client,
    d: Arc<(String, String)>,
    route: usize,
    path: String,
    due: Instant,
) -> Sample {
    let res = async {
        let resp = http
            .get(format!("{}{path}", d.0))
            .bearer_auth(&d.1)
            .send()
            .await
            .map_err(|e| {
                if e.is_timeout() {
                    "timeout".to_string()
                } else if e.is_connect() {
                    "connect".to_string()
                } else {
                    format!("send: {e}")
                }
            })?;
        let status = resp.status().as_u16();
        let body = resp.bytes().await.map_err(|e| {
            if e.is_timeout() {
                "timeout".to_string()
            } else {
                "body".to_string()
            }
        })?;
        if status != 200 || body.is_empty() {
            return Err(format!("status {status}"));
        }
        Ok::<(), String>(())
    }
    .await;
    Sample {
        route,
        latency_ms: due.elapsed().as_secs_f64() * 1e3,
        error: res.err(),
    }
}

/// (p50, p90, p99, max) of latencies, ms.
fn percentiles(v: &mut [f64]) -> Option<(f64, f64, f64, f64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Some((q(0.50), q(0.90), q(0.99), v[v.len() - 1]))
}

/// The run's figures.
struct Report {
    sent: usize,
    errors: BTreeMap<String, usize>,
    overall_p99: f64,
    sse_connected: usize,
}

async fn run(o: &Opts, daemon: &Daemon) -> Result<Report, String> {
    let d = Arc::new((daemon.base.clone(), daemon.token.clone()));
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()
        .map_err(|e| e.to_string())?;
    let (s, _) = call(&http, &d, reqwest::Method::GET, "/api/v1/health", None).await?;
    if s != 200 {
        return Err(format!("health: {s}"));
    }

    // A capture session running, with a first capture to thumbnail.
    let shared = Arc::new(Shared::default());
    let first = new_session(&http, &d).await?;
    shared.session.store(first, Ordering::Relaxed);
    shared.sessions_started.store(1, Ordering::Relaxed);
    let waited = Instant::now();
    loop {
        let (_, caps) = call(
            &http,
            &d,
            reqwest::Method::GET,
            &format!("/api/v1/sessions/{first}/captures"),
            None,
        )
        .await?;
        if caps.as_array().is_some_and(|a| !a.is_empty()) {
            break;
        }
        if waited.elapsed() > Duration::from_secs(120) {
            return Err("no capture within 120 s".into());
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let captures_before = total_captures(&http, &d).await?;
    let stop_keeper = Arc::new(AtomicBool::new(false));
    let keeper_task = tokio::spawn(keeper(
        http.clone(),
        (*d).clone(),
        shared.clone(),
        stop_keeper.clone(),
    ));

    // Event-stream clients, each on its own connection (no overall timeout).
    let sse_http = reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(5))
        .build()
        .map_err(|e| e.to_string())?;
    let stop_sse = Arc::new(AtomicBool::new(false));
    let clients: Vec<Arc<SseClient>> = (0..o.sse).map(|_| Arc::default()).collect();
    let sse_tasks: Vec<_> = clients
        .iter()
        .map(|c| {
            tokio::spawn(sse_client(
                sse_http.clone(),
                (*d).clone(),
                c.clone(),
                stop_sse.clone(),
            ))
        })
        .collect();
    let deadline = Instant::now() + Duration::from_secs(10);
    while clients.iter().any(|c| !c.connected.load(Ordering::Relaxed)) && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // The open-loop schedule.
    let n = (o.seconds * o.rate).round() as u64;
    let period = Duration::from_secs_f64(1.0 / o.rate);
    let start = Instant::now() + Duration::from_millis(100);
    let mut tasks = Vec::with_capacity(n as usize);
    let mut max_dispatch_lag = Duration::ZERO;
    for i in 0..n {
        let due = start + period.mul_f64(i as f64);
        tokio::time::sleep_until(due).await;
        max_dispatch_lag = max_dispatch_lag.max(due.elapsed());
        let (route, path) = path_of(i, &shared);
        tasks.push(tokio::spawn(one_read(
            http.clone(),
            d.clone(),
            route,
            path,
            due,
        )));
    }
    let mut samples = Vec::with_capacity(tasks.len());
    for t in tasks {
        samples.push(t.await.map_err(|e| format!("read task: {e}"))?);
    }
    let elapsed = start.elapsed().as_secs_f64();
    // Let the last events arrive, then look at the clients before stopping them.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let sse_connected = clients
        .iter()
        .filter(|c| c.connected.load(Ordering::Relaxed))
        .count();
    let events: Vec<u64> = clients
        .iter()
        .map(|c| c.events.load(Ordering::Relaxed))
        .collect();
    stop_keeper.store(true, Ordering::Relaxed);
    stop_sse.store(true, Ordering::Relaxed);
    keeper_task
        .await
        .map_err(|e| format!("keeper task: {e}"))??;
    for t in sse_tasks {
        let _ = t.await;
    }
    let captures_after = total_captures(&http, &d).await?;
    let (health, _) = call(&http, &d, reqwest::Method::GET, "/api/v1/health", None).await?;

    // Figures.
    let mut errors = BTreeMap::new();
    let mut per_route: Vec<Vec<f64>> = vec![Vec::new(); ROUTES.len()];
    let mut route_errors = [0usize; ROUTES.len()];
    let mut all = Vec::with_capacity(samples.len());
    for s in &samples {
        per_route[s.route].push(s.latency_ms);
        all.push(s.latency_ms);
        if let Some(e) = &s.error {
            *errors
                .entry(format!("{} {e}", ROUTES[s.route]))
                .or_insert(0) += 1;
            route_errors[s.route] += 1;
        }
    }
    for c in &clients {
        if let Ok(g) = c.ended.lock()
            && let Some(e) = g.as_ref()
        {
            *errors.entry(format!("events {e}")).or_insert(0) += 1;
        }
    }
    println!(
        "load: {} reads scheduled at {} /s over {elapsed:.1} s (open loop; latency from the due time to the last body byte), max dispatch lag {:.1} ms",
        samples.len(),
        o.rate,
        max_dispatch_lag.as_secs_f64() * 1e3
    );
    println!(
        "{:<13} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8}",
        "route", "n", "errors", "p50 ms", "p90 ms", "p99 ms", "max ms"
    );
    let row = |name: &str, v: &mut [f64], errs: usize| {
        let n = v.len();
        match percentiles(v) {
            Some((p50, p90, p99, max)) => {
                println!("{name:<13} {n:>6} {errs:>6} {p50:>8.2} {p90:>8.2} {p99:>8.2} {max:>8.2}");
                p99
            }
            None => 0.0,
        }
    };
    for (r, v) in per_route.iter_mut().enumerate() {
        row(ROUTES[r], v, route_errors[r]);
    }
    let total_errors: usize = route_errors.iter().sum();
    let overall_p99 = row("overall", &mut all, total_errors);
    if errors.is_empty() {
        println!("errors: none");
    } else {
        for (k, v) in &errors {
            println!("errors: {v} x {k}");
        }
    }
    println!(
        "event streams: {sse_connected}/{} clients connected at the end; events received per client min {} max {}, total {}",
        o.sse,
        events.iter().min().copied().unwrap_or(0),
        events.iter().max().copied().unwrap_or(0),
        events.iter().sum::<u64>()
    );
    println!(
        "capture: {} captures stored during the run ({} session(s) used), health after: {health}",
        captures_after.saturating_sub(captures_before),
        shared.sessions_started.load(Ordering::Relaxed)
    );
    if health != 200 {
        return Err(format!("health after the run: {health}"));
    }
    Ok(Report {
        sent: samples.len(),
        errors,
        overall_p99,
        sse_connected,
    })
}

fn main() {
    let o = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("load: {e}");
            std::process::exit(2);
        }
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let daemon = start_daemon(&dir.path().join("data")).expect("armcal serve");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let report = rt.block_on(run(&o, &daemon)).expect("load run");
    drop(daemon);
    let errors: usize = report.errors.values().sum();
    let pass_errors = errors == 0 && report.sse_connected == o.sse;
    let pass_p99 = report.overall_p99 < TARGET_P99_MS;
    println!(
        "targets: zero errors with {} event clients connected: {}; overall p99 {:.2} ms < {TARGET_P99_MS} ms: {} ({} reads)",
        o.sse,
        if pass_errors { "PASS" } else { "FAIL" },
        report.overall_p99,
        if pass_p99 { "PASS" } else { "FAIL" },
        report.sent
    );
    if !o.full {
        // The smoke run checks that the harness works and nothing fails; latency in
        // a debug build on a shared machine is not a target.
        assert!(pass_errors, "errors in the smoke run: {:?}", report.errors);
    }
}
