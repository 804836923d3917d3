//! [`ServiceSettings`]: what the service needs from the configuration, as plain data,
//! so that [`Service::new`](super::Service::new) reads no file and opens nothing.

use super::ServiceError;
use crate::calib::RobotNoise;
use crate::config::{ArmcalConfig, DataSection, SchedulesSection, ValidationSection};
use crate::geometry::Pose;
use crate::hardware::MotionLimits;
use crate::hardware::sim::SimCell;
use crate::kinematics::NominalTable;
use crate::kinematics::gravity::Payload;
use crate::target::BoardSpec;
use std::time::Duration;

/// Default extra wait after a move before grabbing.
pub const DEFAULT_SETTLE: Duration = Duration::from_millis(20);

/// The configuration the service runs with.
#[derive(Debug, Clone)]
pub struct ServiceSettings {
    /// The chessboard the camera looks for (on the simulated cell: its world's board).
    pub board: BoardSpec,
    /// `t_base_board` of boards mounted at fixed places (`[board] fixed_poses`), m.
    pub fixed_boards: Vec<Pose>,
    /// How the arm moves (`[robot]` speed, tolerances, timeout).
    pub motion_limits: MotionLimits,
    /// Extra wall-clock wait after a move before grabbing (vibration of a real arm).
    pub settle: Duration,
    /// `[validation]`: standoff, pass threshold, tool centre.
    pub validation: ValidationSection,
    /// `[schedules]`: verdict thresholds, run timeout, webhook.
    pub schedules: SchedulesSection,
    /// `[data]`: free-space floor, reserve size, busy timeout.
    pub data: DataSection,
    /// The nominal kinematics of `robot.nominal` when not the model file's (read from
    /// the controller or a `calibration.conf` by whoever opens the cell); recorded in
    /// every session the service creates. None: the model file's table.
    pub nominal: Option<NominalTable>,
    /// `[calibration] robot_sigma`: how every solve treats the arm's reported poses.
    pub robot_noise: RobotNoise,
    /// `[calibration] compliance`: whether `ba` solves estimate joint compliance.
    pub compliance: bool,
    /// `[robot] payload_kg` / `payload_com_m`: what the flange carries, for the gravity
    /// torques of the compliance model (sessions without a payload of their own).
    pub payload: Option<Payload>,
}

impl ServiceSettings {
    /// The settings of `cfg` for a cell whose simulated world is `sim` (its board is
    /// used then). `nominal` is left None: reading it talks to the robot, so
    /// [`Service::start_with`](super::Service::start_with) fills it in.
    pub fn from_config(cfg: &ArmcalConfig, sim: Option<&SimCell>) -> Result<Self, ServiceError> {
        Ok(ServiceSettings {
            board: sim.map_or_else(|| cfg.board.spec(), |s| s.world().board),
            fixed_boards: cfg.board.fixed().map_err(ServiceError::cell)?,
            motion_limits: cfg.robot.motion_limits(),
            settle: DEFAULT_SETTLE,
            validation: cfg.validation.clone(),
            schedules: cfg.schedules.clone(),
            data: cfg.data.clone(),
            nominal: None,
            robot_noise: cfg.calibration.robot_noise(),
            compliance: cfg.calibration.compliance,
            payload: cfg.robot.payload(),
        })
    }
}
