//! The Franka driver (`FrankaRobot`, through libfranka-rs) against the fake Franka
//! controller, over loopback: the shared conformance suite, each injected fault
//! surfacing as its typed error in bounded time with the arm left still, and the
//! CLI wiring. Needs feature `franka`:
//! `cargo test --features franka --test hardware franka::`.
//!
//! libfranka connects to port 1337 only, so every test's fake binds its own loopback
//! address (127.0.0.20, .21, ...).
#![cfg(feature = "franka")]

use std::net::IpAddr;
use std::process::Command;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use armcal::geometry::pose_to_rows;
use armcal::hardware::conformance::{self, FaultHooks, MidMoveFault};
use armcal::hardware::franka::fake::panda_limits;
use armcal::hardware::franka::{
    FakeFranka, FakeFrankaConfig, FakeFrankaHandle, Fault, FrankaConfig, FrankaRobot, Realtime,
};
use armcal::hardware::{JointLimits, MotionLimits, Robot, RobotError, RobotMode, SafetyState};
use armcal::kinematics::{RobotModel, fk};

use crate::common::{PATIENCE, eventually};

const HOME: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

static NEXT: AtomicU8 = AtomicU8::new(20);

/// A fake on a loopback address of its own, the flange from armcal's Panda model.
fn fake() -> FakeFrankaHandle {
    fake_with(|_| {})
}

fn fake_with(f: impl Fn(&mut FakeFrankaConfig)) -> FakeFrankaHandle {
    loop {
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        assert!(n < 250, "no free loopback address for a fake");
        let addr: IpAddr = format!("127.0.0.{n}").parse().unwrap();
        let model = RobotModel::load("panda").unwrap();
        let mut cfg = FakeFrankaConfig::new(
            addr,
            HOME,
            Box::new(move |q: &[f64]| pose_to_rows(&fk(&model.nominal, q).unwrap())),
        );
        // A loaded CI machine without real-time scheduling can miss a few cycles in a
        // row; the robot's own tolerance is not what these tests are about.
        cfg.max_missed_cycles = 100;
        f(&mut cfg);
        if let Ok(h) = FakeFranka::start(cfg) {
            return h;
        }
    }
}

fn driver_cfg(fake: &FakeFrankaHandle) -> FrankaConfig {
    let mut c = FrankaConfig::new(fake.address().to_string());
    c.realtime = Realtime::Ignore;
    c.reconnect_backoff = Duration::from_millis(100);
    c
}

fn connect(fake: &FakeFrankaHandle) -> FrankaRobot {
    FrankaRobot::connect(driver_cfg(fake)).expect("connect to the fake Franka")
}

fn limits() -> JointLimits {
    panda_limits()
}

/// A 1.2 rad move of joint 1 taking about 2 s (as the conformance suite's long move).
fn long_move() -> (Vec<f64>, MotionLimits) {
    let mut t = HOME.to_vec();
    t[0] += 1.2;
    let m = MotionLimits {
        speed_fraction: 0.6 / 2.175,
        acceleration_fraction: 1.0,
        joint_tolerance: 1e-3,
        velocity_tolerance: 1e-2,
        settle_timeout: Duration::from_secs(20),
        limit_margin: 0.05,
    };
    (t, m)
}

/// Waits for a fresh state, then clears a latched reflex through the driver.
fn recover_when_streaming(robot: &FrankaRobot) {
    assert!(
        eventually(PATIENCE, || robot.joint_state().is_ok()),
        "no state after clearing"
    );
    robot.recover().expect("error recovery");
}

#[test]
fn conformance_basic_and_limits() {
    let f = fake();
    let r = connect(&f);
    conformance::robot_basic(&r, &limits()).unwrap();
    conformance::robot_rejects_out_of_limits(&r, &limits()).unwrap();
    assert!(f.stats().protocol_errors.is_empty(), "{:?}", f.stats());
    assert!(f.stats().setters >= 3, "default behaviour not set");
}

