//! The daemon's log on stderr: JSON lines with `--log-format json` (every line an
//! object with `timestamp`, `level`, `target` and `fields.message`; the events of a
//! request inside its `request` span with method, path and status), human lines by
//! default, levels from `RUST_LOG` (its default keeps per-request events out), and an
//! invalid `RUST_LOG` refused with a hint. Stdout keeps the address line either way.
//! A session's captures are logged inside `session{session_id}` and
//! `capture{key, placement, index}`, which are root spans, not the starting request's.

use crate::common::cli::{Daemon, text};
use serde_json::Value;
use std::process::Command;
use std::time::Duration;

/// `armcal serve` on the sped-up simulated cell, without auth, in a fresh data
/// directory; `args` and `env` are added.
fn start(dir: &std::path::Path, args: &[&str], env: &[(&str, &str)]) -> Daemon {
    let data = dir.join("data");
    let data = data.to_str().expect("a UTF-8 path");
    let mut all = vec!["--no-auth", "--listen", "127.0.0.1:0", "--data", data];
    all.extend_from_slice(args);
    Daemon::start_with_env(&all, env)
}

/// GET `path` and its status.
fn get(d: &Daemon, path: &str) -> u16 {
    reqwest::blocking::get(format!("{}{path}", d.url))
        .expect("GET")
        .status()
        .as_u16()
}

#[test]
fn json_log_lines_carry_the_request_span() {
    let dir = tempfile::tempdir().unwrap();
    let d = start(
        dir.path(),
        &["--log-format", "json"],
        &[("RUST_LOG", "armcal=debug")],
    );
    assert_eq!(get(&d, "/api/v1/cell?access_token=not-logged"), 200);
    assert_eq!(get(&d, "/api/v1/no-such-route"), 404);
    let http = reqwest::blocking::Client::new();
    let created: Value = http
        .post(format!("{}/sessions", d.api()))
        .json(&serde_json::json!({"placements": 1, "poses_per_placement": 2}))
        .send()
        .and_then(|r| r.json())
        .expect("create a session");
    let id = created["id"].as_i64().expect("a session id");
    let started = http
        .post(format!("{}/sessions/{id}/start", d.api()))
        .send()
        .expect("start the session");
    assert_eq!(started.status(), 200);
    let done = crate::common::eventually(Duration::from_secs(60), || {
        reqwest::blocking::get(format!("{}/sessions/{id}", d.api()))
            .and_then(|r| r.json::<Value>())
            .is_ok_and(|s| s["state"] == "done" || s["session"]["state"] == "done")
    });
    assert!(done, "the session did not finish");
    let (stdout, stderr) = d.terminate(Duration::from_secs(30));
    assert!(stdout.contains(" on http://"), "{stdout}");
    let lines: Vec<Value> = stderr
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    for l in &lines {
        for key in ["timestamp", "level", "target"] {
            assert!(l[key].is_string(), "no {key}: {l}");
        }
        assert!(l["fields"]["message"].is_string(), "no message: {l}");
    }
    let answered = |path: &str| {
        lines
            .iter()
            .find(|l| l["fields"]["message"] == "answered" && l["span"]["path"] == path)
            .unwrap_or_else(|| {
                panic!("no 'answered' event in a request span for {path}:\n{stderr}")
            })
    };
    let cell = answered("/api/v1/cell");
    assert_eq!(cell["level"], "DEBUG", "{cell}");
    assert_eq!(cell["span"]["name"], "request", "{cell}");
    assert_eq!(cell["span"]["method"], "GET", "{cell}");
    assert_eq!(cell["span"]["status"], 200, "{cell}");
    assert_eq!(cell["fields"]["status"], 200, "{cell}");
    assert!(cell["span"]["request_id"].is_u64(), "{cell}");
    assert!(cell["spans"].is_array(), "{cell}");
    assert_eq!(answered("/api/v1/no-such-route")["span"]["status"], 404);
    let stored = lines
        .iter()
        .find(|l| l["fields"]["message"] == "capture stored")
        .unwrap_or_else(|| panic!("no 'capture stored' event:\n{stderr}"));
    let spans = stored["spans"].as_array().expect("spans");
    let names: Vec<&str> = spans.iter().filter_map(|s| s["name"].as_str()).collect();
    assert_eq!(names, ["session", "capture"], "{stored}");
    assert_eq!(spans[0]["session_id"], id, "{stored}");
    assert!(
        spans[1]["key"]
            .as_str()
            .is_some_and(|k| k.starts_with("p0-")),
        "{stored}"
    );
    assert!(
        !stderr.contains("not-logged"),
        "the query (which may hold a token) is logged:\n{stderr}"
    );
}

#[test]
fn human_log_lines_by_default_and_levels_from_rust_log() {
    let dir = tempfile::tempdir().unwrap();
    let d = start(dir.path(), &[], &[("RUST_LOG", "armcal=debug")]);
    assert_eq!(get(&d, "/api/v1/cell"), 200);
    let (_, stderr) = d.terminate(Duration::from_secs(30));
    let line = stderr
        .lines()
        .find(|l| l.contains("answered"))
        .unwrap_or_else(|| panic!("no 'answered' line:\n{stderr}"));
    assert!(
        !line.trim_start().starts_with('{'),
        "JSON by default: {line}"
    );
    assert!(line.contains("DEBUG"), "{line}");
    assert!(line.contains("request{"), "{line}");
    assert!(line.contains("path=/api/v1/cell"), "{line}");
    assert!(!line.contains('\u{1b}'), "colours on a pipe: {line:?}");

    // The default level (info for armcal) leaves the per-request events out.
    let dir = tempfile::tempdir().unwrap();
    let d = start(dir.path(), &[], &[("RUST_LOG", "")]);
    assert_eq!(get(&d, "/api/v1/cell"), 200);
    let (_, stderr) = d.terminate(Duration::from_secs(30));
    assert!(!stderr.contains("answered"), "{stderr}");
}

#[test]
fn an_invalid_rust_log_is_refused_with_a_hint() {
    let out = Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env_remove("ARMCAL_CONFIG")
        .env("RUST_LOG", "armcal=loud")
        .output()
        .expect("run armcal");
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.starts_with("error: RUST_LOG 'armcal=loud'"), "{err}");
    assert!(err.contains("hint: set RUST_LOG"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(["serve", "--log-format", "xml"])
        .output()
        .expect("run armcal");
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("human"), "{}", text(&out.stderr));
}
