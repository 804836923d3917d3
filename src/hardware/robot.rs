//! Robot abstraction shared by every arm driver: the blocking [`Robot`] trait,
//! its value types, typed errors and the pre-flight [`check_target`] test.

use std::time::Duration;

use serde::{Deserialize, Serialize};

/// A robot arm the calibration daemon can read and move.
///
/// Every method takes `&self`: [`Robot::stop`] must work from another thread while
/// [`Robot::move_joints`] blocks. All calls are blocking (std::net, threads); async
/// callers go through `spawn_blocking`.
pub trait Robot: Send + Sync {
    /// Model name, e.g. `"ur5e"` or `"panda"`.
    fn model(&self) -> &str;
    /// Joint positions (rad), velocities (rad/s) and the controller timestamp (s).
    fn joint_state(&self) -> Result<JointState, RobotError>;
    /// `T_base_ee` (row-major, metres) as the controller reports it.
    fn flange_pose(&self) -> Result<[[f64; 4]; 4], RobotError>;
    /// Move to `target` (rad) and block until the arm has settled there.
    fn move_joints(&self, target: &[f64], limits: &MotionLimits) -> Result<MoveReport, RobotError>;
    /// Protective stop of any motion.
    fn stop(&self) -> Result<(), RobotError>;
    /// Mode, safety state and error text.
    fn status(&self) -> Result<RobotStatus, RobotError>;
}

/// One sample of the joint state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Joint positions, rad.
    pub positions: Vec<f64>,
    /// Joint velocities, rad/s.
    pub velocities: Vec<f64>,
    /// Controller timestamp, s (time since controller start on a UR).
    pub timestamp: f64,
}

/// Static per-joint limits of an arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    /// Lower position limit per joint, rad.
    pub lower: Vec<f64>,
    /// Upper position limit per joint, rad.
    pub upper: Vec<f64>,
    /// Maximum joint speed, rad/s.
    pub max_velocity: Vec<f64>,
    /// Maximum joint acceleration, rad/s^2.
    pub max_acceleration: Vec<f64>,
}

impl JointLimits {
    /// Number of joints these limits describe.
    pub fn joint_count(&self) -> usize {
        self.lower.len()
    }

    /// Limits of a UR e-Series arm (UR3e/UR5e/UR10e): ±2π on every joint
    /// (elbow ±π as a conservative choice against self-collision),
    /// 180 °/s on every joint and a conservative 1.4 rad/s² (URScript's `movej` default).
    pub fn ur_e_series() -> Self {
        use std::f64::consts::PI;
        JointLimits {
            lower: vec![-2.0 * PI, -2.0 * PI, -PI, -2.0 * PI, -2.0 * PI, -2.0 * PI],
            upper: vec![2.0 * PI, 2.0 * PI, PI, 2.0 * PI, 2.0 * PI, 2.0 * PI],
            max_velocity: vec![PI; 6],
            max_acceleration: vec![1.4; 6],
        }
    }
}

/// How a single motion may be executed and when it counts as settled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionLimits {
    /// Fraction of the slowest joint's maximum velocity, in (0, 1].
    pub speed_fraction: f64,
    /// Fraction of the smallest joint's maximum acceleration, in (0, 1].
    pub acceleration_fraction: f64,
    /// Largest allowed |actual - target| per joint when settled, rad.
    pub joint_tolerance: f64,
    /// Largest allowed |velocity| per joint when settled, rad/s.
    pub velocity_tolerance: f64,
    /// How long the whole move (travel plus settling) may take.
    pub settle_timeout: Duration,
    /// Targets must stay this far inside the joint limits, rad.
    pub limit_margin: f64,
}

impl Default for MotionLimits {
    fn default() -> Self {
        MotionLimits {
            speed_fraction: 0.2,
            acceleration_fraction: 0.2,
            joint_tolerance: 1e-3,
            velocity_tolerance: 1e-3,
            settle_timeout: Duration::from_secs(60),
            limit_margin: 0.05,
        }
    }
}

/// What a finished move achieved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MoveReport {
    /// Joint positions at the moment the arm was declared settled, rad.
    pub final_positions: Vec<f64>,
    /// Largest |final - target| over the joints, rad.
    pub max_joint_error: f64,
    /// Wall-clock time from sending the motion to settling.
    pub elapsed: Duration,
    /// Controller timestamp of the settling sample, s.
    pub controller_timestamp: f64,
}

/// Operating mode of an arm, as far as the calibration daemon cares.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum RobotMode {
    Disconnected,
    Booting,
    PowerOff,
    PowerOn,
    /// Powered with brakes released, not running a program.
    Idle,
    /// Executing a program / motion.
    Running,
    Backdrive,
    /// Anything else, with the controller's own name or number.
    Other(String),
}

/// Safety state of an arm.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum SafetyState {
    Normal,
    Reduced,
    ProtectiveStop,
    SafeguardStop,
    EmergencyStop,
    Fault,
    Other(String),
}

