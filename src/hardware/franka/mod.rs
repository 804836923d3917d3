//! Franka Emika Panda (feature `franka`): a native driver through libfranka-rs 0.9 (the
//! FCI research interface of Panda system version 4.x, libfranka 0.9's protocol), and
//! a fake controller that speaks the same bytes.
//!
//! * [`driver`]: [`FrankaRobot`](driver::FrankaRobot), the [`Robot`](crate::hardware::Robot)
//!   implementation (worker thread, stop by deceleration, failure classification, frames).
//! * [`profile`]: the joint-space motion profile and its smooth stop.
//! * [`protocol`]: the research interface's message layouts, for the fake's side.
//! * [`fake`]: [`FakeFranka`](fake::FakeFranka), the fake controller with fault injection.
//!
//! ```no_run
//! use armcal::hardware::franka::{FakeFranka, FakeFrankaConfig, FrankaConfig, FrankaRobot, Realtime};
//! use armcal::hardware::{MotionLimits, Robot};
//!
//! let identity = |_: &[f64]| {
//!     [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
//! };
//! let home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
//! let addr = "127.0.0.2".parse().unwrap();
//! let _fake = FakeFranka::start(FakeFrankaConfig::new(addr, home, Box::new(identity))).unwrap();
//! let mut cfg = FrankaConfig::new("127.0.0.2");
//! cfg.realtime = Realtime::Ignore; // the fake is not a real-time peer
//! let robot = FrankaRobot::connect(cfg).unwrap();
//! let mut target = home;
//! target[0] += 0.3;
//! robot.move_joints(&target, &MotionLimits::default()).unwrap();
//! ```

pub mod driver;
pub mod fake;
pub mod profile;
pub mod protocol;

pub use driver::{FrankaConfig, FrankaRobot, Realtime};
pub use fake::{FakeFranka, FakeFrankaConfig, FakeFrankaError, FakeFrankaHandle, Fault};

use crate::hardware::robot::{RobotMode, SafetyState};

/// The robot mode of a Franka state (libfranka's `RobotMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrankaMode {
    /// Neither idle nor moving under FCI: brakes locked, Desk in control, FCI inactive.
    Other,
    /// Brakes open, FCI active, no motion: ready to move.
    Idle,
    /// A motion (or a controller) of the FCI client is running.
    Move,
    /// Hand guiding (the pilot's guiding button, or Desk).
    Guiding,
    /// A reflex stopped the robot (collision, limit, communication); latched until an
    /// error recovery.
    Reflex,
    /// The user stop (external activation device) is pressed.
    UserStopped,
    /// An error recovery is in progress.
    AutomaticErrorRecovery,
}

impl FrankaMode {
    /// From libfranka-rs's `Debug` name of `RobotState::robot_mode` (its type is not
    /// nameable outside the crate); unknown names are [`FrankaMode::Other`].
    pub fn from_debug_name(name: &str) -> FrankaMode {
        match name {
            "Idle" => FrankaMode::Idle,
            "Move" => FrankaMode::Move,
            "Guiding" => FrankaMode::Guiding,
            "Reflex" => FrankaMode::Reflex,
            "UserStopped" => FrankaMode::UserStopped,
            "AutomaticErrorRecovery" => FrankaMode::AutomaticErrorRecovery,
            _ => FrankaMode::Other,
        }
    }
}

/// Map a Franka robot mode to the generic [`RobotMode`]: Idle → Idle, Move → Running,
/// Guiding → Backdrive (the arm is moved by hand), the rest by name.
pub fn to_robot_mode(m: FrankaMode) -> RobotMode {
    match m {
        FrankaMode::Idle => RobotMode::Idle,
        FrankaMode::Move => RobotMode::Running,
        FrankaMode::Guiding => RobotMode::Backdrive,
        other => RobotMode::Other(format!("{other:?}")),
    }
}

/// Map a Franka robot mode to the generic [`SafetyState`]: a reflex is a protective
/// stop, the user stop a safeguard stop (a stop device the operator releases), an
/// error recovery in progress `Other`, everything else normal.
pub fn to_safety_state(m: FrankaMode) -> SafetyState {
    match m {
        FrankaMode::Reflex => SafetyState::ProtectiveStop,
        FrankaMode::UserStopped => SafetyState::SafeguardStop,
        FrankaMode::AutomaticErrorRecovery => SafetyState::Other("AutomaticErrorRecovery".into()),
        _ => SafetyState::Normal,
    }
}

#[cfg(test)]
mod tests {
    use super::driver::{classify, error_list, flange_from, mode_refusal};
    use super::*;
    use crate::hardware::robot::RobotError;
    use franka::exception::FrankaException;

