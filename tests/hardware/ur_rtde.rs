//! The ur_rtde C++ library's receive interface (feature `ur-rtde`) against the fake UR
//! controller. ur_rtde always dials port 30004, so every test's fake listens on its own
//! 127.77.x.y address. Figures (connect, read, detection and reconnect times) are
//! printed; run with `--nocapture` to see them.
#![cfg(feature = "ur-rtde")]

use std::net::{IpAddr, Ipv4Addr};
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use armcal::hardware::robot::{
    MotionLimits, Robot, RobotError, RobotMode, SafetyState, rotvec_from_pose,
};
use armcal::hardware::ur::ffi::{RECEIVE_VARIABLES, UR_RTDE_PORT, UrRtdeReceive};
use armcal::hardware::ur::{
    FakeUr, FakeUrConfig, FakeUrError, FakeUrHandle, Fault, UrConfig, UrRobot, robot_mode,
    runtime_state, safety_mode,
};

use crate::common::PATIENCE;
use crate::common::ur::{Q0, toy_fk};

static NEXT_HOST: AtomicU8 = AtomicU8::new(2);

/// A fake whose RTDE server listens on 127.77.P.N:30004 (P from the process id, N per
/// test), other ports random; returns it and the host string.
fn fake_on_rtde_port() -> (FakeUrHandle, String) {
    let p = (std::process::id() % 256) as u8;
    loop {
        let n = NEXT_HOST.fetch_add(1, Ordering::SeqCst);
        assert!(
            n < 250,
            "no free 127.77.{p}.x address for port {UR_RTDE_PORT}"
        );
        let ip = IpAddr::V4(Ipv4Addr::new(127, 77, p, n));
        let mut cfg = FakeUrConfig::new(Q0, toy_fk());
        cfg.bind_address = ip;
        cfg.rtde_port = UR_RTDE_PORT;
        match FakeUr::start(cfg) {
            Ok(f) => return (f, ip.to_string()),
            Err(FakeUrError::Bind { .. }) => continue, // taken by another run: next address
            Err(e) => panic!("{e}"),
        }
    }
}

fn connect(host: &str) -> UrRtdeReceive {
    let t0 = Instant::now();
    let r = UrRtdeReceive::connect(host, None, RECEIVE_VARIABLES).expect("ur_rtde connect");
    eprintln!(
        "ur_rtde connect (handshake + first package): {:?}",
        t0.elapsed()
    );
    r
}

