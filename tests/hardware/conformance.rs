//! The hardware conformance suite (`armcal::hardware::conformance`) run against every
//! implementation: the UR client on the fake controller (loopback, random ports), the
//! replay camera, and the simulated cell.

use std::path::Path;
use std::time::Duration;

use armcal::hardware::JointLimits;
use armcal::hardware::conformance::{self, FaultHooks, MidMoveFault};
use armcal::hardware::replay::{EndBehaviour, ReplayCamera};
use armcal::hardware::sim::{SimCell, SimFault, SimOptions};
use armcal::hardware::ur::{FakeUrHandle, Fault, UrRobot};
use armcal::sim::WorldOptions;

use crate::common::ur::{driver_cfg, fake_with};

fn fake() -> FakeUrHandle {
    fake_with(|_| {})
}

/// The driver on `fake`, giving up after two reconnect attempts.
fn connect(fake: &FakeUrHandle) -> UrRobot {
    let mut c = driver_cfg(fake);
    c.reconnect_attempts = 2;
    UrRobot::connect(c).expect("connect to fake UR")
}

#[test]
fn ur_on_fake_basic() {
    let f = fake();
    conformance::robot_basic(&connect(&f), &JointLimits::ur_e_series()).unwrap();
}

#[test]
fn ur_on_fake_rejects_out_of_limits() {
    let f = fake();
    conformance::robot_rejects_out_of_limits(&connect(&f), &JointLimits::ur_e_series()).unwrap();
    assert!(f.programs().is_empty(), "nothing may reach the controller");
}

#[test]
fn ur_on_fake_stop_from_other_thread() {
    let f = fake();
    conformance::robot_stop_from_other_thread(&connect(&f), &JointLimits::ur_e_series()).unwrap();
}

#[test]
fn ur_on_fake_faults_mid_move() {
    for (fault, kind) in [
        (Fault::ProtectiveStop, MidMoveFault::ProtectiveStop),
        // The driver reconnects after a plain drop; an unreachable controller keeps
        // failing with the typed error until it is back.
        (Fault::Unreachable, MidMoveFault::Disconnect),
        (Fault::StallStream, MidMoveFault::StalledStream),
    ] {
        let f = fake();
        let robot = connect(&f);
        let hooks = FaultHooks {
            arm: &|| f.inject_mid_move(fault),
            arm_still: &|| !f.arm_state().moving,
            clear: &|| f.clear_faults(),
        };
        conformance::robot_fault_mid_move(&robot, &JointLimits::ur_e_series(), kind, &hooks)
            .unwrap_or_else(|e| panic!("{fault:?}: {e}"));
    }
}

#[test]
fn replay_camera_fresh_frames() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/hardware/replay_small");
    let cam = ReplayCamera::open(dir, EndBehaviour::Loop).unwrap();
    conformance::camera_fresh_frames(&cam, 5).unwrap();
}

/// A real camera: `ARMCAL_V4L2_DEVICE=/dev/videoN` (or `auto` for a RealSense D435)
/// `cargo test --test hardware -- --ignored v4l2`. Ignored by default: CI has no
/// camera, and a container cannot load the `vivid` virtual driver.
#[cfg(feature = "v4l2")]
#[test]
#[ignore = "needs a V4L2 camera named by ARMCAL_V4L2_DEVICE"]
fn v4l2_camera_fresh_frames() {
    use armcal::hardware::v4l2::{DeviceSelector, V4l2Camera, V4l2Options};
    let dev = std::env::var("ARMCAL_V4L2_DEVICE")
        .expect("set ARMCAL_V4L2_DEVICE to a /dev/videoN capture node or to auto");
    let device = match dev.as_str() {
        "auto" => DeviceSelector::RealSense { serial: None },
        path => DeviceSelector::Path(path.into()),
    };
    let cam = V4l2Camera::open(&V4l2Options::new(device)).unwrap();
    eprintln!(
        "{} ({}): {:?}",
        cam.path().display(),
        cam.card(),
        cam.mode()
    );
    conformance::camera_fresh_frames(&cam, 10).unwrap();
}

fn sim(scale: f64) -> SimCell {
    let world = WorldOptions {
        placements: 2,
        image: armcal::dataset::ImageSize {
            width: 320,
            height: 180,
        },
        ..Default::default()
    };
    let opts = SimOptions {
        time_scale: scale,
        stream_timeout: Duration::from_millis(200),
        depth: true,
        ..SimOptions::default()
    };
    SimCell::from_world_options(&world, 11, opts).unwrap()
}

#[test]
fn sim_cell_conformance() {
    for scale in [0.0, 0.05] {
        let c = sim(scale);
        let lim = c.joint_limits();
        conformance::robot_basic(&c.robot(), &lim).unwrap();
        conformance::robot_rejects_out_of_limits(&c.robot(), &lim).unwrap();
        conformance::camera_fresh_frames(&c.camera(), 3).unwrap();
    }
    let c = sim(0.5);
    conformance::robot_stop_from_other_thread(&c.robot(), &c.joint_limits()).unwrap();
}

#[test]
fn sim_cell_faults_mid_move() {
    for (fault, kind) in [
        (SimFault::ProtectiveStop, MidMoveFault::ProtectiveStop),
        (SimFault::Disconnect, MidMoveFault::Disconnect),
        (SimFault::StallStream, MidMoveFault::StalledStream),
    ] {
        let c = sim(0.1);
        let f = c.faults();
        let hooks = FaultHooks {
            arm: &|| f.inject_mid_move(fault),
            arm_still: &|| !f.arm_state().moving,
            clear: &|| f.clear(),
        };
        conformance::robot_fault_mid_move(&c.robot(), &c.joint_limits(), kind, &hooks)
            .unwrap_or_else(|e| panic!("{fault:?}: {e}"));
    }
}
