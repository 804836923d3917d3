//! Faults injected into a running daemon session (over real HTTP). The simulated
//! cell's: a corrupt frame is retried and the capture stored; a camera that times out
//! on every grab makes the pose skipped with the reason; a protective stop, a robot
//! disconnect or a stalled state stream mid-move pauses the session with the robot's
//! message, the arm stopped and every capture stored before intact, and a resume after
//! the fault is cleared completes it. The store's: a full data disk and a database
//! locked by another program.

use crate::common::*;
use armcal::hardware::sim::SimFault;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_survives_frame_faults_and_pauses_on_robot_faults() {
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

    // Robot faults mid-move: the arm is stopped and the session paused (not failed)
    // with the robot's message; every capture stored before stays, byte for byte; once
    // the fault is cleared a resume completes the session.
    let data = dir.path().join("data");
    let mut sessions = vec![id, timeouts];
    for (fault, says) in [
        (SimFault::ProtectiveStop, "protective stop"),
        (SimFault::Disconnect, "connection lost"),
        (SimFault::StallStream, "timed out"),
    ] {
        let id = srv
            .start_session(json!({"placements": 2, "poses_per_placement": 3}))
            .await;
        sessions.push(id);
        srv.wait_session(
            id,
            |v| v["progress"]["captured"].as_u64() >= Some(1),
            "a capture",
        )
        .await;
        let stops_before = faults.arm_state().stop_requests;
        faults.inject_mid_move(fault);
        let v = srv
            .wait_session(id, |v| v["state"] != "running", "the session to stop")
            .await;
        assert_eq!(v["state"], "paused", "{fault:?}: {v}");
        // The reason is stored with the state: the first view that shows the pause
        // says why.
        let message = v["progress"]["message"].as_str().unwrap_or_default();
        assert!(
            message.contains(says) && message.contains("resume"),
            "{fault:?}: {v}"
        );
        assert_eq!(
            v["state_message"], v["progress"]["message"],
            "{fault:?}: {v}"
        );
        let arm = faults.arm_state();
        assert!(!arm.moving, "{fault:?}: the arm was left moving");
        // The sim halts by itself on these faults; the daemon must still have told it to.
        assert!(
            arm.stop_requests > stops_before,
            "{fault:?}: the daemon did not send a stop"
        );
        let before = assert_captures_intact(srv.service.store(), &data, &sessions).await;
        let stored_before = before.last().map_or(0, Vec::len);
        assert!(stored_before > 0);

        faults.clear();
        let (s, r) = srv.post(&format!("/sessions/{id}/resume"), json!({})).await;
        assert_eq!(s, 200, "{fault:?}: {r}");
        let v = srv
            .wait_session(id, |v| v["state"] != "running", "the session to end")
            .await;
        assert_eq!(v["state"], "done", "{fault:?}: {v}");
        let after = assert_captures_intact(srv.service.store(), &data, &sessions).await;
        let stored = after.last().map_or(0, Vec::len);
        let skipped = v["progress"]["skipped"].as_array().map_or(0, Vec::len);
        assert_eq!(stored + skipped, 6, "{fault:?}: {v}");
        assert!(stored > stored_before, "{fault:?}: {v}");
    }
    srv.stop().await;
}

/// A tmpfs mounted over a directory for the life of the guard (Linux, needs root or
/// CAP_SYS_ADMIN: None otherwise).
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(dir: &std::path::Path, size: &str) -> Option<Tmpfs> {
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        // Lazy: detaches even if a file is still open.
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// Fills the file system of `path` with one file, as another program's logs would, in
/// as few steps as possible: `fallocate` of all the free space at once, so the daemon
/// does not see the disk pass through "nearly full" (its free-space check would then
/// pause the session before any write fails, which is a different path).
fn fill_disk(path: &std::path::Path) {
    let dir = path.parent().expect("a directory");
    let f = std::fs::File::create(path).expect("filler file");
    for _ in 0..100 {
        let st = rustix::fs::statvfs(dir).expect("statvfs");
        let free = st.f_bavail * st.f_frsize;
        if free == 0 {
            return;
        }
        let at = f.metadata().expect("filler size").len();
        match rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::empty(), at, free) {
            Ok(()) => {}
            // The daemon wrote meanwhile: measure again.
            Err(rustix::io::Errno::NOSPC) => {}
            Err(e) => panic!("filling the disk: {e}"),
        }
    }
    panic!("the disk did not fill up");
}

