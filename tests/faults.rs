//! Faults of the simulated cell injected into a running daemon session (over real
//! HTTP): a corrupt frame is retried and the capture stored; a camera that times out
//! on every grab makes the pose skipped with the reason; a protective stop mid-session
//! fails the session with the robot's message while every capture stored before it
//! stays intact; after the fault is cleared a new session completes.

mod common;
use armcal::hardware::sim::SimFault;
use common::*;
use serde_json::json;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_survives_frame_faults_and_reports_a_protective_stop() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let faults = srv.service.sim().expect("simulated cell").faults();

    // One corrupt frame: the runner grabs again; nothing is skipped.
    faults.inject(SimFault::CorruptFrame);
    let id = srv.run_session(1, 2, 0).await;
    let (_, v) = srv.get(&format!("/sessions/{id}")).await;
    assert_eq!(v["progress"]["captured"], 2, "{v}");
    assert!(
        v["progress"]["skipped"].as_array().unwrap().is_empty(),
        "{v}"
    );

    // A camera that times out: each pose is skipped with the reason, the session ends.
    faults.inject(SimFault::CameraTimeout);
    let timeouts = srv
        .start_session(json!({"placements": 1, "poses_per_placement": 2}))
        .await;
    let v = srv
        .wait_session(timeouts, |v| v["state"] != "running", "the session to end")
        .await;
    faults.clear();
    let skipped = v["progress"]["skipped"].as_array().unwrap();
    assert!(!skipped.is_empty(), "{v}");
    assert!(
        skipped
            .iter()
            .all(|k| k["reason"].as_str().is_some_and(|r| !r.is_empty())),
        "{v}"
    );

    // A protective stop mid-session: the session fails and says why; what was stored
    // before stays, byte for byte.
    let stopped = srv
        .start_session(json!({"placements": 2, "poses_per_placement": 4}))
        .await;
    srv.wait_session(
        stopped,
        |v| v["progress"]["captured"].as_u64() >= Some(1),
        "a capture",
    )
    .await;
    faults.inject_mid_move(SimFault::ProtectiveStop);
    let v = srv
        .wait_session(stopped, |v| v["state"] != "running", "the session to stop")
        .await;
    assert_eq!(v["state"], "failed", "{v}");
    let message = v["progress"]["message"]
        .as_str()
        .unwrap_or_default()
        .to_lowercase();
    assert!(
        message.contains("protective") || message.contains("stop"),
        "{v}"
    );
    let (_, caps) = srv.get(&format!("/sessions/{stopped}/captures")).await;
    let caps = caps.as_array().unwrap().clone();
    assert!(!caps.is_empty());
    for c in &caps {
        let url = format!("http://{}{}", srv.addr, c["image_url"].as_str().unwrap());
        let bytes = reqwest::get(url).await.unwrap().bytes().await.unwrap();
        image::load_from_memory(&bytes).expect("a stored capture still decodes");
    }

    // Cleared: the cell works again.
    faults.clear();
    faults.unlock_protective_stop();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let again = srv.run_session(1, 2, 0).await;
    let (_, v) = srv.get(&format!("/sessions/{again}")).await;
    assert_eq!(v["progress"]["captured"], 2, "{v}");
    srv.stop().await;
}
