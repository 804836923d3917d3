//! Scheduled re-calibration over real HTTP on the simulated cell: the schedules' CRUD,
//! validation errors and roles; a schedule firing by cron (every second) that captures,
//! solves, compares with the active calibration and POSTs its result to a webhook that
//! fails once (proving the retry); a run that finds the arm busy is `skipped`.

use crate::common::*;
use armcal::jobs::webhook;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Polls the runs of a schedule until `pred` holds for the newest finished run.
async fn wait_run(srv: &Server, schedule: i64, pred: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(240);
    loop {
        let (s, runs) = srv.get(&format!("/schedules/{schedule}/runs")).await;
        assert_eq!(s, 200, "{runs}");
        if let Some(r) = runs
            .as_array()
            .unwrap()
            .iter()
            .find(|r| !r["verdict"].is_null() && pred(r))
        {
            return r.clone();
        }
        assert!(Instant::now() < deadline, "no such run: {runs}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schedules_crud_validation_and_roles() {
    let dir = tempfile::tempdir().unwrap();
    let mut srv = Server::start(&dir.path().join("data"), true).await;
    let store = srv.service.store().clone();
    let admin = srv.add_token("admin", armcal::store::Role::Admin).await;
    let viewer = srv.add_token("viewer", armcal::store::Role::Viewer).await;
    let nightly = json!({"name": "nightly", "cron": "0 2 * * *"});

    let (s, v) = srv.post("/schedules", nightly.clone()).await;
    assert_error(s, &v, 401, "unauthorized");
    srv.token = Some(viewer.clone());
    let (s, v) = srv.post("/schedules", nightly.clone()).await;
    assert_error(s, &v, 403, "forbidden");
    let (s, list) = srv.get("/schedules").await;
    assert_eq!((s, list.clone()), (200, json!([])));

    srv.token = Some(admin.clone());
    let (s, created) = srv.post("/schedules", nightly.clone()).await;
    assert_eq!(s, 201, "{created}");
    let id = created["id"].as_i64().unwrap();
    assert_eq!(created["name"], "nightly");
    assert_eq!(created["method"], "ba", "default method");
    assert_eq!(created["enabled"], true);
    assert_eq!(created["auto_activate"], false);
    assert_eq!(created["placements"], 3, "the cell has 3 placements");
    assert!(created["last_run"].is_null());
    let next = created["next_run_at_ms"].as_i64().unwrap();
    assert_eq!(next % 86_400_000, 2 * 3_600_000, "02:00 UTC: {created}");

    // Validation errors.
    let (s, v) = srv.post("/schedules", nightly.clone()).await;
    assert_error(s, &v, 409, "conflict");
    let (s, v) = srv
        .post("/schedules", json!({"name": "bad", "cron": "61 * * * *"}))
        .await;
    assert_error(s, &v, 422, "invalid_cron");
    assert_eq!(v["detail"]["expr"], "61 * * * *");
    assert!(
        v["detail"]["parser"]
            .as_str()
            .is_some_and(|p| !p.is_empty()),
        "{v}"
    );
    assert!(
        v["message"].as_str().unwrap().contains("0 2 * * *"),
        "an example: {v}"
    );
    for (body, code) in [
        (json!({"name": "bad", "cron": "soon"}), "invalid_cron"),
        (json!({"name": "bad", "cron": "* * * *"}), "invalid_cron"),
        (
            json!({"name": "bad", "cron": "0 2 * * *", "method": "magic"}),
            "invalid_request",
        ),
        (
            json!({"name": "bad", "cron": "0 2 * * *", "placements": 9}),
            "invalid_request",
        ),
        (
            json!({"name": "bad", "cron": "0 2 * * *", "poses_per_placement": 1}),
            "invalid_request",
        ),
        (json!({"name": " ", "cron": "0 2 * * *"}), "invalid_request"),
        (
            json!({"name": "bad", "cron": "0 2 * * *", "colour": "red"}),
            "invalid_body",
        ),
        (json!({"cron": "0 2 * * *"}), "invalid_body"),
    ] {
        let (s, v) = srv.post("/schedules", body.clone()).await;
        assert_error(s, &v, 422, code);
    }

    // Read, change, run now, delete.
    srv.token = Some(viewer.clone());
    let (s, list) = srv.get("/schedules").await;
    assert_eq!(s, 200);
    let list = list.as_array().unwrap();
    assert_eq!(list.len(), 1, "{list:?}");
    for k in ["id", "name", "cron", "method", "enabled", "last_run"] {
        assert!(list[0].get(k).is_some(), "{k} in {}", list[0]);
    }
    let (s, one) = srv.get(&format!("/schedules/{id}")).await;
    assert_eq!((s, &one["name"]), (200, &json!("nightly")));
    let (s, v) = srv.get("/schedules/999").await;
    assert_error(s, &v, 404, "not_found");
    let (s, v) = srv
        .put(&format!("/schedules/{id}"), json!({"enabled": false}))
        .await;
    assert_error(s, &v, 403, "forbidden");
    let (s, v) = srv.delete(&format!("/schedules/{id}")).await;
    assert_error(s, &v, 403, "forbidden");
    let (s, v) = srv.post(&format!("/schedules/{id}/run"), json!({})).await;
    assert_error(s, &v, 403, "forbidden");

    srv.token = Some(admin.clone());
    let (s, changed) = srv
        .put(
            &format!("/schedules/{id}"),
            json!({"enabled": false, "cron": "*/5 * * * *", "method": "hand-eye", "test_poses": 3}),
        )
        .await;
    assert_eq!(s, 200, "{changed}");
    assert_eq!(
        (
            &changed["enabled"],
            &changed["cron"],
            &changed["method"],
            &changed["test_poses"]
        ),
        (
            &json!(false),
            &json!("*/5 * * * *"),
            &json!("hand-eye"),
            &json!(3)
        )
    );
    assert!(changed["next_run_at_ms"].is_null(), "disabled: {changed}");
    let (s, v) = srv
        .put(&format!("/schedules/{id}"), json!({"cron": "x"}))
        .await;
    assert_error(s, &v, 422, "invalid_cron");
    let (s, other) = srv
        .post("/schedules", json!({"name": "other", "cron": "@hourly"}))
        .await;
    assert_eq!(s, 201, "{other}");
    let (s, v) = srv
        .put(
            &format!("/schedules/{}", other["id"]),
            json!({"name": "nightly"}),
        )
        .await;
    assert_error(s, &v, 409, "conflict");
    let (s, v) = srv.put("/schedules/999", json!({"enabled": true})).await;
    assert_error(s, &v, 404, "not_found");

    // Run now without an active calibration: recorded as failed, saying why.
    let (s, run) = srv.post(&format!("/schedules/{id}/run"), json!({})).await;
    assert_eq!(s, 202, "{run}");
    assert_eq!(run["trigger"], "manual");
    assert_eq!(run["format"], "armcal-schedule-run/1");
    let done = wait_run(&srv, id, |_| true).await;
    assert_eq!(done["verdict"], "failed", "{done}");
    assert!(
        done["reason"]
            .as_str()
            .unwrap()
            .contains("no active calibration"),
        "{done}"
    );
    assert_eq!(done["webhook_status"], "none");
    let (_, one) = srv.get(&format!("/schedules/{id}")).await;
    assert_eq!(one["last_run"]["verdict"], "failed", "{one}");
    let (s, v) = srv.get(&format!("/schedules/{id}/runs?limit=0")).await;
    assert_error(s, &v, 400, "invalid_query");

    let (s, _) = srv.delete(&format!("/schedules/{id}")).await;
    assert_eq!(s, 204);
    let (s, v) = srv.get(&format!("/schedules/{id}")).await;
    assert_error(s, &v, 404, "not_found");
    let (s, v) = srv.get(&format!("/schedules/{id}/runs")).await;
    assert_error(s, &v, 404, "not_found");

    // Every mutating call is in the audit log, under the caller's name.
    let audit = store.list_audit(100, None).await.unwrap();
    for action in [
        "schedule.create",
        "schedule.update",
        "schedule.run_now",
        "schedule.delete",
    ] {
        assert!(
            audit
                .iter()
                .any(|e| e.action == action && e.actor == "admin"),
            "{action} missing from {audit:?}"
        );
    }
    assert!(
        audit
            .iter()
            .any(|e| e.action == "schedule.run" && e.actor == "scheduler")
    );

    // The OpenAPI table lists the routes.
    let (_, doc) = srv.get("/openapi.json").await;
    for (path, method) in [
        ("/api/v1/schedules", "get"),
        ("/api/v1/schedules", "post"),
        ("/api/v1/schedules/{id}", "get"),
        ("/api/v1/schedules/{id}", "put"),
        ("/api/v1/schedules/{id}", "delete"),
        ("/api/v1/schedules/{id}/run", "post"),
        ("/api/v1/schedules/{id}/runs", "get"),
    ] {
        assert!(doc["paths"][path][method].is_object(), "{method} {path}");
    }
    srv.stop().await;
}

/// One request the webhook receiver got.
struct Received {
    /// The status it answered.
    status: u16,
    /// The body as JSON.
    json: Value,
    /// The raw body.
    raw: Vec<u8>,
    /// Header lines, names lower-cased.
    headers: std::collections::HashMap<String, String>,
}

/// A webhook receiver on a random port: answers each request with the next status of
/// `statuses` (then 200) and sends what it received on the channel.
async fn webhook_server(
    statuses: Vec<u16>,
) -> (String, tokio::sync::mpsc::UnboundedReceiver<Received>) {
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/mes/armcal", l.local_addr().unwrap());
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::spawn(async move {
        let mut statuses = statuses.into_iter();
        loop {
            let Ok((mut s, _)) = l.accept().await else {
                return;
            };
            let mut buf = Vec::new();
            let mut chunk = [0u8; 8192];
            let body = loop {
                let Ok(n) = s.read(&mut chunk).await else {
                    break None;
                };
                if n == 0 {
                    break None;
                }
                buf.extend_from_slice(&chunk[..n]);
                let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") else {
                    continue;
                };
                let head = String::from_utf8_lossy(&buf[..end]).to_ascii_lowercase();
                assert!(head.starts_with("post /mes/armcal "), "{head}");
                let len = head
                    .lines()
                    .find_map(|l| l.strip_prefix("content-length:"))
                    .and_then(|v| v.trim().parse::<usize>().ok())
                    .unwrap_or(0);
                if buf.len() >= end + 4 + len {
                    let headers = head
                        .lines()
                        .skip(1)
                        .filter_map(|l| l.split_once(':'))
                        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                        .collect();
                    break Some((buf[end + 4..end + 4 + len].to_vec(), headers));
                }
            };
            let Some((raw, headers)) = body else { continue };
            let status = statuses.next().unwrap_or(200);
            let resp =
                format!("HTTP/1.1 {status} X\r\ncontent-length: 0\r\nconnection: close\r\n\r\n");
            let _ = s.write_all(resp.as_bytes()).await;
            let json: Value = serde_json::from_slice(&raw).unwrap_or(Value::Null);
            let _ = tx.send(Received {
                status,
                json,
                raw,
                headers,
            });
        }
    });
    (url, rx)
}

async fn recv(hook: &mut tokio::sync::mpsc::UnboundedReceiver<Received>) -> Received {
    tokio::time::timeout(Duration::from_secs(240), hook.recv())
        .await
        .expect("webhook timed out")
        .expect("webhook channel")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cron_run_compares_with_the_active_calibration_and_retries_its_webhook() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let (url, mut hook) = webhook_server(vec![500]).await;
    let mut opts = options(&dir.path().join("data"));
    opts.config.schedules.webhook_url = Some(url);
    opts.config.schedules.webhook_backoff_s = 0.05;
    opts.config.schedules.webhook_retries = 3;
    const SECRET: &str = "a shared secret of the MES";
    opts.config.schedules.webhook_secret = Some(armcal::config::Secret(SECRET.into()));
    let srv = Server::start_with(opts, false).await;

    // The calibration in use.
    let session = srv.run_session(3, 6, 2).await;
    let active = srv.solve(session, "ba").await;
    let (s, v) = srv
        .post(&format!("/calibrations/{active}/activate"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    eprintln!("active calibration after {:?}", t0.elapsed());

    let mut events = open_events(srv.addr).await;
    read_until(&mut events, "\r\n\r\n").await;
    let (s, created) = srv
        .post(
            "/schedules",
            json!({"name": "every second", "cron": "* * * * * *", "placements": 3,
                   "poses_per_placement": 6, "test_poses": 2, "auto_activate": true}),
        )
        .await;
    assert_eq!(s, 201, "{created}");
    let id = created["id"].as_i64().unwrap();

    // First delivery fails with a 500, the retry gets a 200: same body twice.
    let first = recv(&mut hook).await;
    let second = recv(&mut hook).await;
    // Both attempts signed over their raw bytes; one delivery id for both.
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs() as i64;
    for r in [&first, &second] {
        let h = |name: &str| r.headers.get(name).cloned().unwrap_or_default();
        webhook::verify(
            SECRET.as_bytes(),
            &h(webhook::TIMESTAMP_HEADER),
            &h(webhook::SIGNATURE_HEADER),
            &r.raw,
            now,
            300,
        )
        .expect("a valid signature");
        assert!(
            webhook::verify(
                b"not the secret",
                &h(webhook::TIMESTAMP_HEADER),
                &h(webhook::SIGNATURE_HEADER),
                &r.raw,
                now,
                300
            )
            .is_err()
        );
    }
    assert_eq!(
        first.headers.get(webhook::DELIVERY_HEADER),
        second.headers.get(webhook::DELIVERY_HEADER)
    );
    let (first_status, second_status) = (first.status, second.status);
    let (first, body) = (first.json, second.json);
    eprintln!("webhook delivered after {:?}", t0.elapsed());
    // Stop further firings.
    let (s, v) = srv
        .put(&format!("/schedules/{id}"), json!({"enabled": false}))
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!((first_status, second_status), (500, 200));
    assert_eq!(first, body, "the retry sends the same result");
    assert_eq!(body["format"], "armcal-schedule-run/1");
    assert_eq!(body["schedule_id"], id, "{body}");
    assert_eq!(body["schedule_name"], "every second");
    assert_eq!(body["trigger"], "cron");
    assert_eq!(body["robot"], "panda");
    assert_eq!(body["compared_with_id"], active, "{body}");
    let verdict = body["verdict"].as_str().unwrap().to_string();
    assert!(verdict == "ok" || verdict == "drift", "{body}");
    let m = &body["metrics"];
    let mean = m["drift"]["mean_mm"].as_f64().unwrap();
    let max = m["drift"]["max_mm"].as_f64().unwrap();
    assert!(mean > 0.0 && mean <= max, "{m}");
    // Two short calibrations of the same cell agree to a few mm.
    assert!(max < 10.0, "{m}");
    let err3d = m["active_on_new_data"]["err3d_mm"]["mean"]
        .as_f64()
        .unwrap();
    assert!(err3d > 0.0 && err3d < 10.0, "{m}");
    assert!(
        m["active_on_new_data"]["pairs"].as_u64().unwrap() > 0,
        "{m}"
    );
    assert!(m["new_rms_px"].as_f64().unwrap() < 1.0, "{m}");
    assert_eq!(m["thresholds"]["drift_mm"], 0.5);
    eprintln!(
        "verdict {verdict}: drift mean {mean:.3} mm, max {max:.3} mm; active's 3D error on the new data {err3d:.3} mm ({})",
        body["reason"]
    );
    let run_id = body["id"].as_i64().unwrap();
    let new_cal = body["calibration_id"].as_i64().unwrap();
    assert_ne!(new_cal, active);
    assert_eq!(body["activated"], verdict == "drift", "{body}");

    // The run row records the delivery; SSE clients saw the result.
    let run = wait_run(&srv, id, |r| {
        r["id"] == run_id && r["webhook_status"] != "pending"
    })
    .await;
    assert_eq!(run["webhook_status"], "delivered", "{run}");
    assert_eq!(run["webhook_attempts"], 2, "{run}");
    assert!(
        run["webhook_error"].as_str().unwrap().contains("HTTP 500"),
        "{run}"
    );
    let text = read_until(&mut events, "event: schedule").await;
    assert!(text.contains("\"type\":\"schedule_run\""), "{text}");
    // Auto-activation on drift only (a later run of the schedule may activate another).
    let (_, cal) = srv.get(&format!("/calibrations/{new_cal}")).await;
    assert_eq!(
        !cal["activated_at_ms"].is_null(),
        verdict == "drift",
        "{cal}"
    );
    let (_, list) = srv.get("/schedules").await;
    // The last run: this one, or the next one already going (verdict null meanwhile).
    let last = &list[0]["last_run"];
    assert!(last["id"].as_i64().unwrap() >= run_id, "{list}");
    assert!(last["at_ms"].is_i64(), "{list}");

    // While a session holds the arm, a run is skipped, saying why.
    while srv.service.schedule_running(armcal::store::ScheduleId(id)) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let (s, busy) = srv
        .post(
            "/sessions",
            json!({"placements": 3, "poses_per_placement": 200}),
        )
        .await;
    assert_eq!(s, 201, "{busy}");
    let busy = busy["id"].as_i64().unwrap();
    let (s, v) = srv
        .post(&format!("/sessions/{busy}/start"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    let (s, run) = srv.post(&format!("/schedules/{id}/run"), json!({})).await;
    assert_eq!(s, 202, "{run}");
    let manual = run["id"].as_i64().unwrap();
    let skipped = wait_run(&srv, id, |r| r["id"] == manual).await;
    assert_eq!(skipped["verdict"], "skipped", "{skipped}");
    assert!(
        skipped["reason"].as_str().unwrap().contains("busy"),
        "{skipped}"
    );
    let (s, v) = srv
        .post(&format!("/sessions/{busy}/abort"), json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    eprintln!("test done after {:?}", t0.elapsed());
    srv.stop().await;
}