/// The data directory's disk fills up during a session: the session is paused (not
/// failed) with a message saying what to do, every capture stored before stays intact,
/// nothing half-written is left behind; once space is freed a resume completes it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_pauses_the_session_and_a_resume_completes_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let Some(_disk) = Tmpfs::mount(&data, "48m") else {
        eprintln!("skipped: mounting a tmpfs needs root (or CAP_SYS_ADMIN) on Linux");
        return;
    };
    let mut opts = options(&data);
    opts.config.data.min_free_mb = 12;
    opts.config.data.reserve_mb = 8;
    let srv = Server::start_with(opts, false).await;
    let reserve = data.join(armcal::store::RESERVE_FILE);
    assert!(reserve.exists(), "the reserve file is made at start-up");
    let id = srv
        .start_session(json!({"placements": 1, "poses_per_placement": 10}))
        .await;
    srv.wait_session(
        id,
        |v| v["progress"]["captured"].as_u64() >= Some(2),
        "two captures",
    )
    .await;
    let filler = data.join("filler");
    fill_disk(&filler);
    let v = srv
        .wait_session(id, |v| v["state"] != "running", "the session to stop")
        .await;
    assert_eq!(v["state"], "paused", "{v}");
    let message = v["progress"]["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("disk is full") && message.contains("resume"),
        "{v}"
    );
    // The reserve gave its space to the database to record the pause.
    assert!(!reserve.exists());
    let before = assert_captures_intact(srv.service.store(), &data, &[id]).await;
    let stored_before = before[0].len();
    assert!(stored_before >= 2, "{v}");

    // A resume while the disk is still full pauses again, losing nothing.
    let (s, r) = srv.post(&format!("/sessions/{id}/resume"), json!({})).await;
    assert_eq!(s, 200, "{r}");
    let v = srv
        .wait_session(
            id,
            |v| v["state"] == "paused" && v["progress"]["message"].is_string(),
            "the session to pause again",
        )
        .await;
    assert!(
        v["progress"]["message"]
            .as_str()
            .unwrap()
            .contains("disk is full"),
        "{v}"
    );
    assert_eq!(
        assert_captures_intact(srv.service.store(), &data, &[id]).await[0].len(),
        stored_before
    );

    // Space freed: the session resumes where it stopped and completes.
    std::fs::remove_file(&filler).unwrap();
    let (s, r) = srv.post(&format!("/sessions/{id}/resume"), json!({})).await;
    assert_eq!(s, 200, "{r}");
    let v = srv
        .wait_session(id, |v| v["state"] != "running", "the session to end")
        .await;
    assert_eq!(v["state"], "done", "{v}");
    assert!(reserve.exists(), "the reserve is back once there is room");
    let after = assert_captures_intact(srv.service.store(), &data, &[id]).await;
    let skipped = v["progress"]["skipped"].as_array().map_or(0, Vec::len);
    assert_eq!(after[0].len() + skipped, 10, "{v}");
    assert!(after[0].len() > stored_before, "{v}");
    srv.stop().await;
}