#[test]
fn conformance_stop_from_other_thread() {
    let f = fake();
    let r = connect(&f);
    conformance::robot_stop_from_other_thread(&r, &limits()).unwrap();
    // A stop is a deceleration the controller accepts, not a reflex.
    assert_eq!(f.last_motion_errors(), Vec::<&str>::new());
}

#[test]
fn conformance_faults_mid_move() {
    for (fault, kind) in [
        (Fault::Reflex, MidMoveFault::ProtectiveStop),
        (Fault::Disconnect, MidMoveFault::Disconnect),
        (Fault::StalledStream, MidMoveFault::StalledStream),
    ] {
        let f = fake();
        let robot = connect(&f);
        // Clearing is the cause going away on the controller, then (a reflex being
        // latched on a Panda, and a stall mid-move ending in a communication reflex)
        // an error recovery, as an operator would run it.
        let clear = || {
            f.clear();
            if fault != Fault::Disconnect {
                recover_when_streaming(&robot);
            }
        };
        let hooks = FaultHooks {
            arm: &|| f.inject_mid_move(fault),
            arm_still: &|| f.arm_still(),
            clear: &clear,
        };
        conformance::robot_fault_mid_move(&robot, &limits(), kind, &hooks)
            .unwrap_or_else(|e| panic!("{fault:?}: {e}"));
    }
}

/// Each fault: typed error, how long after it fired, and the arm still.
#[test]
fn faults_surface_typed_within_bounds() {
    for fault in [
        Fault::Reflex,
        Fault::UserStop,
        Fault::Disconnect,
        Fault::StalledStream,
    ] {
        let f = fake();
        let robot = connect(&f);
        let (target, m) = long_move();
        f.inject_mid_move(fault);
        let res = robot.move_joints(&target, &m);
        let returned = Instant::now();
        let fired = f.fault_fired_at().expect("the fault never fired");
        let latency = returned.duration_since(fired);
        let typed = match fault {
            Fault::Reflex | Fault::UserStop => {
                matches!(&res, Err(RobotError::ProtectiveStop { .. }))
            }
            Fault::Disconnect => matches!(&res, Err(RobotError::Disconnected { .. })),
            Fault::StalledStream => matches!(&res, Err(RobotError::Timeout { .. })),
        };
        assert!(typed, "{fault:?}: {res:?}");
        // About 0.3 s (the stream timeout) measured; 3 s leaves a loaded machine room
        // and still tells a fault noticed from one that waited out the 20 s settle.
        assert!(
            latency < Duration::from_secs(3),
            "{fault:?} took {latency:?}"
        );
        let still_after = Instant::now();
        assert!(
            eventually(PATIENCE, || f.arm_still()),
            "{fault:?}: the arm is still moving"
        );
        let (q, _) = f.joints();
        assert!(
            (q[0] - target[0]).abs() > 0.1,
            "{fault:?}: reached the target"
        );
        eprintln!(
            "{fault:?}: surfaced {} ms after firing, arm still {} ms after that: {}",
            latency.as_millis(),
            still_after.elapsed().as_millis(),
            res.unwrap_err()
        );
        match fault {
            Fault::Reflex => {
                let st = robot.status().unwrap();
                assert_eq!(st.safety, SafetyState::ProtectiveStop);
                assert!(st.error.unwrap().contains("joint_reflex"));
                assert_eq!(f.last_motion_errors(), vec!["joint_reflex"]);
            }
            Fault::UserStop => {
                let st = robot.status().unwrap();
                assert_eq!(st.safety, SafetyState::SafeguardStop);
                // Held: the next move is refused with what to do.
                let e = robot.move_joints(&HOME, &m).unwrap_err();
                assert!(
                    matches!(&e, RobotError::Rejected { reason } if reason.contains("release")),
                    "{e:?}"
                );
                f.clear();
                assert!(eventually(PATIENCE, || {
                    robot
                        .status()
                        .is_ok_and(|s| s.safety == SafetyState::Normal)
                }));
                robot.move_joints(&HOME, &m).expect("move after release");
            }
            Fault::StalledStream => {
                assert_eq!(
                    f.last_motion_errors(),
                    vec!["communication_constraints_violation"]
                );
                f.clear();
            }
            Fault::Disconnect => f.clear(),
        }
    }
}

