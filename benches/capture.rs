//! Per-capture overhead of a session with motion excluded: PNG encoding and board
//! detection of a 1920x1080 simulated frame (`encode_and_detect`), then storing the
//! capture (image written, fsynced and renamed, row committed) in SQLite on a temp
//! directory. Issue target: under 100 ms per pose in release.
//!
//! `cargo bench --bench capture` prints the median and maximum of 15 captures; without
//! `--bench` (under `cargo test --all-targets`) it runs two captures as a smoke test.

use armcal::dataset::Split;
use armcal::hardware::sim::{SimCell, SimOptions};
use armcal::hardware::{Camera, MotionLimits, Robot};
use armcal::service::encode_and_detect;
use armcal::sim::WorldOptions;
use armcal::store::{NewCapture, NewSession, SessionState, Store};
use rand::SeedableRng;
use std::time::Instant;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let n = if full { 15 } else { 2 };
    let world = WorldOptions::default();
    let cell = SimCell::from_world_options(&world, 1, SimOptions::instant()).expect("cell");
    let (robot, camera) = (cell.robot(), cell.camera());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let dir = tempfile::tempdir().expect("tempdir");
    let store = rt.block_on(Store::open(dir.path())).expect("store");
    let session = rt
        .block_on(store.create_session(NewSession {
            name: "bench".into(),
            robot: "panda".into(),
            board: world.board,
            camera: world.image,
            parameters: serde_json::json!({}),
            nominal: None,
        }))
        .expect("session");
    rt.block_on(store.set_session_state(session, SessionState::Running))
        .expect("running");
    let (mut detect_ms, mut store_ms, mut total_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut found = 0;
    for i in 0..n {
        let q = cell
            .world()
            .sample_view(i % cell.world().boards.len(), None, &mut rng)
            .expect("view");
        robot
            .move_joints(&q, &MotionLimits::default())
            .expect("move");
        let frame = camera.grab().expect("frame");
        let t0 = Instant::now();
        let (png, detection) = encode_and_detect(frame, world.board).expect("usable frame");
        let t1 = Instant::now();
        found += usize::from(detection.found);
        rt.block_on(store.add_capture(
            session,
            NewCapture {
                key: format!("k{i}"),
                placement: 0,
                split: Split::Train,
                joints: Some(q),
                flange_pose: None,
                image_bytes: png,
                depth_bytes: None,
                captured_at_ms: None,
                detection: Some(detection),
            },
        ))
        .expect("stored");
        let t2 = Instant::now();
        detect_ms.push((t1 - t0).as_secs_f64() * 1e3);
        store_ms.push((t2 - t1).as_secs_f64() * 1e3);
        total_ms.push((t2 - t0).as_secs_f64() * 1e3);
    }
    let (d, dmax) = stats(detect_ms);
    let (s, smax) = stats(store_ms);
    let (t, tmax) = stats(total_ms);
    println!(
        "capture overhead, 1920x1080, {n} captures (board found in {found}): encode+detect median {d:.1} ms (max {dmax:.1}), store median {s:.1} ms (max {smax:.1}), total median {t:.1} ms (max {tmax:.1})"
    );
    assert_eq!(found, n, "the board is found in every simulated view");
}