/// Poll `f` every millisecond until it is true; the time it took, or None after `limit`.
fn wait_for(limit: Duration, mut f: impl FnMut() -> bool) -> Option<Duration> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if f() {
            return Some(t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

fn assert_close(a: &[f64; 6], b: &[f64; 6], tol: f64, what: &str) {
    for i in 0..6 {
        assert!((a[i] - b[i]).abs() <= tol, "{what}: {a:?} vs {b:?}");
    }
}

#[test]
fn receive_interface_reads_what_the_fake_reports() {
    let (fake, host) = fake_on_rtde_port();
    let rtde = connect(&host);
    assert!(rtde.is_connected());
    assert_eq!(fake.rtde_clients(), 1);

    let state = fake.arm_state();
    assert_eq!(rtde.actual_q().unwrap(), state.q);
    assert_eq!(rtde.actual_qd().unwrap(), [0.0; 6]);
    let expect_pose = rotvec_from_pose(&(toy_fk())(&state.q));
    assert_close(
        &rtde.actual_tcp_pose().unwrap(),
        &expect_pose,
        1e-12,
        "TCP pose",
    );
    assert_eq!(rtde.robot_mode().unwrap(), robot_mode::RUNNING);
    assert_eq!(rtde.safety_mode().unwrap(), safety_mode::NORMAL);
    assert_eq!(rtde.runtime_state().unwrap(), runtime_state::STOPPED);
    assert_eq!(rtde.mode().unwrap(), RobotMode::Idle);
    assert_eq!(rtde.safety().unwrap(), SafetyState::Normal);
    let t1 = rtde.timestamp().unwrap();
    assert!(
        wait_for(PATIENCE, || rtde.timestamp().unwrap() > t1 + 0.03).is_some(),
        "timestamps advance with the stream: {t1} then {}",
        rtde.timestamp().unwrap()
    );

    // Cost of one read through the binding (a mutex and a copy in ur_rtde).
    let n = 10_000;
    let t0 = Instant::now();
    for _ in 0..n {
        rtde.actual_q().unwrap();
    }
    eprintln!("ur_rtde actual_q(): {:?} per call", t0.elapsed() / n);

    // The native driver moves the arm (URScript on the fake's script port) while
    // ur_rtde watches over its own RTDE connection.
    let mut cfg = UrConfig::new(&host, "ur5e");
    cfg.rtde_port = fake.rtde_port();
    cfg.script_port = fake.script_port();
    cfg.dashboard_port = fake.dashboard_port();
    let robot = UrRobot::connect(cfg).expect("native driver on the same fake");
    assert_eq!(fake.rtde_clients(), 2);
    let target = [0.4, -1.0, 1.2, -0.5, 0.3, -0.2];
    let limits = MotionLimits {
        speed_fraction: 0.5,
        acceleration_fraction: 1.0,
        velocity_tolerance: 1e-2,
        settle_timeout: Duration::from_secs(10),
        ..MotionLimits::default()
    };
    std::thread::scope(|s| {
        let mover = s.spawn(|| robot.move_joints(&target, &limits));
        let playing = wait_for(PATIENCE, || {
            rtde.runtime_state().unwrap() == runtime_state::PLAYING
        });
        assert!(playing.is_some(), "ur_rtde never saw the program playing");
        assert_eq!(rtde.mode().unwrap(), RobotMode::Running);
        let moving = wait_for(PATIENCE, || {
            rtde.actual_qd().unwrap().iter().any(|v| v.abs() > 1e-3)
        });
        assert!(moving.is_some(), "ur_rtde never saw the joints move");
        mover.join().unwrap().expect("move");
    });
    assert!(
        wait_for(PATIENCE, || !fake.arm_state().moving).is_some(),
        "fake arm still moving"
    );
    // Stopped: ur_rtde's latest package comes to match the fake's state (2 ms at 500 Hz).
    let caught_up = wait_for(PATIENCE, || {
        rtde.actual_q().unwrap() == fake.arm_state().q && rtde.actual_qd().unwrap() == [0.0; 6]
    });
    assert!(caught_up.is_some(), "ur_rtde never caught up with the fake");
    let state = fake.arm_state();
    assert_close(&state.q, &target, 1e-9, "fake at target");
    assert_eq!(rtde.actual_q().unwrap(), state.q);
    assert_eq!(rtde.actual_qd().unwrap(), [0.0; 6]);
    let expect_pose = rotvec_from_pose(&(toy_fk())(&state.q));
    assert_close(
        &rtde.actual_tcp_pose().unwrap(),
        &expect_pose,
        1e-12,
        "TCP pose at target",
    );
    assert_eq!(rtde.runtime_state().unwrap(), runtime_state::STOPPED);

    let t0 = Instant::now();
    drop(rtde);
    eprintln!("ur_rtde drop (disconnect): {:?}", t0.elapsed());
    assert!(
        wait_for(PATIENCE, || fake.rtde_clients() == 1).is_some(),
        "ur_rtde's connection still open after drop"
    );
}

#[test]
fn receive_interface_survives_a_dropped_connection() {
    let (mut fake, host) = fake_on_rtde_port();
    let mut rtde = connect(&host);

    fake.inject(Fault::DropConnection);
    let seen = wait_for(PATIENCE, || !rtde.is_connected())
        .expect("ur_rtde did not notice the dropped connection");
    eprintln!("ur_rtde noticed the dropped connection after {seen:?}");
    // No stale values once the connection is gone.
    assert!(
        matches!(rtde.actual_q(), Err(RobotError::Disconnected { .. })),
        "{:?}",
        rtde.actual_q()
    );
    assert!(matches!(
        rtde.safety_mode(),
        Err(RobotError::Disconnected { .. })
    ));

    let t0 = Instant::now();
    rtde.reconnect().expect("reconnect after a drop");
    eprintln!("ur_rtde reconnect after a drop: {:?}", t0.elapsed());
    assert!(rtde.is_connected());
    assert_eq!(rtde.actual_q().unwrap(), fake.arm_state().q);
    assert_eq!(fake.rtde_clients(), 1);

    // An explicit disconnect, then reconnect.
    rtde.disconnect().unwrap();
    assert!(!rtde.is_connected());
    assert!(matches!(
        rtde.timestamp(),
        Err(RobotError::Disconnected { .. })
    ));
    let t0 = Instant::now();
    rtde.reconnect().unwrap();
    eprintln!("ur_rtde reconnect after disconnect(): {:?}", t0.elapsed());
    assert_eq!(rtde.actual_q().unwrap(), fake.arm_state().q);

    // While the controller refuses RTDE clients, reconnect fails typed, then recovers.
    fake.inject(Fault::Unreachable);
    assert!(wait_for(PATIENCE, || !rtde.is_connected()).is_some());
    match rtde.reconnect() {
        Err(RobotError::Disconnected { what }) => assert!(what.contains("ur_rtde"), "{what}"),
        other => panic!("reconnect to an unreachable controller: {other:?}"),
    }
    assert!(!rtde.is_connected());
    assert!(matches!(
        rtde.actual_q(),
        Err(RobotError::Disconnected { .. })
    ));
    fake.clear_faults();
    rtde.reconnect()
        .expect("reconnect once the controller is back");
    assert_eq!(rtde.actual_q().unwrap(), fake.arm_state().q);

    // The controller going away entirely.
    fake.shutdown();
    assert!(wait_for(PATIENCE, || !rtde.is_connected()).is_some());
    assert!(matches!(
        rtde.reconnect(),
        Err(RobotError::Disconnected { .. })
    ));
}

#[test]
fn receive_interface_reports_a_protective_stop() {
    let (fake, host) = fake_on_rtde_port();
    let rtde = connect(&host);
    assert_eq!(rtde.safety().unwrap(), SafetyState::Normal);

    fake.inject(Fault::ProtectiveStop);
    let seen = wait_for(PATIENCE, || {
        rtde.safety_mode().unwrap() == safety_mode::PROTECTIVE_STOP
    })
    .expect("ur_rtde never reported the protective stop");
    eprintln!("ur_rtde saw the protective stop after {seen:?}");
    assert_eq!(fake.arm_state().safety_mode, safety_mode::PROTECTIVE_STOP);
    assert_eq!(rtde.safety().unwrap(), SafetyState::ProtectiveStop);
    assert_eq!(rtde.runtime_state().unwrap(), runtime_state::STOPPED);
    assert_eq!(rtde.actual_qd().unwrap(), [0.0; 6]);

    fake.clear_faults();
    assert!(
        wait_for(PATIENCE, || rtde.safety().unwrap() == SafetyState::Normal).is_some(),
        "safety mode did not return to normal"
    );
}

#[test]
fn receive_interface_recipes_and_refusals() {
    let (fake, host) = fake_on_rtde_port();

    // ur_rtde's default recipe (empty list: about 50 variables for a 5.11 controller)
    // at an explicit 125 Hz.
    let all = UrRtdeReceive::connect(&host, Some(125.0), &[]).expect("default recipe");
    assert_eq!(all.actual_q().unwrap(), fake.arm_state().q);
    assert_eq!(all.robot_mode().unwrap(), robot_mode::RUNNING);
    drop(all);

    // A variable the controller does not know: refused by the controller.
    match UrRtdeReceive::connect(&host, None, &["actual_q", "no_such_variable"]) {
        Err(RobotError::Rejected { reason }) => {
            assert!(reason.contains("no_such_variable"), "{reason}")
        }
        Err(e) => panic!("unknown variable: {e:?}"),
        Ok(_) => panic!("unknown variable accepted"),
    }

    // A getter for a variable outside the recipe.
    let q_only = UrRtdeReceive::connect(&host, None, &["timestamp", "actual_q"]).unwrap();
    assert_eq!(q_only.actual_q().unwrap(), fake.arm_state().q);
    match q_only.actual_tcp_pose() {
        Err(RobotError::InvalidRequest { what }) => {
            assert!(what.contains("actual_TCP_pose"), "{what}")
        }
        other => panic!("TCP pose outside the recipe: {other:?}"),
    }
    drop(q_only);

    // Arguments checked before anything reaches ur_rtde.
    for bad in [Some(0.0), Some(-5.0), Some(f64::NAN)] {
        assert!(matches!(
            UrRtdeReceive::connect(&host, bad, RECEIVE_VARIABLES),
            Err(RobotError::InvalidRequest { .. })
        ));
    }
    assert!(matches!(
        UrRtdeReceive::connect(&host, None, &["actual_q,actual_qd"]),
        Err(RobotError::InvalidRequest { .. })
    ));
    assert!(matches!(
        UrRtdeReceive::connect("127.0.0.1\0x", None, RECEIVE_VARIABLES),
        Err(RobotError::InvalidRequest { .. })
    ));

    // Nothing listening: a typed connection error, no hang.
    let t0 = Instant::now();
    match UrRtdeReceive::connect("127.77.255.254", None, RECEIVE_VARIABLES) {
        Err(RobotError::Disconnected { what }) => assert!(what.contains("30004"), "{what}"),
        Err(e) => panic!("nothing listening: {e:?}"),
        Ok(_) => panic!("connected to nothing"),
    }
    assert!(t0.elapsed() < Duration::from_secs(5));
}
