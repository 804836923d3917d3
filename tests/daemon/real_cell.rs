//! A session on a cell that is not the simulator: the UR driver against the fake UR
//! controller (real RTDE/URScript bytes on loopback) and a replay camera. Such a cell
//! cannot draw seed views from a world, so boards come from the technician's
//! confirmation (located from the arm's current pose, without moving) or from
//! `[board] fixed_poses` in the config.

use std::path::Path;
use std::time::{Duration, Instant};

use armcal::config::{ArmcalConfig, CameraKind, RobotKind};
use armcal::geometry::{Pose, pose_from_rows, pose_to_rows};
use armcal::hardware::MotionLimits;
use armcal::hardware::camera::Camera;
use armcal::hardware::robot::Robot;
use armcal::hardware::sim::{SimCell, SimOptions};
use armcal::hardware::ur::fake::{FakeUr, FakeUrConfig, FakeUrHandle};
use armcal::kinematics::fk;
use armcal::service::{Service, ServiceError, ServiceOptions, SessionRequest, encode_and_detect};
use armcal::sim::WorldOptions;
use armcal::store::SessionId;
use rand::SeedableRng;

/// A UR5e world, the joints of a view of placement 0 and that view rendered as PNG.
fn world_and_view(replay_dir: &Path) -> (SimCell, [f64; 6]) {
    let opts = WorldOptions {
        robot: "ur5e".into(),
        placements: 2,
        ..Default::default()
    };
    let cell = SimCell::from_world_options(&opts, 7, SimOptions::instant()).expect("world");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let q = cell
        .world()
        .sample_view(0, None, &mut rng)
        .expect("a view of placement 0");
    cell.robot()
        .move_joints(&q, &MotionLimits::default())
        .expect("move the simulated arm");
    let frame = cell.camera().grab().expect("render");
    let (png, detection) = encode_and_detect(frame, cell.world().board).expect("encode");
    assert!(detection.found, "the rendered view shows the board");
    std::fs::write(replay_dir.join("000.png"), &png).expect("write replay image");
    std::fs::write(replay_dir.join("001.png"), &png).expect("write replay image");
    let q6: [f64; 6] = q.as_slice().try_into().expect("six joints");
    (cell, q6)
}

/// The fake controller holding the arm at `q`, reporting the world's true kinematics.
fn fake_ur(cell: &SimCell, q: [f64; 6]) -> FakeUrHandle {
    let mdh = cell.world().true_mdh.clone();
    let kin =
        Box::new(move |q: &[f64]| pose_to_rows(&fk(&mdh, q).unwrap_or_else(|_| Pose::identity())));
    let mut cfg = FakeUrConfig::new(q, kin);
    cfg.settle_time = Duration::from_millis(5);
    FakeUr::start(cfg).expect("fake UR")
}

fn config(fake: &FakeUrHandle, cell: &SimCell, replay_dir: &Path) -> ArmcalConfig {
    let mut cfg = ArmcalConfig::default();
    cfg.robot.kind = RobotKind::Ur;
    cfg.robot.model = Some("ur5e".into());
    cfg.robot.host = Some("127.0.0.1".into());
    cfg.robot.rtde_port = fake.rtde_port();
    cfg.robot.script_port = fake.script_port();
    cfg.robot.dashboard_port = fake.dashboard_port();
    cfg.camera.kind = CameraKind::Replay;
    cfg.camera.path = Some(replay_dir.to_path_buf());
    let b = cell.world().board;
    cfg.board.cols = b.cols;
    cfg.board.rows = b.rows;
    cfg.board.square_mm = b.square_mm;
    cfg
}

fn request(confirm: bool) -> SessionRequest {
    SessionRequest {
        name: Some("real cell".into()),
        placements: 1,
        poses_per_placement: 2,
        test_poses: 0,
        seed: 3,
        confirm_placements: confirm,
    }
}

