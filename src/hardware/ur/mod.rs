//! Universal Robots native client: RTDE state stream, URScript over the secondary
//! interface, the calibrated kinematics from the primary interface, dashboard server, a fake controller speaking the same bytes, and the
//! [`UrRobot`](driver::UrRobot) implementation of [`Robot`](crate::hardware::robot::Robot).
//! [`nominal`] turns the controller's calibrated table (or a `calibration.conf`) into the
//! nominal model a solve starts from.
//! With feature `ur-rtde`, `ffi` binds the receive interface of the ur_rtde C++ library.

pub mod dashboard;
pub mod driver;
pub mod fake;
#[cfg(feature = "ur-rtde")]
pub mod ffi;
pub mod nominal;
pub mod primary;
pub mod rtde;
pub mod script;

pub use driver::{UrConfig, UrRobot};
pub use fake::{FakeUr, FakeUrConfig, FakeUrError, FakeUrHandle, Fault};

use crate::hardware::robot::{RobotMode, SafetyState};

/// Default TCP ports of a UR controller.
pub const RTDE_PORT: u16 = 30004;
pub const PRIMARY_PORT: u16 = primary::PRIMARY_PORT;
pub const SECONDARY_PORT: u16 = 30002;
pub const DASHBOARD_PORT: u16 = 29999;

/// Whether a socket read error only means "no bytes yet" (timeout or interrupt).
pub(crate) fn is_transient(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
    )
}

/// RTDE `robot_mode` values.
pub mod robot_mode {
    pub const NO_CONTROLLER: i32 = -1;
    pub const DISCONNECTED: i32 = 0;
    pub const CONFIRM_SAFETY: i32 = 1;
    pub const BOOTING: i32 = 2;
    pub const POWER_OFF: i32 = 3;
    pub const POWER_ON: i32 = 4;
    pub const IDLE: i32 = 5;
    pub const BACKDRIVE: i32 = 6;
    pub const RUNNING: i32 = 7;
    pub const UPDATING_FIRMWARE: i32 = 8;
}

/// RTDE `safety_mode` values.
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const REDUCED: i32 = 2;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const RECOVERY: i32 = 4;
    pub const SAFEGUARD_STOP: i32 = 5;
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    pub const VIOLATION: i32 = 8;
    pub const FAULT: i32 = 9;
    pub const VALIDATE_JOINT_ID: i32 = 10;
    pub const UNDEFINED_SAFETY_MODE: i32 = 11;
    pub const AUTOMATIC_MODE_SAFEGUARD_STOP: i32 = 12;
    pub const SYSTEM_THREE_POSITION_ENABLING_STOP: i32 = 13;
}

/// RTDE `runtime_state` values.
pub mod runtime_state {
    pub const STOPPING: u32 = 0;
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSING: u32 = 3;
    pub const PAUSED: u32 = 4;
    pub const RESUMING: u32 = 5;
}

/// Dashboard / RTDE name of a robot mode.
pub fn robot_mode_name(m: i32) -> &'static str {
    match m {
        robot_mode::NO_CONTROLLER => "NO_CONTROLLER",
        robot_mode::DISCONNECTED => "DISCONNECTED",
        robot_mode::CONFIRM_SAFETY => "CONFIRM_SAFETY",
        robot_mode::BOOTING => "BOOTING",
        robot_mode::POWER_OFF => "POWER_OFF",
        robot_mode::POWER_ON => "POWER_ON",
        robot_mode::IDLE => "IDLE",
        robot_mode::BACKDRIVE => "BACKDRIVE",
        robot_mode::RUNNING => "RUNNING",
        robot_mode::UPDATING_FIRMWARE => "UPDATING_FIRMWARE",
        _ => "UNKNOWN",
    }
}

/// Dashboard / RTDE name of a safety mode.
pub fn safety_mode_name(m: i32) -> &'static str {
    match m {
        safety_mode::NORMAL => "NORMAL",
        safety_mode::REDUCED => "REDUCED",
        safety_mode::PROTECTIVE_STOP => "PROTECTIVE_STOP",
        safety_mode::RECOVERY => "RECOVERY",
        safety_mode::SAFEGUARD_STOP => "SAFEGUARD_STOP",
        safety_mode::SYSTEM_EMERGENCY_STOP => "SYSTEM_EMERGENCY_STOP",
        safety_mode::ROBOT_EMERGENCY_STOP => "ROBOT_EMERGENCY_STOP",
        safety_mode::VIOLATION => "VIOLATION",
        safety_mode::FAULT => "FAULT",
        safety_mode::VALIDATE_JOINT_ID => "VALIDATE_JOINT_ID",
        safety_mode::AUTOMATIC_MODE_SAFEGUARD_STOP => "AUTOMATIC_MODE_SAFEGUARD_STOP",
        safety_mode::SYSTEM_THREE_POSITION_ENABLING_STOP => "SYSTEM_THREE_POSITION_ENABLING_STOP",
        _ => "UNDEFINED_SAFETY_MODE",
    }
}

/// Map an RTDE robot mode (and runtime state) to the generic [`RobotMode`].
///
/// UR's `RUNNING` means "powered, brakes released"; it becomes [`RobotMode::Running`]
/// only while a program plays, else [`RobotMode::Idle`]. UR's `IDLE` (powered, brakes
/// engaged) becomes [`RobotMode::PowerOn`].
pub fn to_robot_mode(m: i32, runtime: u32) -> RobotMode {
    match m {
        robot_mode::NO_CONTROLLER | robot_mode::DISCONNECTED => RobotMode::Disconnected,
        robot_mode::BOOTING | robot_mode::CONFIRM_SAFETY => RobotMode::Booting,
        robot_mode::POWER_OFF => RobotMode::PowerOff,
        robot_mode::POWER_ON | robot_mode::IDLE => RobotMode::PowerOn,
        robot_mode::RUNNING if runtime == runtime_state::PLAYING => RobotMode::Running,
        robot_mode::RUNNING => RobotMode::Idle,
        robot_mode::BACKDRIVE => RobotMode::Backdrive,
        other => RobotMode::Other(format!("{} ({other})", robot_mode_name(other))),
    }
}

/// Map an RTDE safety mode to the generic [`SafetyState`].
pub fn to_safety_state(m: i32) -> SafetyState {
    match m {
        safety_mode::NORMAL => SafetyState::Normal,
        safety_mode::REDUCED => SafetyState::Reduced,
        safety_mode::PROTECTIVE_STOP => SafetyState::ProtectiveStop,
        safety_mode::SAFEGUARD_STOP | safety_mode::AUTOMATIC_MODE_SAFEGUARD_STOP => {
            SafetyState::SafeguardStop
        }
        safety_mode::SYSTEM_EMERGENCY_STOP | safety_mode::ROBOT_EMERGENCY_STOP => {
            SafetyState::EmergencyStop
        }
        safety_mode::VIOLATION | safety_mode::FAULT => SafetyState::Fault,
        other => SafetyState::Other(format!("{} ({other})", safety_mode_name(other))),
    }
}
