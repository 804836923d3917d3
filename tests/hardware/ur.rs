//! The UR `Robot` implementation against the fake UR controller (loopback, random ports).
//!
//! Nothing here sleeps for a fixed time and then expects the fake or the driver to have
//! got somewhere: every wait polls for the state it needs, up to [`PATIENCE`], so a
//! loaded machine makes a test slower, not red. Bounds on how long an operation may
//! take stay where they are what a test proves (a fault surfaces before the settle
//! timeout, a read does not wait for another call's reconnect), set well above what
//! the machine needs and below what the failure they catch would take. The few fixed
//! sleeps left show that something does *not* happen within a while; a loaded machine
//! cannot make them fail.

use std::sync::Arc;
use std::time::{Duration, Instant};

use armcal::hardware::robot::{Robot, RobotError, RobotMode, SafetyState};
use armcal::hardware::ur::dashboard::DashboardClient;
use armcal::hardware::ur::fake::{FakeUr, FakeUrConfig, FakeUrHandle, Fault};
use armcal::hardware::ur::rtde::RtdeClient;
use armcal::hardware::ur::rtde::codec::{self, ClientPacket, Framer, ServerPacket};
use armcal::hardware::ur::{UrConfig, UrRobot, runtime_state, safety_mode};
use armcal::hardware::{JointLimits, MotionLimits};

use crate::common::ur::{Q0, connect, driver_cfg, fake_with, toy_fk};
use crate::common::{PATIENCE, eventually};

fn fast() -> MotionLimits {
    MotionLimits {
        speed_fraction: 0.5,
        acceleration_fraction: 1.0,
        joint_tolerance: 1e-3,
        velocity_tolerance: 1e-2,
        settle_timeout: Duration::from_secs(10),
        limit_margin: 0.05,
    }
}

fn target() -> Vec<f64> {
    vec![0.4, -1.0, 1.2, -0.5, 0.3, -0.2]
}

/// Waits until the fake arm is still.
fn assert_arm_stops(fake: &FakeUrHandle) {
    assert!(
        eventually(PATIENCE, || !fake.arm_state().moving),
        "fake arm still moving: {:?}",
        fake.arm_state()
    );
}

/// Whether a stopj program has reached the fake.
fn stopj_received(fake: &FakeUrHandle) -> bool {
    fake.programs().iter().any(|p| p.contains("stopj("))
}

/// Waits until a stopj program reaches the fake (it reads scripts asynchronously).
fn assert_stopj_arrives(fake: &FakeUrHandle) {
    assert!(
        eventually(PATIENCE, || stopj_received(fake)),
        "no stopj reached the fake: {:?}",
        fake.programs()
    );
}

#[test]
fn connect_reports_state_pose_and_status() {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    assert_eq!(robot.model(), "ur5e");
    assert_eq!(robot.controller_version().major, 5);
    let js = robot.joint_state().unwrap();
    assert_eq!(js.positions, Q0.to_vec());
    assert_eq!(js.velocities, vec![0.0; 6]);
    assert!(js.timestamp >= 0.0);
    // Timestamps advance with the stream.
    assert!(eventually(PATIENCE, || {
        robot.joint_state().unwrap().timestamp > js.timestamp
    }));

    let pose = robot.flange_pose().unwrap();
    let expect = (toy_fk())(&Q0);
    for i in 0..4 {
        for j in 0..4 {
            assert!(
                (pose[i][j] - expect[i][j]).abs() < 1e-9,
                "pose {pose:?} vs {expect:?}"
            );
        }
    }
    let st = robot.status().unwrap();
    assert_eq!(st.mode, RobotMode::Idle);
    assert_eq!(st.safety, SafetyState::Normal);
    assert!(!st.program_running);
    assert_eq!(st.remote_control, Some(true));
    assert_eq!(st.error, None);
    assert_eq!(fake.rtde_clients(), 1);
}