/// Another program holds the database's write lock longer than the busy timeout
/// (`data.busy_timeout_ms`): reads still answer, a write answers 503 `store_busy` with
/// a message, the runner reports the lock and takes the capture again once it is
/// released; the session completes with nothing lost or doubled.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_locked_database_delays_the_session_and_loses_nothing() {
    use sqlx::Connection;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut opts = options(&data);
    opts.config.data.busy_timeout_ms = 300;
    let srv = Server::start_with(opts, false).await;
    let id = srv
        .start_session(json!({"placements": 1, "poses_per_placement": 6}))
        .await;
    srv.wait_session(
        id,
        |v| v["progress"]["captured"].as_u64() >= Some(1),
        "a capture",
    )
    .await;

    // The lock an open `sqlite3` shell takes with BEGIN IMMEDIATE.
    let url = format!("sqlite://{}", data.join("armcal.sqlite").display());
    let mut other = sqlx::SqliteConnection::connect(&url).await.unwrap();
    sqlx::query("BEGIN IMMEDIATE")
        .execute(&mut other)
        .await
        .unwrap();
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": 2}),
        )
        .await;
    assert_error(s, &v, 503, "store_busy");
    assert!(v["message"].as_str().unwrap().contains("retry"), "{v}");
    let v = srv
        .wait_session(
            id,
            |v| {
                v["progress"]["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("locked"))
            },
            "the runner to report the lock",
        )
        .await;
    assert_eq!(v["state"], "running", "{v}");
    let captured_while_locked = v["progress"]["captured"].as_u64().unwrap();

    // Released: the session goes on and completes.
    sqlx::query("ROLLBACK").execute(&mut other).await.unwrap();
    other.close().await.unwrap();
    let v = srv
        .wait_session(id, |v| v["state"] != "running", "the session to end")
        .await;
    assert_eq!(v["state"], "done", "{v}");
    let caps = assert_captures_intact(srv.service.store(), &data, &[id]).await;
    let skipped = v["progress"]["skipped"].as_array().map_or(0, Vec::len);
    assert_eq!(caps[0].len() + skipped, 6, "{v}");
    assert!(caps[0].len() as u64 > captured_while_locked, "{v}");
    srv.stop().await;
}

/// Another program holds the database's write lock while a solve runs: the solve waits
/// it out (every write of it retries while the database is locked) and stores its
/// calibration once after the lock is released, instead of failing and throwing the
/// solve's work away.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_locked_database_delays_a_solve_and_loses_nothing() {
    use sqlx::Connection;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut opts = options(&data);
    opts.config.data.busy_timeout_ms = 300;
    let srv = Server::start_with(opts, false).await;
    let session = srv.run_session(2, 4, 0).await;
    let (s, v) = srv.get("/calibrations").await;
    assert_eq!(s, 200, "{v}");
    let before = v.as_array().map_or(0, Vec::len);

    let (s, solve) = srv
        .post("/solves", json!({"session_id": session, "method": "ba"}))
        .await;
    assert_eq!(s, 202, "{solve}");
    let id = solve["id"].as_i64().unwrap();
    let url = format!("sqlite://{}", data.join("armcal.sqlite").display());
    let mut other = sqlx::SqliteConnection::connect(&url).await.unwrap();
    sqlx::query("BEGIN IMMEDIATE")
        .execute(&mut other)
        .await
        .unwrap();
    let locked_at = std::time::Instant::now();
    // Held for several retry periods (1 s each with a 300 ms busy timeout).
    tokio::time::sleep(std::time::Duration::from_millis(2500)).await;
    let (s, v) = srv.get(&format!("/solves/{id}")).await;
    assert_eq!(s, 200, "{v}");
    assert_ne!(v["status"], "failed", "a lock must not fail the solve: {v}");
    assert_ne!(
        v["status"], "done",
        "nothing can be stored while locked: {v}"
    );
    sqlx::query("ROLLBACK").execute(&mut other).await.unwrap();
    other.close().await.unwrap();

    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let v = loop {
        let (s, v) = srv.get(&format!("/solves/{id}")).await;
        assert_eq!(s, 200, "{v}");
        if v["status"] == "done" || v["status"] == "failed" {
            break v;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "solve did not end: {v}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    };
    assert_eq!(v["status"], "done", "{v}");
    eprintln!(
        "solve done {:.1} s after the lock was taken (held 2.5 s)",
        locked_at.elapsed().as_secs_f64()
    );
    let (_, v) = srv.get("/calibrations").await;
    assert_eq!(
        v.as_array().map_or(0, Vec::len),
        before + 1,
        "stored once: {v}"
    );
    srv.stop().await;
}