    #[test]
    fn modes_map_to_generic_states() {
        let all = [
            (
                "Other",
                FrankaMode::Other,
                RobotMode::Other("Other".into()),
                SafetyState::Normal,
            ),
            (
                "Idle",
                FrankaMode::Idle,
                RobotMode::Idle,
                SafetyState::Normal,
            ),
            (
                "Move",
                FrankaMode::Move,
                RobotMode::Running,
                SafetyState::Normal,
            ),
            (
                "Guiding",
                FrankaMode::Guiding,
                RobotMode::Backdrive,
                SafetyState::Normal,
            ),
            (
                "Reflex",
                FrankaMode::Reflex,
                RobotMode::Other("Reflex".into()),
                SafetyState::ProtectiveStop,
            ),
            (
                "UserStopped",
                FrankaMode::UserStopped,
                RobotMode::Other("UserStopped".into()),
                SafetyState::SafeguardStop,
            ),
            (
                "AutomaticErrorRecovery",
                FrankaMode::AutomaticErrorRecovery,
                RobotMode::Other("AutomaticErrorRecovery".into()),
                SafetyState::Other("AutomaticErrorRecovery".into()),
            ),
        ];
        for (name, mode, generic, safety) in all {
            assert_eq!(FrankaMode::from_debug_name(name), mode);
            assert_eq!(to_robot_mode(mode), generic);
            assert_eq!(to_safety_state(mode), safety);
        }
        assert_eq!(FrankaMode::from_debug_name("Bogus"), FrankaMode::Other);
    }

    #[test]
    fn error_sets_get_libfranka_names() {
        assert_eq!(error_list("["), "");
        assert_eq!(
            error_list("[\"JointReflex\", \"JointP2PInsufficientTorqueForPlanning\"]"),
            "joint_reflex, joint_p2p_insufficient_torque_for_planning"
        );
        assert_eq!(
            error_list("[\"TauJRangeViolation\"]"),
            "tau_j_range_violation"
        );
        assert_eq!(error_list("[\"Unknown\"]"), "Unknown");
    }

    #[test]
    fn refusals_say_what_to_do() {
        assert!(mode_refusal(FrankaMode::Idle, "").is_none());
        match mode_refusal(FrankaMode::Reflex, "joint_reflex") {
            Some(RobotError::ProtectiveStop { detail }) => {
                assert!(detail.contains("joint_reflex") && detail.contains("recover"))
            }
            other => panic!("{other:?}"),
        }
        for (m, word) in [
            (FrankaMode::UserStopped, "release"),
            (FrankaMode::Guiding, "guiding"),
            (FrankaMode::Other, "activate FCI"),
            (FrankaMode::Move, "another motion"),
            (FrankaMode::AutomaticErrorRecovery, "retry"),
        ] {
            match mode_refusal(m, "") {
                Some(RobotError::Rejected { reason }) => assert!(reason.contains(word), "{reason}"),
                other => panic!("{m:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn libfranka_errors_become_typed_errors() {
        let control = |t: &str| FrankaException::ControlException {
            log: None,
            error: t.into(),
        };
        let reflex = classify(
            &control(
                "libfranka-rs: Move command aborted: motion aborted by reflex! [\"JointReflex\"]",
            ),
            Some(FrankaMode::Reflex),
            "JointReflex",
        );
        assert!(
            matches!(&reflex, RobotError::ProtectiveStop { detail } if detail.contains("JointReflex")),
            "{reflex:?}"
        );
        let user = classify(
            &control("libfranka-rs: Move command aborted: User Stop pressed!"),
            Some(FrankaMode::UserStopped),
            "",
        );
        assert!(
            matches!(&user, RobotError::ProtectiveStop { detail } if detail.contains("user stop"))
        );
        let rejected = classify(
            &control(
                "libfranka-rs: Move command rejected: command not possible in the current mode!",
            ),
            Some(FrankaMode::Guiding),
            "",
        );
        assert!(
            matches!(rejected, RobotError::Rejected { .. }),
            "{rejected:?}"
        );
        let net = classify(
            &FrankaException::NetworkException {
                message: "libfranka-rs: UDP receive: timeout".into(),
            },
            None,
            "",
        );
        assert!(matches!(net, RobotError::Disconnected { .. }));
        let rt = classify(
            &FrankaException::RealTimeException {
                message: "libfranka-rs: unable to set realtime scheduling".into(),
            },
            None,
            "",
        );
        assert!(
            matches!(&rt, RobotError::Rejected { reason } if reason.contains("PREEMPT_RT") && reason.contains("ignore"))
        );
        let version = classify(
            &FrankaException::IncompatibleLibraryVersionError {
                server_version: 4,
                library_version: 5,
            },
            None,
            "",
        );
        assert!(
            matches!(&version, RobotError::Protocol { what } if what.contains("version 4") && what.contains("4.x"))
        );
    }

    #[test]
    fn flange_pose_removes_the_end_effector() {
        // O_T_F: rotation about x by 90° and a translation; F_T_EE: the Franka Hand.
        let o_t_f = [
            [1.0, 0.0, 0.0, 0.3],
            [0.0, 0.0, -1.0, 0.1],
            [0.0, 1.0, 0.0, 0.5],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let f_t_ee = fake::franka_hand_f_t_ne();
        let mut o_t_ee = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                o_t_ee[i][j] = (0..4).map(|k| o_t_f[i][k] * f_t_ee[k][j]).sum();
            }
        }
        let got = flange_from(
            &protocol::column_major(&o_t_ee),
            &protocol::column_major(&f_t_ee),
        );
        for i in 0..4 {
            for j in 0..4 {
                assert!((got[i][j] - o_t_f[i][j]).abs() < 1e-12, "{got:?}");
            }
        }
    }
}