/// Waits (bounded) until `f` says yes.
async fn wait_for<F, Fut>(what: &str, mut f: F)
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let t0 = Instant::now();
    while !f().await {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn stored_board(svc: &Service, id: SessionId) -> Option<Pose> {
    let pls = svc.store().list_placements(id).await.ok()?;
    let rows = pls.iter().find(|p| p.index == 0)?.board_pose?;
    pose_from_rows(&rows).ok()
}

/// The fake UR holding the arm at a view of placement 0, a replay camera showing that
/// view, and the service on them; `prepare` may change the replay directory or the
/// config before the service starts.
struct RealCell {
    _dir: tempfile::TempDir,
    cell: SimCell,
    fake: FakeUrHandle,
    svc: Service,
}

impl RealCell {
    async fn start(prepare: impl FnOnce(&SimCell, &Path, &mut ArmcalConfig)) -> RealCell {
        let dir = tempfile::tempdir().expect("temp dir");
        let replay = dir.path().join("replay");
        std::fs::create_dir(&replay).expect("replay dir");
        let (cell, q) = world_and_view(&replay);
        let fake = fake_ur(&cell, q);
        let mut cfg = config(&fake, &cell, &replay);
        prepare(&cell, &replay, &mut cfg);
        let svc = Service::start_with(ServiceOptions::new(cfg, dir.path().join("data")))
            .await
            .expect("service on the fake UR");
        RealCell {
            _dir: dir,
            cell,
            fake,
            svc,
        }
    }

    async fn stop(mut self, session: SessionId) {
        self.svc.abort_session(session).await.expect("abort");
        self.svc.shutdown().await;
        self.fake.shutdown();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn confirmed_board_is_located_from_the_current_pose() {
    let rc = RealCell::start(|_, _, _| {}).await;
    let (svc, fake, cell) = (&rc.svc, &rc.fake, &rc.cell);

    // Without confirmation or fixed boards a real cell cannot find its boards.
    match svc.create_session(request(false)).await {
        Err(ServiceError::Invalid { reason, .. }) => {
            assert!(
                reason.contains("confirm_placements") && reason.contains("fixed_poses"),
                "{reason}"
            )
        }
        other => panic!("expected a clear refusal, got {other:?}"),
    }

    let s = svc.create_session(request(true)).await.expect("session");
    svc.start_session(s.id).await.expect("start");
    wait_for("the request to place the board", || async {
        svc.session(s.id)
            .await
            .ok()
            .and_then(|v| v.progress)
            .is_some_and(|p| p.awaiting_placement == Some(0))
    })
    .await;
    assert!(
        fake.programs().iter().all(|p| !p.contains("movej")),
        "nothing moves before the technician confirms: {:?}",
        fake.programs()
    );
    svc.confirm_placement(s.id, 0, "test")
        .await
        .expect("confirm");
    wait_for("the located board", || async {
        stored_board(svc, s.id).await.is_some()
    })
    .await;
    let located = stored_board(svc, s.id).await.expect("stored");
    // Located with nominal kinematics and camera from where the technician left the arm:
    // close to the truth (a few mm of model error at ~0.5 m), which it could not be if
    // the arm had moved first (the replayed image was taken at `q`).
    let truth = cell.world().boards[0];
    let d = located.inverse() * truth;
    assert!(
        d.translation.vector.norm() < 0.03 && d.rotation.angle() < 3f64.to_radians(),
        "located board {:.1} mm / {:.2} deg from the truth",
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().to_degrees()
    );
    rc.stop(s.id).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fixed_boards_from_the_config_need_no_confirmation() {
    let rc = RealCell::start(|cell, _, cfg| {
        cfg.board.fixed_poses = vec![pose_to_rows(&cell.world().boards[0])];
    })
    .await;
    let svc = &rc.svc;
    let mounted = rc.cell.world().boards[0];
    // More placements than mounted boards cannot be served without a technician.
    let mut two = request(false);
    two.placements = 2;
    assert!(matches!(
        svc.create_session(two).await,
        Err(ServiceError::Invalid { .. })
    ));
    let s = svc.create_session(request(false)).await.expect("session");
    svc.start_session(s.id).await.expect("start");
    wait_for("the board pose", || async {
        stored_board(svc, s.id).await.is_some()
    })
    .await;
    let stored = stored_board(svc, s.id).await.expect("stored");
    let d = stored.inverse() * mounted;
    assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-9);
    rc.stop(s.id).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_board_out_of_view_is_asked_for_again() {
    // The camera sees no board at the confirmed pose (the technician left it out of
    // view): the first replayed frame is blank.
    let rc = RealCell::start(|cell, replay, _| {
        let (w, h) = (cell.world().image.width, cell.world().image.height);
        image::GrayImage::from_pixel(w, h, image::Luma([128]))
            .save(replay.join("000.png"))
            .expect("blank frame");
    })
    .await;
    let svc = &rc.svc;
    let s = svc.create_session(request(true)).await.expect("session");
    svc.start_session(s.id).await.expect("start");
    let awaiting = || async {
        svc.session(s.id)
            .await
            .ok()
            .and_then(|v| v.progress)
            .filter(|p| p.awaiting_placement == Some(0))
    };
    wait_for("the first request", || async { awaiting().await.is_some() }).await;
    svc.confirm_placement(s.id, 0, "test")
        .await
        .expect("confirm");
    wait_for("the request to confirm again", || async {
        awaiting()
            .await
            .and_then(|p| p.message)
            .is_some_and(|m| m.contains("no complete board") && m.contains("confirm again"))
    })
    .await;
    assert!(
        stored_board(svc, s.id).await.is_none(),
        "nothing located from a blank view"
    );
    // The second confirmation sees the board (next replayed frame) and locates it.
    svc.confirm_placement(s.id, 0, "test")
        .await
        .expect("confirm again");
    wait_for("the located board", || async {
        stored_board(svc, s.id).await.is_some()
    })
    .await;
    rc.stop(s.id).await;
}
