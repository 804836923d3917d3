//! The service on scripted hardware ([`crate::hardware::mock`]): each test lists every
//! robot and camera call a session makes, with the replies (faults included), runs the
//! session through the service's public methods, and checks the mocks' `done()`.
//!
//! The cell is a Panda with one board mounted at a fixed place, so a session plans its
//! poses without a seed view and the calls per capture are known: a move, a grab, the
//! joint state and the flange pose. The frames are plain grey (no board found), which
//! the runner stores like any other capture.

use super::*;
use crate::config::ArmcalConfig;
use crate::hardware::mock::{MockCamera, MockRobot, grey_frame};
use crate::hardware::{CameraError, RobotError};
use crate::store::SessionState;
use std::time::{Duration, Instant};

/// Camera size: the planner keeps the board 80 px inside the frame, so not too small.
const WIDTH: u32 = 1280;
const HEIGHT: u32 = 720;

/// A fresh store, the mocks as the cell, and settings without settle time or a disk
/// reserve.
async fn service(robot: &MockRobot, camera: &MockCamera) -> (tempfile::TempDir, Service) {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(dir.path()).await.expect("store");
    let mut settings =
        ServiceSettings::from_config(&ArmcalConfig::default(), None).expect("settings");
    // A board flat on the table in front of the arm, face up (the board frame's z
    // points into the board).
    let rows = [
        [1.0, 0.0, 0.0, 0.5],
        [0.0, -1.0, 0.0, 0.1],
        [0.0, 0.0, -1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    settings.fixed_boards = vec![crate::geometry::pose_from_rows(&rows).expect("pose")];
    settings.settle = Duration::ZERO;
    settings.data.reserve_mb = 0;
    settings.data.min_free_mb = 0;
    let cell = CellParts {
        robot: Arc::new(robot.clone()),
        camera: Arc::new(camera.clone()),
        sim: None,
    };
    let svc = Service::new(store, cell, settings).await.expect("service");
    (dir, svc)
}

fn frame() -> crate::hardware::Frame {
    grey_frame(WIDTH, HEIGHT, 90)
}

/// Expects one whole capture: move, grab, joint state, flange pose.
fn expect_capture(robot: &MockRobot, camera: &MockCamera) {
    robot.expect_any_move(Ok(()));
    camera.expect_grab(Ok(frame()));
    robot.expect_joint_state_at_target();
    robot.expect_flange_pose(Err(RobotError::Protocol {
        what: "this controller does not report its flange pose".into(),
    }));
}

async fn start(svc: &Service, poses: usize) -> SessionId {
    let s = svc
        .create_session(SessionRequest {
            name: None,
            placements: 1,
            poses_per_placement: poses,
            test_poses: 0,
            seed: 3,
            confirm_placements: false,
        })
        .await
        .expect("session");
    svc.start_session(s.id).await.expect("start");
    s.id
}

/// Polls the session view until `done` holds (30 s at most).
async fn wait(
    svc: &Service,
    id: SessionId,
    what: &str,
    done: impl Fn(&SessionView) -> bool,
) -> SessionView {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let v = svc.session(id).await.expect("view");
        if done(&v) {
            return v;
        }
        assert!(Instant::now() < deadline, "waiting for {what}: {v:?}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn left_running(v: &SessionView) -> bool {
    v.session.state != SessionState::Running
}

async fn captured(svc: &Service, id: SessionId) -> usize {
    svc.store().list_captures(id).await.expect("captures").len()
}

/// A protective stop on the third move: the arm is told to stop, the session pauses
/// with the robot's message stored with the state (so the first view that shows the
/// pause shows why), the two captures before stay, and a resume takes the third pose
/// again, at the same joints, and completes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_protective_stop_pauses_with_its_reason_and_a_resume_completes() {
    let (robot, camera) = (MockRobot::new("panda"), MockCamera::new(WIDTH, HEIGHT));
    expect_capture(&robot, &camera);
    expect_capture(&robot, &camera);
    robot.expect_any_move(Err(RobotError::ProtectiveStop {
        detail: "joint 4 collided".into(),
    }));
    robot.expect_stop(Ok(()));
    let (_dir, svc) = service(&robot, &camera).await;
    let id = start(&svc, 3).await;

    let v = wait(&svc, id, "the session to stop", left_running).await;
    assert_eq!(v.session.state, SessionState::Paused, "{v:?}");
    let stored = v.session.state_message.clone().unwrap_or_default();
    assert!(
        stored.contains("protective stop") && stored.contains("joint 4 collided"),
        "{stored}"
    );
    assert!(stored.contains("resume"), "{stored}");
    if let Some(p) = &v.progress {
        assert_eq!(p.message.as_deref(), Some(stored.as_str()));
    }
    assert_eq!(captured(&svc, id).await, 2);
    // Every call so far happened; nothing is expected while paused.
    robot.done();
    camera.done();

    expect_capture(&robot, &camera);
    svc.resume_session(id).await.expect("resume");
    let v = wait(&svc, id, "the session to end", left_running).await;
    assert_eq!(v.session.state, SessionState::Done, "{v:?}");
    assert_eq!(v.session.state_message, None);
    assert_eq!(captured(&svc, id).await, 3);
    robot.done();
    camera.done();
    let moves = robot.moves();
    assert_eq!(moves.len(), 4, "{moves:?}");
    assert_eq!(moves[2], moves[3], "the failed pose is taken again");
    svc.shutdown().await;
}

/// A camera that times out once is grabbed again and the capture stored; one that
/// fails twice in a row makes the pose skipped with both reasons, and the session ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grab_is_retried_once_then_the_pose_is_skipped() {
    let (robot, camera) = (MockRobot::new("panda"), MockCamera::new(WIDTH, HEIGHT));
    let timeout = || CameraError::Timeout {
        after: Duration::from_millis(500),
    };
    robot.expect_any_move(Ok(()));
    camera.expect_grab(Err(timeout()));
    camera.expect_grab(Ok(frame()));
    robot.expect_joint_state_at_target();
    robot.expect_flange_pose(Ok([[0.0; 4]; 4]));
    robot.expect_any_move(Ok(()));
    camera.expect_grab(Err(timeout()));
    camera.expect_grab(Err(CameraError::BadFrame {
        reason: "truncated".into(),
    }));
    let (_dir, svc) = service(&robot, &camera).await;
    let id = start(&svc, 2).await;

    let v = wait(&svc, id, "the session to end", left_running).await;
    assert_eq!(v.session.state, SessionState::Done, "{v:?}");
    assert_eq!(captured(&svc, id).await, 1);
    let skipped = v.progress.expect("progress").skipped;
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(
        skipped[0].reason.contains("grab failed twice") && skipped[0].reason.contains("truncated"),
        "{skipped:?}"
    );
    robot.done();
    camera.done();
    svc.shutdown().await;
}

/// A robot that disconnects on its first move, and so cannot be told to stop either:
/// the session still pauses (not fails) with the connection message, and once the
/// robot is back a resume captures every pose.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_disconnects_on_the_first_move_pauses_the_session() {
    let (robot, camera) = (MockRobot::new("panda"), MockCamera::new(WIDTH, HEIGHT));
    let lost = || RobotError::Disconnected {
        what: "RTDE socket closed".into(),
    };
    robot.expect_any_move(Err(lost()));
    robot.expect_stop(Err(lost()));
    let (_dir, svc) = service(&robot, &camera).await;
    let id = start(&svc, 2).await;

    let v = wait(&svc, id, "the session to stop", left_running).await;
    assert_eq!(v.session.state, SessionState::Paused, "{v:?}");
    let why = v.session.state_message.unwrap_or_default();
    assert!(
        why.contains("connection lost") && why.contains("RTDE socket closed"),
        "{why}"
    );
    assert_eq!(captured(&svc, id).await, 0);
    robot.done();
    camera.done();

    expect_capture(&robot, &camera);
    expect_capture(&robot, &camera);
    svc.resume_session(id).await.expect("resume");
    let v = wait(&svc, id, "the session to end", left_running).await;
    assert_eq!(v.session.state, SessionState::Done, "{v:?}");
    assert_eq!(captured(&svc, id).await, 2);
    robot.done();
    camera.done();
    svc.shutdown().await;
}

/// The settings' board must be the simulated world's: a session on another board would
/// never find what the camera sees.
#[tokio::test]
async fn a_board_other_than_the_worlds_is_refused() {
    let cfg = ArmcalConfig::default();
    let world = crate::sim::WorldOptions {
        image: crate::target::ImageSize {
            width: 160,
            height: 90,
        },
        ..cfg.world_options()
    };
    let sim = crate::hardware::sim::SimCell::from_world_options(&world, 1, cfg.sim_options())
        .expect("sim cell");
    let mut settings = ServiceSettings::from_config(&cfg, Some(&sim)).expect("settings");
    settings.board.cols += 1;
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(dir.path()).await.expect("store");
    let cell = CellParts {
        robot: Arc::new(sim.robot()),
        camera: Arc::new(sim.camera()),
        sim: Some(sim),
    };
    match Service::new(store, cell, settings).await {
        Err(ServiceError::Invalid { reason, .. }) => assert!(reason.contains("board"), "{reason}"),
        Err(e) => panic!("unexpected {e}"),
        Ok(_) => panic!("a board the world does not have was accepted"),
    }
}