/// Snapshot of mode, safety state and error text.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RobotStatus {
    pub mode: RobotMode,
    pub safety: SafetyState,
    /// True while a program or motion is executing.
    pub program_running: bool,
    /// Whether the controller accepts remote commands (None when the controller cannot tell).
    pub remote_control: Option<bool>,
    /// Last error or warning reported by the controller, if any.
    pub error: Option<String>,
}

/// Errors of robot drivers. Messages say what is wrong and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error(
        "robot connection lost or refused ({what}); check that the controller is on and reachable, then reconnect"
    )]
    Disconnected { what: String },
    #[error(
        "robot is in a protective stop ({detail}); remove the cause, unlock the protective stop (on a UR's teach pendant; as the detail says for other arms), then retry"
    )]
    ProtectiveStop { detail: String },
    #[error("timed out after {after:?} waiting for {what}; the arm was told to stop")]
    Timeout { what: String, after: Duration },
    #[error("controller rejected the request: {reason}")]
    Rejected { reason: String },
    #[error(
        "joint {joint} target {value} rad is outside the allowed range [{lower}, {upper}] (joint limits minus margin); choose a target inside it"
    )]
    LimitViolation {
        joint: usize,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error("invalid motion request: {what}")]
    InvalidRequest { what: String },
    #[error("motion aborted: {reason}")]
    Aborted { reason: String },
    #[error(
        "robot protocol error: {what}; the controller sent something this driver does not understand (check the controller software version)"
    )]
    Protocol { what: String },
}

/// Check a joint target and motion limits before anything is sent to a robot.
///
/// Checks the joint count, that every value is finite, that every joint lies within
/// `[lower + margin, upper - margin]`, and that both fractions are in (0, 1].
pub fn check_target(
    target: &[f64],
    joints: &JointLimits,
    motion: &MotionLimits,
) -> Result<(), RobotError> {
    let n = joints.lower.len();
    if joints.upper.len() != n
        || joints.max_velocity.len() != n
        || joints.max_acceleration.len() != n
    {
        return Err(RobotError::InvalidRequest {
            what: format!(
                "joint limits are inconsistent: {} lower, {} upper, {} velocity, {} acceleration entries",
                joints.lower.len(),
                joints.upper.len(),
                joints.max_velocity.len(),
                joints.max_acceleration.len()
            ),
        });
    }
    if target.len() != n {
        return Err(RobotError::InvalidRequest {
            what: format!("target has {} joints but the robot has {n}", target.len()),
        });
    }
    for (name, f) in [
        ("speed_fraction", motion.speed_fraction),
        ("acceleration_fraction", motion.acceleration_fraction),
    ] {
        if !(f > 0.0 && f <= 1.0) {
            return Err(RobotError::InvalidRequest {
                what: format!("{name} = {f} must be in (0, 1]"),
            });
        }
    }
    for (name, v) in [
        ("joint_tolerance", motion.joint_tolerance),
        ("velocity_tolerance", motion.velocity_tolerance),
        ("limit_margin", motion.limit_margin),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(RobotError::InvalidRequest {
                what: format!("{name} = {v} must be finite and >= 0"),
            });
        }
    }
    for (joint, &value) in target.iter().enumerate() {
        let lower = joints.lower[joint] + motion.limit_margin;
        let upper = joints.upper[joint] - motion.limit_margin;
        if !value.is_finite() {
            return Err(RobotError::InvalidRequest {
                what: format!("joint {joint} target is {value}, not a finite number"),
            });
        }
        if !(value >= lower && value <= upper) {
            return Err(RobotError::LimitViolation {
                joint,
                value,
                lower,
                upper,
            });
        }
    }
    Ok(())
}

