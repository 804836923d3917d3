//! Crash safety of the daemon: `armcal serve` on the simulated cell is killed with
//! SIGKILL at random moments while capture sessions run, at least 20 times, and
//! restarted each time. Afterwards every session completes, no capture is duplicated,
//! every stored capture's image file exists and hashes to the stored SHA-256, no image
//! file is left without its row, and no temp file remains.
//!
//! The kill moments are drawn from a seeded generator (the seed is printed), so they
//! land at every phase of a capture: planning, moving, rendering, encoding, writing the
//! image, committing the row.

use crate::common::assert_captures_intact;
use crate::common::cli::Daemon;
use armcal::store::{SessionId, SessionState, Store};
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const KILLS: usize = 20;

/// `armcal serve` on the simulated cell of `config`, without auth.
fn start(config: &Path) -> Daemon {
    let config = config.to_str().expect("a UTF-8 path");
    Daemon::start(&["--no-auth", "--listen", "127.0.0.1:0", "--config", config])
}

fn call(method: &str, url: &str, body: Option<Value>) -> (u16, Value) {
    let client = reqwest::blocking::Client::new();
    let m = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
    let mut r = client.request(m, url).timeout(Duration::from_secs(30));
    if let Some(b) = body {
        r = r.json(&b);
    }
    match r.send() {
        Ok(resp) => {
            let s = resp.status().as_u16();
            (s, resp.json().unwrap_or(Value::Null))
        }
        Err(e) => (0, Value::String(e.to_string())),
    }
}

fn new_session(base: &str) -> i64 {
    let (s, v) = call(
        "POST",
        &format!("{base}/sessions"),
        Some(json!({"placements": 2, "poses_per_placement": 6, "test_poses": 2})),
    );
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_i64().expect("id");
    let (s, v) = call(
        "POST",
        &format!("{base}/sessions/{id}/start"),
        Some(json!({})),
    );
    assert_eq!(s, 200, "{v}");
    id
}

fn state(base: &str, id: i64) -> Value {
    let (s, v) = call("GET", &format!("{base}/sessions/{id}"), None);
    assert_eq!(s, 200, "{v}");
    v
}

/// A config for the simulated cell in `dir` (data in `dir/data`); returns (data, config).
fn sim_config(dir: &Path, seed: u64, time_scale: f64) -> (PathBuf, PathBuf) {
    let data = dir.join("data");
    let config = dir.join("armcal.toml");
    std::fs::write(
        &config,
        format!(
            "[sim]\nseed = {seed}\ntime_scale = {time_scale}\nplacements = 2\n\n[data]\ndir = \"{}\"\n",
            data.display().to_string().replace('\\', "\\\\")
        ),
    )
    .expect("config");
    (data, config)
}