#[test]
fn move_joints_reaches_target_and_settles() {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    let t0 = Instant::now();
    let report = robot.move_joints(&target(), &fast()).unwrap();
    assert!(t0.elapsed() < Duration::from_secs(8));
    assert!(report.max_joint_error <= 1e-3, "{report:?}");
    for (q, t) in report.final_positions.iter().zip(target()) {
        assert!((q - t).abs() <= 1e-3);
    }
    let arm = fake.arm_state();
    assert!(!arm.moving);
    assert_eq!(arm.runtime_state, runtime_state::STOPPED);
    for (q, t) in arm.q.iter().zip(target()) {
        assert!((q - t).abs() < 1e-9);
    }
    // Leading axis 0.4 rad at v = 0.5·π rad/s: at least 0.25 s of travel.
    assert!(report.elapsed >= Duration::from_millis(250), "{report:?}");
    let progs = fake.programs();
    assert_eq!(progs.len(), 1);
    assert!(
        progs[0].contains("movej([0.4, -1.0, 1.2, -0.5, 0.3, -0.2], a=1.4, v=1.5707963267948966)"),
        "{}",
        progs[0]
    );
    // The joint state now reports the target, and the pose follows it.
    let js = robot.joint_state().unwrap();
    assert!((js.positions[0] - 0.4).abs() < 1e-9);
    assert!((robot.flange_pose().unwrap()[0][3] - 0.04).abs() < 1e-9);
    // A second move back.
    robot.move_joints(&Q0, &fast()).unwrap();
    assert!((fake.arm_state().q[1] - Q0[1]).abs() < 1e-9);
}

#[test]
fn limit_violation_is_rejected_before_anything_is_sent() {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    let mut t = target();
    t[2] = 3.2; // elbow limit ±π, margin 0.05
    match robot.move_joints(&t, &fast()) {
        Err(RobotError::LimitViolation {
            joint,
            value,
            lower,
            upper,
        }) => {
            assert_eq!(joint, 2);
            assert_eq!(value, 3.2);
            assert!((upper - (std::f64::consts::PI - 0.05)).abs() < 1e-12);
            assert!((lower + std::f64::consts::PI - 0.05).abs() < 1e-12);
        }
        other => panic!("expected LimitViolation, got {other:?}"),
    }
    let bad = MotionLimits {
        speed_fraction: 1.5,
        ..fast()
    };
    assert!(matches!(
        robot.move_joints(&target(), &bad),
        Err(RobotError::InvalidRequest { .. })
    ));
    assert!(matches!(
        robot.move_joints(&[0.0; 5], &fast()),
        Err(RobotError::InvalidRequest { .. })
    ));
    assert!(!fake.arm_state().moving);
    // The fake runs programs in the order their connections arrived, so a program sent
    // by a refused move would run before this one (no wait for one that might come).
    robot.move_joints(&target(), &fast()).unwrap();
    let progs = fake.programs();
    assert_eq!(progs.len(), 1, "something else was sent: {progs:?}");
    assert!(progs[0].contains("movej([0.4, -1.0, 1.2"), "{progs:?}");
}

fn long_move() -> (Vec<f64>, MotionLimits) {
    // 1.5 rad at 0.3·π rad/s ≈ 1.6 s: long enough to inject faults mid-way.
    let mut t = Q0.to_vec();
    t[0] = 1.5;
    (
        t,
        MotionLimits {
            speed_fraction: 0.3,
            ..fast()
        },
    )
}

/// A fresh fake and driver, `fault` armed for half way through a long move, and the
/// move's error with how long it took to surface: well before the move's 10 s settle
/// timeout, the arm stopped (told by `stopj`, except where the controller went away and
/// halted by itself).
fn fail_mid_move(fault: Fault) -> (FakeUrHandle, UrRobot, RobotError, Duration) {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    fake.inject_mid_move(fault);
    let (t, lim) = long_move();
    let t0 = Instant::now();
    let err = robot.move_joints(&t, &lim).unwrap_err();
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(8), "{fault:?}: {took:?}");
    assert_arm_stops(&fake);
    if fault == Fault::Unreachable {
        // Nothing reaches an unreachable controller (the reconnect test below shows the
        // stop arrives once, after the outage).
        assert!(!stopj_received(&fake), "{:?}", fake.programs());
    } else {
        assert_stopj_arrives(&fake);
    }
    (fake, robot, err, took)
}

#[test]
fn protective_stop_mid_move_is_typed_and_arm_stopped() {
    let (fake, robot, err, _) = fail_mid_move(Fault::ProtectiveStop);
    assert!(matches!(err, RobotError::ProtectiveStop { .. }), "{err:?}");
    assert!(err.to_string().contains("PROTECTIVE_STOP"), "{err}");
    let q = fake.arm_state().q[0];
    assert!(q > 0.3 && q < 1.4, "stopped mid-way, q0 = {q}");
    // Status reports it; a new move is refused up front; unlocking clears it.
    let st = robot.status().unwrap();
    assert_eq!(st.safety, SafetyState::ProtectiveStop);
    assert!(st.error.unwrap().contains("PROTECTIVE_STOP"));
    let n = fake.programs().len();
    assert!(matches!(
        robot.move_joints(&Q0, &fast()),
        Err(RobotError::ProtectiveStop { .. })
    ));
    assert_eq!(fake.programs().len(), n);
    robot.unlock_protective_stop().unwrap();
    assert_eq!(fake.arm_state().safety_mode, safety_mode::NORMAL);
    // The driver learns it from the stream.
    assert!(eventually(PATIENCE, || {
        robot
            .status()
            .is_ok_and(|s| s.safety == SafetyState::Normal)
    }));
    robot.move_joints(&Q0, &fast()).unwrap();
}

