//! Hardware layer: robot arms and cameras behind blocking traits.
//!
//! * [`robot`] — the [`Robot`](robot::Robot) trait, its types, errors and limit checks.
//! * [`camera`] — the [`Camera`](camera::Camera) trait and frame types.
//! * [`replay`] — a camera that replays a directory of images.
//! * [`decode`] — YUYV and MJPG frame decoding into RGB8.
//! * [`realsense`] — finding the RealSense D435 colour node in sysfs.
//! * [`v4l2`] — V4L2 capture (UVC cameras, the D435 colour stream): mode negotiation,
//!   freshness, exposure; the device layer needs feature `v4l2` (on by default).
//! * [`ur`] — Universal Robots native client (RTDE, URScript, dashboard) and a fake controller.
//! * `franka` — Franka Emika Panda through libfranka-rs (FCI, system version 4.x) and a fake
//!   controller speaking the same bytes; needs feature `franka` (off by default).
//! * [`sim`] — the simulated cell (the default hardware): robot and camera on the truth world.
//! * [`conformance`] — one behaviour suite every `Robot`/`Camera` implementation must pass.
//! * [`open`] — opening a robot, a camera or a whole cell from [`open::RobotSpec`] and
//!   [`open::CameraSpec`] (what the configuration's sections turn into).
//! * [`mock`] — a scripted robot and camera for tests (expected calls with their replies,
//!   `done()` checks that all happened).
//!
//! All calls block (std::net and threads, no async runtime); call them from
//! `spawn_blocking` in async code.
//!
//! ```no_run
//! use armcal::hardware::ur::{Fault, FakeUr, FakeUrConfig, UrConfig, UrRobot};
//! use armcal::hardware::{MotionLimits, Robot};
//!
//! // A fake controller on random loopback ports; any forward kinematics will do.
//! let identity = |_: &[f64]| {
//!     [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
//! };
//! let fake = FakeUr::start(FakeUrConfig::new([0.0; 6], Box::new(identity))).unwrap();
//! let mut cfg = UrConfig::new("127.0.0.1", "ur5e");
//! cfg.rtde_port = fake.rtde_port();
//! cfg.script_port = fake.script_port();
//! cfg.dashboard_port = fake.dashboard_port();
//! let robot = UrRobot::connect(cfg).unwrap();
//! let report = robot.move_joints(&[0.1, -1.0, 1.0, 0.0, 0.5, 0.0], &MotionLimits::default()).unwrap();
//! println!("settled within {} rad", report.max_joint_error);
//! fake.inject_mid_move(Fault::ProtectiveStop); // the next move fails with RobotError::ProtectiveStop
//! ```

pub mod camera;
pub mod conformance;
pub mod decode;
#[cfg(feature = "franka")]
pub mod franka;
pub mod mock;
pub mod open;
pub mod realsense;
pub mod replay;
pub mod robot;
pub mod sim;
pub mod ur;
pub mod v4l2;

pub use camera::{Camera, CameraError, CameraInfo, DepthImage, Frame, PixelFormat};
pub use robot::{
    JointLimits, JointState, MotionLimits, MoveReport, Robot, RobotError, RobotMode, RobotStatus,
    SafetyState, check_target,
};