/// The kill-moment generator: `ARMCAL_CRASH_SEED` or `default` (printed, to replay).
fn kill_rng(what: &str, default: u64) -> rand_chacha::ChaCha8Rng {
    let seed: u64 = std::env::var("ARMCAL_CRASH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default);
    eprintln!("{what}: kill moments from seed {seed} (ARMCAL_CRASH_SEED)");
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

#[test]
fn kill_9_during_capture_loses_and_duplicates_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, config) = sim_config(dir.path(), 3, 0.02);
    let mut rng = kill_rng("crash test", 20261213);

    let mut daemon = start(&config);
    let mut sessions = vec![new_session(&daemon.api())];
    let mut kills = 0;
    let mut captured_at_kill = Vec::new();
    while kills < KILLS {
        // Let it work for a random moment, then pull the plug.
        std::thread::sleep(Duration::from_millis(rng.random_range(150..1500)));
        let last = *sessions.last().expect("a session");
        let v = state(&daemon.api(), last);
        captured_at_kill.push(v["progress"]["captured"].as_u64().unwrap_or(0));
        daemon.kill9();
        kills += 1;
        daemon = start(&config);
        // A finished session gets a successor so every kill lands during capture.
        let v = state(&daemon.api(), last);
        if v["state"] == "done" {
            sessions.push(new_session(&daemon.api()));
        } else {
            assert_eq!(v["state"], "running", "after kill {kills}: {v}");
        }
    }
    // Let every session finish.
    let deadline = Instant::now() + Duration::from_secs(600);
    for &id in &sessions {
        loop {
            let v = state(&daemon.api(), id);
            if v["state"] == "done" {
                break;
            }
            assert_eq!(v["state"], "running", "session {id}: {v}");
            assert!(
                Instant::now() < deadline,
                "session {id} did not finish: {v}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    daemon.kill9();
    eprintln!(
        "crash test: {kills} kills over {} sessions; captures stored at the kills: {captured_at_kill:?}",
        sessions.len()
    );

    // The store, opened directly: nothing lost, nothing duplicated, nothing orphaned.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let store = Store::open(&data).await.expect("open the store");
        for &id in &sessions {
            let s = store.get_session(SessionId(id)).await.expect("session");
            assert_eq!(s.state, SessionState::Done, "session {id}");
        }
        // Every daemon start-up removes what a kill left half-done (Store::recover).
        for (caps, id) in assert_captures_intact(&store, &data, &sessions)
            .await
            .iter()
            .zip(&sessions)
        {
            // 2 placements x (6 + 2) poses; a pose may be skipped (recorded), never doubled.
            assert!(
                caps.len() <= 16 && caps.len() >= 12,
                "session {id}: {} captures",
                caps.len()
            );
        }
        store.close().await;
    });
}

/// Waits until the daemon has no queued or running solve (solve ids are 1, 2, ...).
fn wait_solves_settled(base: &str) {
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let mut busy = Vec::new();
        for id in 1.. {
            let (s, v) = call("GET", &format!("{base}/solves/{id}"), None);
            if s == 404 {
                break;
            }
            assert_eq!(s, 200, "{v}");
            if v["status"] == "queued" || v["status"] == "running" {
                busy.push(id);
            }
        }
        if busy.is_empty() {
            return;
        }
        assert!(Instant::now() < deadline, "solves {busy:?} did not settle");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn kill_9_during_solves_leaves_no_half_written_calibration() {
    use armcal::store::SolveStatus;
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, config) = sim_config(dir.path(), 5, 0.01);
    let mut rng = kill_rng("solve crash test", 20261214);
    let mut daemon = start(&config);
    let session = new_session(&daemon.api());
    let deadline = Instant::now() + Duration::from_secs(600);
    while state(&daemon.api(), session)["state"] != "done" {
        assert!(Instant::now() < deadline, "the session did not finish");
        std::thread::sleep(Duration::from_millis(200));
    }
    for kill in 0..KILLS {
        let method = if kill % 2 == 0 { "ba" } else { "paper-full" };
        let (s, v) = call(
            "POST",
            &format!("{}/solves", daemon.api()),
            Some(json!({"session_id": session, "method": method})),
        );
        assert_eq!(s, 202, "{v}");
        std::thread::sleep(Duration::from_millis(rng.random_range(0..400)));
        daemon.kill9();
        daemon = start(&config);
    }
    wait_solves_settled(&daemon.api());
    daemon.kill9();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let (solves, calibrations) = rt.block_on(async {
        let store = Store::open(&data).await.expect("open the store");
        let s = store.list_solves(SessionId(session)).await.expect("solves");
        let c = store.list_calibrations(None).await.expect("calibrations");
        store.close().await;
        (s, c)
    });
    let done: Vec<_> = solves
        .iter()
        .filter(|s| s.status == SolveStatus::Done)
        .collect();
    let interrupted = solves
        .iter()
        .filter(|s| s.status == SolveStatus::Failed)
        .inspect(|s| {
            let e = s.error.as_deref().unwrap_or_default();
            assert!(
                e.contains("interrupted"),
                "solve {} failed otherwise: {e}",
                s.id
            );
        })
        .count();
    eprintln!(
        "solve crash test: {KILLS} kills, {} solves: {} done, {interrupted} interrupted and re-run, {} calibrations",
        solves.len(),
        done.len(),
        calibrations.len()
    );
    // Every kill's solve ends done (directly or through its re-run).
    assert_eq!(done.len(), KILLS, "{solves:?}");
    // Exactly one calibration per done solve, none for any other.
    assert_eq!(calibrations.len(), done.len());
    for s in &done {
        let n = calibrations
            .iter()
            .filter(|c| c.solve == Some(s.id))
            .count();
        assert_eq!(n, 1, "solve {} has {n} calibrations", s.id);
        assert!(s.result.is_some(), "solve {} has no result", s.id);
    }
}