#[test]
fn dropped_connection_mid_move_is_disconnected_and_arm_stopped() {
    let (fake, robot, err, _) = fail_mid_move(Fault::DropConnection);
    assert!(matches!(err, RobotError::Disconnected { .. }), "{err:?}");
    assert!(fake.arm_state().q[0] < 1.4);
    // The controller is still reachable: the next call reconnects.
    let js = robot.joint_state().expect("reconnected");
    assert_eq!(js.positions.len(), 6);
    robot
        .move_joints(&Q0, &fast())
        .expect("a move after reconnecting");
    assert_eq!(fake.rtde_clients(), 1, "the old connection is gone");
}

/// A controller reboot: the RTDE port refuses connections for a while.
#[test]
fn unreachable_controller_fails_boundedly_then_reconnects() {
    let (fake, robot, err, surfaced) = fail_mid_move(Fault::Unreachable);
    assert!(matches!(err, RobotError::Disconnected { .. }), "{err:?}");
    // While unreachable: a read makes one attempt, a move bounded attempts (3, waits
    // 50 + 100 ms), then a typed error.
    let t0 = Instant::now();
    let err = robot.joint_state().unwrap_err();
    let took = t0.elapsed();
    assert!(matches!(err, RobotError::Disconnected { .. }), "{err:?}");
    assert!(err.to_string().contains("1 reconnect attempt "), "{err}");
    // One attempt against a refusing controller: no back-off (a move would wait
    // 50 + 100 ms), bounded by the 2 s I/O timeout.
    assert!(took < Duration::from_secs(8), "{took:?}");
    eprintln!("drop surfaced after {surfaced:?} of the move; unreachable reported after {took:?}");
    let t0 = Instant::now();
    let err = robot.move_joints(&Q0, &fast()).unwrap_err();
    assert!(matches!(err, RobotError::Disconnected { .. }), "{err:?}");
    assert!(err.to_string().contains("3 reconnect attempts"), "{err}");
    assert!(t0.elapsed() >= Duration::from_millis(150), "backed off");
    assert!(!fake.arm_state().moving, "nothing moves while unreachable");
    // The controller is back: the next calls work, and the stop that could not be sent
    // is sent first.
    fake.clear_faults();
    let t0 = Instant::now();
    let js = robot.joint_state().expect("reconnected after the reboot");
    eprintln!("reconnected in {:?}", t0.elapsed());
    // The pending stop is sent after reconnecting.
    assert_stopj_arrives(&fake);
    robot.joint_state().unwrap();
    let stops = fake
        .programs()
        .iter()
        .filter(|p| p.contains("stopj("))
        .count();
    assert_eq!(
        stops, 1,
        "sent once (the one during the outage never arrived)"
    );
    assert_eq!(js.positions.len(), 6);
    let st = robot.status().unwrap();
    assert_eq!(st.safety, SafetyState::Normal);
    robot
        .move_joints(&Q0, &fast())
        .expect("a move after the reboot");
}