/// Homogeneous transform from a UR-style pose `[x, y, z, rx, ry, rz]`
/// (position in metres, rotation vector = axis · angle in rad).
pub fn pose_from_rotvec(p: &[f64; 6]) -> [[f64; 4]; 4] {
    let (rx, ry, rz) = (p[3], p[4], p[5]);
    let theta = (rx * rx + ry * ry + rz * rz).sqrt();
    let r = if theta < 1e-12 {
        [[1.0, -rz, ry], [rz, 1.0, -rx], [-ry, rx, 1.0]]
    } else {
        let (kx, ky, kz) = (rx / theta, ry / theta, rz / theta);
        let (s, c) = theta.sin_cos();
        let v = 1.0 - c;
        [
            [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
            [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
            [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
        ]
    };
    [
        [r[0][0], r[0][1], r[0][2], p[0]],
        [r[1][0], r[1][1], r[1][2], p[1]],
        [r[2][0], r[2][1], r[2][2], p[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Inverse of [`pose_from_rotvec`]: `[x, y, z, rx, ry, rz]` from a homogeneous transform
/// (the rotation block is assumed orthonormal).
pub fn rotvec_from_pose(t: &[[f64; 4]; 4]) -> [f64; 6] {
    let r = |i: usize, j: usize| t[i][j];
    let trace = r(0, 0) + r(1, 1) + r(2, 2);
    let cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0);
    let theta = cos.acos();
    let w = [r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)];
    let rv = if theta < 1e-9 {
        [w[0] / 2.0, w[1] / 2.0, w[2] / 2.0]
    } else if std::f64::consts::PI - theta > 1e-4 {
        let k = theta / (2.0 * theta.sin());
        [w[0] * k, w[1] * k, w[2] * k]
    } else {
        // Near 180°: axis from the diagonal of (R + I) / 2 = k kᵀ.
        let xx = ((r(0, 0) + 1.0) / 2.0).max(0.0).sqrt();
        let yy = ((r(1, 1) + 1.0) / 2.0).max(0.0).sqrt();
        let zz = ((r(2, 2) + 1.0) / 2.0).max(0.0).sqrt();
        let mut axis = if xx >= yy && xx >= zz {
            [
                xx,
                (r(0, 1) + r(1, 0)) / (4.0 * xx),
                (r(0, 2) + r(2, 0)) / (4.0 * xx),
            ]
        } else if yy >= zz {
            [
                (r(0, 1) + r(1, 0)) / (4.0 * yy),
                yy,
                (r(1, 2) + r(2, 1)) / (4.0 * yy),
            ]
        } else {
            [
                (r(0, 2) + r(2, 0)) / (4.0 * zz),
                (r(1, 2) + r(2, 1)) / (4.0 * zz),
                zz,
            ]
        };
        // Keep the sign consistent with the (small) antisymmetric part.
        if axis[0] * w[0] + axis[1] * w[1] + axis[2] * w[2] < 0.0 {
            axis = [-axis[0], -axis[1], -axis[2]];
        }
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
            .sqrt()
            .max(1e-300);
        [
            axis[0] / n * theta,
            axis[1] / n * theta,
            axis[2] / n * theta,
        ]
    };
    [t[0][3], t[1][3], t[2][3], rv[0], rv[1], rv[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits {
            lower: vec![-1.0, -2.0],
            upper: vec![1.0, 2.0],
            max_velocity: vec![1.0, 1.0],
            max_acceleration: vec![2.0, 2.0],
        }
    }

    #[test]
    fn accepts_target_inside_margin() {
        let m = MotionLimits {
            limit_margin: 0.1,
            ..Default::default()
        };
        assert_eq!(check_target(&[0.85, -1.9], &limits(), &m), Ok(()));
    }

    #[test]
    fn rejects_target_in_margin_band_with_fields() {
        let m = MotionLimits {
            limit_margin: 0.1,
            ..Default::default()
        };
        match check_target(&[0.0, 1.95], &limits(), &m) {
            Err(RobotError::LimitViolation {
                joint,
                value,
                lower,
                upper,
            }) => {
                assert_eq!(joint, 1);
                assert_eq!(value, 1.95);
                assert!((lower + 1.9).abs() < 1e-12 && (upper - 1.9).abs() < 1e-12);
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn rejects_wrong_count_nan_and_bad_fractions() {
        let m = MotionLimits::default();
        assert!(matches!(
            check_target(&[0.0], &limits(), &m),
            Err(RobotError::InvalidRequest { .. })
        ));
        assert!(matches!(
            check_target(&[f64::NAN, 0.0], &limits(), &m),
            Err(RobotError::InvalidRequest { .. })
        ));
        assert!(matches!(
            check_target(&[f64::INFINITY, 0.0], &limits(), &m),
            Err(RobotError::InvalidRequest { .. })
        ));
        for f in [0.0, -0.5, 1.5, f64::NAN] {
            let m1 = MotionLimits {
                speed_fraction: f,
                ..Default::default()
            };
            assert!(
                matches!(
                    check_target(&[0.0, 0.0], &limits(), &m1),
                    Err(RobotError::InvalidRequest { .. })
                ),
                "{f}"
            );
            let m2 = MotionLimits {
                acceleration_fraction: f,
                ..Default::default()
            };
            assert!(
                matches!(
                    check_target(&[0.0, 0.0], &limits(), &m2),
                    Err(RobotError::InvalidRequest { .. })
                ),
                "{f}"
            );
        }
        let m3 = MotionLimits {
            speed_fraction: 1.0,
            acceleration_fraction: 1.0,
            ..Default::default()
        };
        assert_eq!(check_target(&[0.0, 0.0], &limits(), &m3), Ok(()));
    }

    #[test]
    fn rotvec_round_trip_including_near_pi() {
        let cases = [
            [0.1, -0.2, 0.3, 0.0, 0.0, 0.0],
            [0.1, -0.2, 0.3, 0.3, -0.4, 1.2],
            [0.0, 0.0, 0.0, 0.0, std::f64::consts::PI - 1e-5, 0.0],
            [
                0.0,
                0.0,
                0.0,
                1.0 / 3f64.sqrt() * 3.1,
                -1.0 / 3f64.sqrt() * 3.1,
                1.0 / 3f64.sqrt() * 3.1,
            ],
            [0.0, 0.0, 0.0, 1e-10, 0.0, 0.0],
        ];
        for p in cases {
            let t = pose_from_rotvec(&p);
            let q = rotvec_from_pose(&t);
            let t2 = pose_from_rotvec(&q);
            for i in 0..4 {
                for j in 0..4 {
                    assert!((t[i][j] - t2[i][j]).abs() < 1e-6, "{p:?} -> {q:?}");
                }
            }
        }
    }
}