#[test]
fn guiding_mode_is_rejected_with_instructions() {
    let f = fake();
    let robot = connect(&f);
    f.set_guiding(true);
    assert!(eventually(PATIENCE, || {
        robot.status().is_ok_and(|s| s.mode == RobotMode::Backdrive)
    }));
    let mut t = HOME.to_vec();
    t[0] += 0.1;
    let e = robot.move_joints(&t, &MotionLimits::default()).unwrap_err();
    assert!(
        matches!(&e, RobotError::Rejected { reason } if reason.contains("guiding")),
        "{e:?}"
    );
    f.set_guiding(false);
    assert!(eventually(PATIENCE, || {
        robot.status().is_ok_and(|s| s.mode == RobotMode::Idle)
    }));
    robot.move_joints(&t, &MotionLimits::default()).unwrap();
}

#[test]
fn auto_recover_is_opt_in_and_reported() {
    let f = fake();
    let mut cfg = driver_cfg(&f);
    cfg.auto_recover = true;
    let robot = FrankaRobot::connect(cfg).unwrap();
    let (target, m) = long_move();
    f.inject_mid_move(Fault::Reflex);
    assert!(matches!(
        robot.move_joints(&target, &m),
        Err(RobotError::ProtectiveStop { .. })
    ));
    f.clear();
    assert_eq!(f.stats().recoveries, 0, "recovered without a move asking");
    robot
        .move_joints(&HOME, &m)
        .expect("move with auto_recover");
    assert_eq!(f.stats().recoveries, 1);
    let st = robot.status().unwrap();
    assert!(
        st.error
            .as_deref()
            .is_some_and(|e| e.contains("automatic error recovery")),
        "{st:?}"
    );
}

#[test]
fn flange_pose_is_the_flange_not_the_hand() {
    let f = fake();
    let robot = connect(&f);
    let model = RobotModel::load("panda").unwrap();
    let want = pose_to_rows(&fk(&model.nominal, &HOME).unwrap());
    let got = robot.flange_pose().unwrap();
    for i in 0..4 {
        for j in 0..4 {
            assert!((got[i][j] - want[i][j]).abs() < 1e-9, "{got:?} vs {want:?}");
        }
    }
}

#[test]
fn incompatible_version_and_absent_robot_fail_typed_and_bounded() {
    let f = fake_with(|c| c.version = 4);
    let e = FrankaRobot::connect(driver_cfg(&f)).err().unwrap();
    assert!(
        matches!(&e, RobotError::Protocol { what } if what.contains("version 4")),
        "{e:?}"
    );
    // Nothing on the address at all.
    let mut cfg = FrankaConfig::new("127.0.0.254");
    cfg.realtime = Realtime::Ignore;
    let t0 = Instant::now();
    let e = FrankaRobot::connect(cfg).err().unwrap();
    assert!(matches!(e, RobotError::Disconnected { .. }), "{e:?}");
    // Within the 5 s connect timeout and some: not a hang.
    assert!(t0.elapsed() < Duration::from_secs(15));
}

#[test]
fn cli_status_and_move_against_the_fake() {
    let f = fake();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("franka.toml");
    std::fs::write(
        &cfg,
        format!(
            "[robot]\nkind = \"franka\"\nhost = \"{}\"\nrealtime = \"ignore\"\nspeed_fraction = 0.5\nacceleration_fraction = 0.5\n",
            f.address()
        ),
    )
    .unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_armcal"))
            .args(args)
            .arg("--config")
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let st = run(&["robot", "status", "--json"]);
    assert_eq!(st["kind"], "franka");
    assert_eq!(st["robot"], "panda");
    assert_eq!(st["status"]["safety"], "Normal");
    let target = "0.2,-0.785,0,-2.356,0,1.571,0.785";
    let mv = run(&["robot", "move", "--joints", target, "--json"]);
    assert!(mv["report"]["max_joint_error"].as_f64().unwrap() < 1e-3);
    let (q, _) = f.joints();
    assert!((q[0] - 0.2).abs() < 1e-3, "{q:?}");
}
