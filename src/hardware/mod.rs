//! Hardware layer: robot arms and cameras behind blocking traits.
//!
//! * [`robot`] — the [`Robot`](robot::Robot) trait, its types, errors and limit checks.
//! * [`camera`] — the [`Camera`](camera::Camera) trait and frame types.
//! * [`replay`] — a camera that replays a directory of images.
//! * [`ur`] — Universal Robots native client (RTDE, URScript, dashboard) and a fake controller.

pub mod camera;
pub mod replay;
pub mod robot;
pub mod ur;

pub use camera::{Camera, CameraError, CameraInfo, DepthImage, Frame, PixelFormat};
pub use robot::{
    check_target, JointLimits, JointState, MotionLimits, MoveReport, Robot, RobotError, RobotMode, RobotStatus,
    SafetyState,
};