/// A status poll while a move is reconnecting to an unreachable controller answers at
/// once (it used to wait for every attempt of the move), and `stop` does not wait either.
#[test]
fn reads_do_not_wait_for_another_calls_reconnect() {
    let fake = fake_with(|_| {});
    let mut cfg = driver_cfg(&fake);
    cfg.reconnect_attempts = 4;
    cfg.reconnect_backoff = Duration::from_millis(400);
    let robot = std::sync::Arc::new(UrRobot::connect(cfg).expect("connect"));
    fake.inject(Fault::Unreachable);
    assert!(
        eventually(PATIENCE, || robot.joint_state().is_err()),
        "the drop is noticed"
    );
    let t0 = Instant::now();
    let mover = {
        let robot = robot.clone();
        std::thread::spawn(move || robot.move_joints(&Q0, &fast()))
    };
    // Wait until the move holds the link and backs off (400 + 800 + 1600 ms).
    let reconnecting = |e: &RobotError| e.to_string().contains("another call is reconnecting");
    assert!(
        eventually(PATIENCE, || robot.status().is_err_and(|e| reconnecting(&e))),
        "the move never started reconnecting"
    );
    let mut worst = Duration::ZERO;
    for _ in 0..5 {
        let t = Instant::now();
        let err = robot.status().unwrap_err();
        worst = worst.max(t.elapsed());
        assert!(matches!(err, RobotError::Disconnected { .. }), "{err:?}");
        assert!(reconnecting(&err), "{err}");
        let t = Instant::now();
        let _ = robot.stop();
        worst = worst.max(t.elapsed());
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("status and stop during a reconnect answered within {worst:?}");
    // Waiting for the link would take the rest of the move's 2.8 s of back-off; 208 us
    // measured, so 1 s only fails if they wait.
    assert!(worst < Duration::from_secs(1), "{worst:?}");
    assert!(
        !mover.is_finished(),
        "the samples fell inside the reconnect"
    );
    let err = mover.join().expect("mover").unwrap_err();
    assert!(err.to_string().contains("4 reconnect attempts"), "{err}");
    assert!(
        t0.elapsed() >= Duration::from_millis(1200),
        "the move backed off"
    );
    fake.clear_faults();
    robot.joint_state().expect("reconnected");
}

#[test]
fn reconnect_can_be_disabled() {
    let fake = fake_with(|_| {});
    let mut c = driver_cfg(&fake);
    c.reconnect_attempts = 0;
    let robot = UrRobot::connect(c).unwrap();
    fake.inject(Fault::DropConnection);
    assert!(eventually(PATIENCE, || robot.joint_state().is_err()));
    assert!(matches!(
        robot.joint_state(),
        Err(RobotError::Disconnected { .. })
    ));
}

#[test]
fn stalled_stream_mid_move_times_out_and_arm_stopped() {
    let (fake, robot, err, _) = fail_mid_move(Fault::StallStream);
    assert!(matches!(err, RobotError::Timeout { .. }), "{err:?}");
    assert!(err.to_string().contains("stalled"), "{err}");
    assert!(fake.arm_state().q[0] < 1.4);
    assert!(matches!(
        robot.joint_state(),
        Err(RobotError::Timeout { .. })
    ));
    fake.clear_faults();
    assert!(
        eventually(PATIENCE, || robot.joint_state().is_ok()),
        "stream resumes after the stall"
    );
}

#[test]
fn not_in_remote_control_is_rejected_with_instructions() {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    fake.inject(Fault::NotInRemote);
    let err = robot.move_joints(&target(), &fast()).unwrap_err();
    match &err {
        RobotError::Rejected { reason } => {
            assert!(reason.contains("not in remote control mode"), "{reason}");
            assert!(reason.contains("Remote"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    assert!(fake.programs().is_empty());
    assert_eq!(robot.status().unwrap().remote_control, Some(false));
}

#[test]
fn not_in_remote_without_dashboard_check_fails_within_start_timeout() {
    let fake = fake_with(|_| {});
    let mut cfg = driver_cfg(&fake);
    cfg.check_remote_control = false;
    cfg.program_start_timeout = Duration::from_millis(500);
    let robot = UrRobot::connect(cfg).unwrap();
    fake.inject(Fault::NotInRemote);
    let t0 = Instant::now();
    let err = robot.move_joints(&target(), &fast()).unwrap_err();
    assert!(matches!(err, RobotError::Rejected { .. }), "{err:?}");
    // The 0.5 s program start timeout, not the 10 s settle timeout.
    assert!(t0.elapsed() < Duration::from_secs(8));
    assert!(!fake.arm_state().moving);
}

#[test]
fn stop_from_another_thread_aborts_a_blocking_move() {
    let fake = fake_with(|_| {});
    let robot = Arc::new(connect(&fake));
    let (t, lim) = long_move();
    let r2 = robot.clone();
    let mover = std::thread::spawn(move || r2.move_joints(&t, &lim));
    // Wait until the arm is on its way, then stop it.
    assert!(
        eventually(PATIENCE, || fake.arm_state().q[0] > Q0[0] + 0.05),
        "the arm never moved: {:?}",
        fake.arm_state()
    );
    robot.stop().unwrap();
    let res = mover.join().unwrap();
    assert!(matches!(res, Err(RobotError::Aborted { .. })), "{res:?}");
    assert_arm_stops(&fake);
    // Stopped short of the 1.5 rad target.
    assert!(fake.arm_state().q[0] < 1.0);
}

#[test]
fn unpowered_arm_is_rejected_until_powered_via_dashboard() {
    let fake = fake_with(|c| c.powered = false);
    let robot = connect(&fake);
    assert_eq!(robot.status().unwrap().mode, RobotMode::PowerOff);
    let err = robot.move_joints(&target(), &fast()).unwrap_err();
    assert!(
        matches!(&err, RobotError::Rejected { reason } if reason.contains("POWER_OFF")),
        "{err:?}"
    );
    robot.power_on_and_release_brakes().unwrap();
    assert!(eventually(PATIENCE, || {
        robot.status().is_ok_and(|s| s.mode == RobotMode::Idle)
    }));
    robot.move_joints(&target(), &fast()).unwrap();
}

#[test]
fn settle_timeout_is_reported_and_arm_stopped() {
    let fake = fake_with(|_| {});
    let robot = connect(&fake);
    let (t, _) = long_move();
    let lim = MotionLimits {
        speed_fraction: 0.3,
        settle_timeout: Duration::from_millis(300),
        ..fast()
    };
    let err = robot.move_joints(&t, &lim).unwrap_err();
    assert!(matches!(err, RobotError::Timeout { .. }), "{err:?}");
    assert_arm_stops(&fake);
    assert_stopj_arrives(&fake);
}

#[test]
fn dashboard_lines() {
    let fake = fake_with(|_| {});
    let mut d =
        DashboardClient::connect(("127.0.0.1", fake.dashboard_port()), Duration::from_secs(2))
            .unwrap();
    assert_eq!(d.greeting, "Connected: Universal Robots Dashboard Server");
    assert!(d.is_in_remote_control().unwrap());
    assert_eq!(d.robot_mode().unwrap(), "RUNNING");
    assert_eq!(d.safety_status().unwrap(), "NORMAL");
    assert!(
        d.command("PolyscopeVersion")
            .unwrap()
            .starts_with("URSoftware 5.11.1")
    );
    assert!(
        d.command("bogus")
            .unwrap()
            .starts_with("could not understand")
    );
    fake.inject(Fault::NotInRemote);
    assert!(!d.is_in_remote_control().unwrap());
    assert!(matches!(d.power_on(), Err(RobotError::Rejected { .. })));
}

#[test]
fn rtde_unknown_variable_and_trailing_comma() {
    let fake = fake_with(|_| {});
    let mut c =
        RtdeClient::connect(("127.0.0.1", fake.rtde_port()), Duration::from_secs(2)).unwrap();
    let err = c
        .setup_outputs(&["actual_q", "no_such_variable"], 125.0)
        .unwrap_err();
    assert!(
        matches!(&err, RobotError::Rejected { reason } if reason.contains("no_such_variable")),
        "{err:?}"
    );
    assert!(
        c.start().is_err(),
        "start without a valid recipe must be refused"
    );

    // Raw bytes as SDU's ur_rtde sends them: a trailing comma after the last name.
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", fake.rtde_port())).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut pkt = codec::encode_client(&ClientPacket::RequestProtocolVersion(2)).unwrap();
    let mut setup = vec![0, 0, b'O'];
    setup.extend_from_slice(&125.0f64.to_be_bytes());
    setup.extend_from_slice(b"timestamp,actual_q,");
    let n = setup.len() as u16;
    setup[..2].copy_from_slice(&n.to_be_bytes());
    pkt.extend_from_slice(&setup);
    pkt.extend_from_slice(&codec::encode_client(&ClientPacket::Start).unwrap());
    s.write_all(&pkt).unwrap();
    let mut f = Framer::new();
    let mut got = Vec::new();
    let mut buf = [0u8; 1024];
    while got.len() < 4 {
        let n = s.read(&mut buf).unwrap();
        assert!(n > 0);
        f.push(&buf[..n]);
        while let Some((k, p)) = f.next_packet().unwrap() {
            got.push(codec::decode_server(k, &p).unwrap());
        }
    }
    assert_eq!(got[0], ServerPacket::ProtocolVersionAccepted(true));
    assert_eq!(
        got[1],
        ServerPacket::SetupOutputsReply {
            recipe_id: 1,
            types: vec!["DOUBLE".into(), "VECTOR6D".into()]
        }
    );
    assert_eq!(got[2], ServerPacket::StartAccepted(true));
    let ServerPacket::Data {
        recipe_id: 1,
        payload,
    } = &got[3]
    else {
        panic!("{:?}", got[3])
    };
    assert_eq!(payload.len(), 8 + 48);
}

#[test]
fn stream_frequency_follows_recipe() {
    let fake = fake_with(|c| c.controller_version = (3, 15, 7, 106_331));
    let mut c =
        RtdeClient::connect(("127.0.0.1", fake.rtde_port()), Duration::from_secs(2)).unwrap();
    assert!(!c.controller_version().is_e_series());
    // CB3 tops out at 125 Hz.
    assert!(c.setup_outputs(&["timestamp"], 500.0).is_err());
    c.setup_outputs(&["timestamp"], 100.0).unwrap();
    c.start().unwrap();
    let stamps = timestamps(&mut c, 50);
    // The controller's clock: a 10 ms period between most packages (a starved sender
    // skips some, as a real controller does, which moves the mean, not the median).
    let mut dt: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    dt.sort_by(f64::total_cmp);
    let median = dt[dt.len() / 2];
    assert!((median - 0.01).abs() < 0.002, "median period {median}");
    assert_rate_at_most(&stamps, 100.0);
    c.pause().unwrap();
}

/// The controller timestamps of the next `n` data packages of a started recipe whose
/// first output is `timestamp`; checks they never go back.
fn timestamps(c: &mut RtdeClient, n: usize) -> Vec<f64> {
    let t0 = Instant::now();
    let mut stamps = Vec::new();
    while stamps.len() < n {
        assert!(t0.elapsed() < PATIENCE, "{} packages", stamps.len());
        if let armcal::hardware::ur::rtde::Incoming::Data(v) = c.read().unwrap()
            && let codec::Value::Double(t) = v[0]
        {
            stamps.push(t);
        }
    }
    assert!(stamps.windows(2).all(|w| w[1] >= w[0]), "{stamps:?}");
    stamps
}

/// The packages never come faster than `hz` (the schedule is absolute: a late package
/// is followed by at most one catching up).
fn assert_rate_at_most(stamps: &[f64], hz: f64) {
    let span = stamps[stamps.len() - 1] - stamps[0];
    assert!(
        (stamps.len() - 1) as f64 <= span * hz * 1.05 + 2.0,
        "{} packages in {span} s",
        stamps.len()
    );
}

#[test]
fn fake_shuts_down_cleanly_and_frees_ports() {
    let mut fake = fake_with(|_| {});
    let port = fake.rtde_port();
    let robot = connect(&fake);
    fake.shutdown();
    // The driver notices.
    assert!(eventually(PATIENCE, || matches!(
        robot.joint_state(),
        Err(RobotError::Disconnected { .. }) | Err(RobotError::Timeout { .. })
    )));
    // The port can be bound again.
    let mut cfg = FakeUrConfig::new(Q0, toy_fk());
    cfg.rtde_port = port;
    let _again = FakeUr::start(cfg).expect("rebind the same port after shutdown");
    let _ = JointLimits::ur_e_series();
}

#[test]
fn connect_failures_are_typed_and_bounded() {
    // Nothing listening: Disconnected at once.
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let mut cfg = UrConfig::new("127.0.0.1", "ur5e");
    cfg.rtde_port = port;
    cfg.io_timeout = Duration::from_millis(300);
    assert!(matches!(
        UrRobot::connect(cfg.clone()),
        Err(RobotError::Disconnected { .. })
    ));

    // A server that accepts but never answers: Timeout within the I/O timeout.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    cfg.rtde_port = silent.local_addr().unwrap().port();
    let t0 = Instant::now();
    let r = UrRobot::connect(cfg.clone());
    assert!(
        matches!(r, Err(RobotError::Timeout { .. })),
        "{:?}",
        r.err()
    );
    assert!(t0.elapsed() < Duration::from_secs(8), "not a hang");

    // A server that answers garbage: Protocol error, no panic.
    let garbage = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    cfg.rtde_port = garbage.local_addr().unwrap().port();
    let th = std::thread::spawn(move || {
        use std::io::Write;
        let (mut s, _) = garbage.accept().unwrap();
        let _ = s.write_all(&[0, 1, 0xFF, 0xFF, 0xFF]);
        std::thread::sleep(Duration::from_millis(300));
    });
    let r = UrRobot::connect(cfg);
    assert!(
        matches!(r, Err(RobotError::Protocol { .. })),
        "{:?}",
        r.err()
    );
    th.join().unwrap();
}

#[test]
fn rtde_text_messages_both_ways() {
    let fake = fake_with(|_| {});
    let mut c =
        RtdeClient::connect(("127.0.0.1", fake.rtde_port()), Duration::from_secs(2)).unwrap();
    // An out-of-range frequency is refused with an error text message from the controller.
    assert!(c.setup_outputs(&["timestamp"], 1000.0).is_err());
    assert!(
        c.pending_text
            .iter()
            .any(|(m, src, level)| m.contains("frequency") && src == "RTDE" && *level == 1),
        "{:?}",
        c.pending_text
    );
    // A client text message reaches the controller.
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(("127.0.0.1", fake.rtde_port())).unwrap();
    let msg = ClientPacket::TextMessage {
        message: "hello".into(),
        source: "armcal".into(),
        level: 3,
    };
    s.write_all(&codec::encode_client(&msg).unwrap()).unwrap();
    assert!(eventually(PATIENCE, || !fake.client_messages().is_empty()));
    assert_eq!(
        fake.client_messages(),
        vec!["[3] armcal: hello".to_string()]
    );
}

#[test]
fn e_series_streams_at_500_hz() {
    let fake = fake_with(|_| {});
    let mut c =
        RtdeClient::connect(("127.0.0.1", fake.rtde_port()), Duration::from_secs(2)).unwrap();
    c.setup_outputs(&["timestamp", "actual_q"], 500.0).unwrap();
    c.start().unwrap();
    let stamps = timestamps(&mut c, 250);
    // 500 Hz on the controller's clock; a starved sender skips packages, so only the
    // upper bound is tight, and half the rate still tells 500 Hz from CB3's 125 Hz.
    assert_rate_at_most(&stamps, 500.0);
    let span = stamps[stamps.len() - 1] - stamps[0];
    let hz = (stamps.len() - 1) as f64 / span;
    assert!(hz > 250.0, "{hz} Hz");
}

#[test]
fn cb3_controller_uses_125_hz_and_skips_the_remote_check() {
    let fake = fake_with(|c| c.controller_version = (3, 15, 7, 106_331));
    let robot = connect(&fake);
    assert_eq!(robot.controller_version().major, 3);
    // CB3 has no remote-control query: None, and moves are not blocked by it.
    assert_eq!(robot.status().unwrap().remote_control, None);
    let r = robot.move_joints(&target(), &fast()).unwrap();
    assert!(r.max_joint_error <= 1e-3);
}

/// The fake controller reports a calibrated table; armcal reads it as its nominal model,
/// from the controller and from the same deltas in a calibration.conf.
#[test]
fn factory_kinematics_from_the_controller_become_the_nominal_model() {
    use armcal::config::ArmcalConfig;
    use armcal::export::ur::{dh_fk, kinematics_info_of, nominal_dh, parse_ur_calibration_conf};
    use armcal::hardware::ur::nominal::{NominalError, nominal_model};
    use armcal::hardware::ur::primary::PrimaryError;
    use armcal::kinematics::{RobotModel, fk};
    let conf = "[mounting]\n\
        delta_theta = [ 2.1e-05, -0.3201, 0.6672, -0.3470, 4.2e-05, -1.1e-05]\n\
        delta_a = [ 0.000197, 0.0177, 0.00178, 4.27e-05, 0.000106, 0]\n\
        delta_d = [ 0.000113, 27.61, -44.33, 16.72, -5.1e-05, 0.00023]\n\
        delta_alpha = [ 0.000311, 0.00074, 0.00431, -0.000232, 0.000291, 0]\n";
    let model = RobotModel::load("ur5e").unwrap();
    let dh = parse_ur_calibration_conf(conf)
        .unwrap()
        .effective(&nominal_dh(&model).unwrap())
        .unwrap();
    let fake = fake_with(|c| c.kinematics_info = Some(kinematics_info_of(&dh, 2).unwrap()));
    let toml = format!(
        "[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nprimary_port = {}\nnominal = \"controller\"\n",
        fake.primary_port()
    );
    let cfg = ArmcalConfig::from_toml_str(&toml, "t.toml").unwrap();
    let from_controller = nominal_model(&cfg.nominal_spec().unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    for i in 0..100 {
        let q: Vec<f64> = (0..6)
            .map(|j| ((i * 7 + j * 3) as f64 * 0.37).sin() * 3.0)
            .collect();
        let a = dh_fk(&dh, &q).unwrap().to_homogeneous();
        let b = fk(&from_controller.nominal, &q).unwrap().to_homogeneous();
        worst = worst.max((a - b).abs().max());
    }
    // The table's own rounding: d of tens of metres cancels in the DH product.
    assert!(worst < 1e-12, "FK of the read model differs by {worst:e}");
    assert_eq!(from_controller.limits, model.limits);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calibration.conf");
    std::fs::write(&path, conf).unwrap();
    let toml = format!(
        "[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nnominal = \"calibration_conf\"\ncalibration_conf = {:?}\n",
        path.to_str().unwrap()
    );
    let cfg = ArmcalConfig::from_toml_str(&toml, "t.toml").unwrap();
    assert_eq!(
        nominal_model(&cfg.nominal_spec().unwrap()).unwrap().nominal,
        from_controller.nominal
    );

    // A controller that sends no KinematicsInfo: a typed timeout, not a hang.
    let silent = fake_with(|_| {});
    let toml = format!(
        "[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nprimary_port = {}\nnominal = \"controller\"\n",
        silent.primary_port()
    );
    let cfg = ArmcalConfig::from_toml_str(&toml, "t.toml").unwrap();
    let t0 = Instant::now();
    let e = nominal_model(&cfg.nominal_spec().unwrap()).unwrap_err();
    assert!(
        matches!(
            e,
            NominalError::Kinematics {
                source: PrimaryError::Timeout { messages: 1.., .. },
                ..
            }
        ),
        "{e}"
    );
    // The 5 s read timeout, not a hang.
    assert!(t0.elapsed() < Duration::from_secs(20));
}

#[test]
fn fake_binds_on_a_chosen_loopback_address() {
    // Any 127.0.0.0/8 address is local on Linux; .1 is where every other fake listens.
    let ip = std::net::IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 77));
    let fake = fake_with(|c| c.bind_address = ip);
    let mut cfg = driver_cfg(&fake);
    cfg.host = ip.to_string();
    let robot = UrRobot::connect(cfg).expect("connect on the chosen address");
    assert_eq!(robot.joint_state().unwrap().positions, Q0.to_vec());
    // The same port on 127.0.0.1 is not this fake (refused, or someone else's socket);
    // a while for an accept that should not come.
    let _probe = std::net::TcpStream::connect(("127.0.0.1", fake.rtde_port()));
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        fake.rtde_clients(),
        1,
        "the fake also accepted on 127.0.0.1"
    );

    // A taken address:port is a typed bind error naming the address.
    let e = match FakeUr::start({
        let mut c = FakeUrConfig::new(Q0, toy_fk());
        c.bind_address = ip;
        c.rtde_port = fake.rtde_port();
        c
    }) {
        Err(e) => e,
        Ok(_) => panic!("second bind of the same address and port succeeded"),
    };
    assert!(e.to_string().contains("127.0.0.77"), "{e}");
}

/// Programs run in the order their connections reached the secondary interface, as on
/// a controller: a `movej` whose connection came second waits for the first one's
/// `stopj` (the driver's pending stop after a reconnect, then the next move; run by
/// two threads of the fake, the stop could land after the move started and abort it).
#[test]
fn fake_runs_script_connections_in_arrival_order() {
    use std::io::Write;
    let fake = fake_with(|_| {});
    let addr = ("127.0.0.1", fake.script_port());
    // Connected (in the kernel's accept queue, which is first in, first out) before the
    // second.
    let mut first = std::net::TcpStream::connect(addr).unwrap();
    let mut second = std::net::TcpStream::connect(addr).unwrap();
    let mut t = Q0;
    t[0] += 0.5;
    let movej = format!(
        "def move():\n  movej([{}], a=1.0, v=1.0)\nend\n",
        t.map(|v| v.to_string()).join(", ")
    );
    second.write_all(movej.as_bytes()).unwrap();
    second.shutdown(std::net::Shutdown::Write).unwrap();
    // A while for a program that should not run yet; short, as the fake waits for an
    // earlier connection for 1 s at most.
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        fake.programs().is_empty() && !fake.arm_state().moving,
        "the second connection's program waits for the first"
    );
    first
        .write_all(b"def stop():\n  stopj(20.0)\nend\n")
        .unwrap();
    first.shutdown(std::net::Shutdown::Write).unwrap();
    assert!(
        eventually(PATIENCE, || fake.programs().len() >= 2),
        "{:?}",
        fake.programs()
    );
    let p = fake.programs();
    assert!(p[0].contains("stopj") && p[1].contains("movej"), "{p:?}");
    // The move is not cancelled by the earlier stop: it gets to its target.
    assert!(
        eventually(PATIENCE, || (fake.arm_state().q[0] - t[0]).abs() < 1e-6),
        "{:?}",
        fake.arm_state()
    );
}
