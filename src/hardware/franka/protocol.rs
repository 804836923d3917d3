//! The bytes of the Franka research interface (FCI) as firmware 4.x speaks them to
//! libfranka 0.9 (research-interface version 5), written for the server side of
//! [`super::fake`].
//!
//! The layouts were read from libfranka-rs 0.9.0 (`src/robot/service_types.rs`,
//! `src/robot/types.rs`, `src/network.rs`), which mirror libfranka's
//! `include/research_interface/robot/{service_types,rbk_types}.h`; this is a separate
//! encoder, not a copy. Everything is little-endian and packed (no padding): `bool` is
//! one byte, enums are their integer (`u32` for command and move-mode enums, `u8` for
//! status and state enums), arrays have no length prefix.
//!
//! * **TCP, command port 1337.** Every request and response starts with a 12-byte
//!   header `command: u32, command_id: u32, size: u32` where `size` counts the whole
//!   message, header included. A response repeats the request's `command` and
//!   `command_id`. The first request is `Connect { version: u16, udp_port: u16 }`,
//!   answered `{ status: u8, version: u16 }` (status 1 = incompatible version).
//! * **UDP, robot to client.** One [`STATE_SIZE`]-byte robot state every millisecond
//!   to the `udp_port` of `Connect` at the client's address, `message_id` counting
//!   milliseconds since the controller started.
//! * **UDP, client to robot.** One [`COMMAND_SIZE`]-byte command in answer to each
//!   state, carrying that state's `message_id`, sent to where the state came from.

/// Research-interface version libfranka 0.9 (and libfranka-rs 0.9) speaks.
pub const VERSION: u16 = 5;
/// TCP port of the command interface; libfranka does not let a client change it.
pub const COMMAND_PORT: u16 = 1337;
/// Bytes of the TCP message header.
pub const HEADER_SIZE: usize = 12;

/// `command` values of the TCP header.
pub mod command {
    pub const CONNECT: u32 = 0;
    pub const MOVE: u32 = 1;
    pub const STOP_MOVE: u32 = 2;
    pub const GET_CARTESIAN_LIMIT: u32 = 3;
    pub const SET_COLLISION_BEHAVIOR: u32 = 4;
    pub const SET_JOINT_IMPEDANCE: u32 = 5;
    pub const SET_CARTESIAN_IMPEDANCE: u32 = 6;
    pub const SET_GUIDING_MODE: u32 = 7;
    pub const SET_EE_TO_K: u32 = 8;
    pub const SET_NE_TO_EE: u32 = 9;
    pub const SET_LOAD: u32 = 10;
    pub const SET_FILTERS: u32 = 11;
    pub const AUTOMATIC_ERROR_RECOVERY: u32 = 12;
    pub const LOAD_MODEL_LIBRARY: u32 = 13;
}

/// Whole request size (header included) of each command, or None for an unknown one.
pub fn request_size(cmd: u32) -> Option<usize> {
    let f = 8; // one f64
    Some(
        HEADER_SIZE
            + match cmd {
                command::CONNECT => 4,
                command::MOVE => 4 + 4 + 2 * 3 * f,
                command::STOP_MOVE | command::AUTOMATIC_ERROR_RECOVERY => 0,
                command::GET_CARTESIAN_LIMIT => 4,
                command::SET_COLLISION_BEHAVIOR => 4 * 7 * f + 4 * 6 * f,
                command::SET_JOINT_IMPEDANCE => 7 * f,
                command::SET_CARTESIAN_IMPEDANCE => 6 * f,
                command::SET_GUIDING_MODE => 7,
                command::SET_EE_TO_K | command::SET_NE_TO_EE => 16 * f,
                command::SET_LOAD => f + 3 * f + 9 * f,
                command::SET_FILTERS => 5 * f,
                command::LOAD_MODEL_LIBRARY => 2,
                _ => return None,
            },
    )
}

/// `Move` status byte.
pub mod move_status {
    pub const SUCCESS: u8 = 0;
    pub const MOTION_STARTED: u8 = 1;
    pub const PREEMPTED: u8 = 2;
    pub const COMMAND_NOT_POSSIBLE_REJECTED: u8 = 3;
    pub const START_AT_SINGULAR_POSE_REJECTED: u8 = 4;
    pub const INVALID_ARGUMENT_REJECTED: u8 = 5;
    pub const REFLEX_ABORTED: u8 = 6;
    pub const EMERGENCY_ABORTED: u8 = 7;
    pub const INPUT_ERROR_ABORTED: u8 = 8;
    pub const ABORTED: u8 = 9;
}

/// `StopMove` status byte.
pub mod stop_status {
    pub const SUCCESS: u8 = 0;
    pub const COMMAND_NOT_POSSIBLE_REJECTED: u8 = 1;
    pub const EMERGENCY_ABORTED: u8 = 2;
    pub const REFLEX_ABORTED: u8 = 3;
    pub const ABORTED: u8 = 4;
}

/// `AutomaticErrorRecovery` status byte.
pub mod recovery_status {
    pub const SUCCESS: u8 = 0;
    pub const COMMAND_NOT_POSSIBLE_REJECTED: u8 = 1;
    pub const MANUAL_ERROR_RECOVERY_REQUIRED_REJECTED: u8 = 2;
    pub const REFLEX_ABORTED: u8 = 3;
    pub const EMERGENCY_ABORTED: u8 = 4;
    pub const ABORTED: u8 = 5;
}

/// Status byte of the setters (`SetCollisionBehavior`, `SetJointImpedance`, ...).
pub mod setter_status {
    pub const SUCCESS: u8 = 0;
    pub const COMMAND_NOT_POSSIBLE_REJECTED: u8 = 1;
    pub const INVALID_ARGUMENT_REJECTED: u8 = 2;
}

/// `Move` request's controller mode (`u32`).
pub mod move_controller {
    pub const JOINT_IMPEDANCE: u32 = 0;
    pub const CARTESIAN_IMPEDANCE: u32 = 1;
    pub const EXTERNAL_CONTROLLER: u32 = 2;
}

/// `Move` request's motion generator mode (`u32`).
pub mod move_generator {
    pub const JOINT_POSITION: u32 = 0;
    pub const JOINT_VELOCITY: u32 = 1;
    pub const CARTESIAN_POSITION: u32 = 2;
    pub const CARTESIAN_VELOCITY: u32 = 3;
}

/// Robot state's `motion_generator_mode` (`u8`).
pub mod generator_mode {
    pub const IDLE: u8 = 0;
    pub const JOINT_POSITION: u8 = 1;
    pub const JOINT_VELOCITY: u8 = 2;
    pub const CARTESIAN_POSITION: u8 = 3;
    pub const CARTESIAN_VELOCITY: u8 = 4;
}

/// Robot state's `controller_mode` (`u8`).
pub mod controller_mode {
    pub const JOINT_IMPEDANCE: u8 = 0;
    pub const CARTESIAN_IMPEDANCE: u8 = 1;
    pub const EXTERNAL_CONTROLLER: u8 = 2;
    pub const OTHER: u8 = 3;
}

/// Robot state's `robot_mode` (`u8`).
pub mod robot_mode {
    pub const OTHER: u8 = 0;
    pub const IDLE: u8 = 1;
    pub const MOVE: u8 = 2;
    pub const GUIDING: u8 = 3;
    pub const REFLEX: u8 = 4;
    pub const USER_STOPPED: u8 = 5;
    pub const AUTOMATIC_ERROR_RECOVERY: u8 = 6;
}

/// Number of error flags (and of reflex-reason flags) in the robot state.
pub const ERROR_COUNT: usize = 41;

/// Names of the error flags, by index, as libfranka spells them (`franka::Errors`).
pub const ERROR_NAMES: [&str; ERROR_COUNT] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_j_range_violation",
    "instability_detection",
    "joint_move_in_wrong_direction",
    "cartesian_spline_violation",
    "joint_via_plan_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

/// Indices into [`ERROR_NAMES`] the fake raises.
pub mod error {
    pub const JOINT_REFLEX: usize = 6;
    pub const CARTESIAN_REFLEX: usize = 7;
    pub const START_POSE_INVALID: usize = 11;
    pub const POSITION_LIMITS: usize = 12;
    pub const VELOCITY_LIMITS: usize = 13;
    pub const VELOCITY_DISCONTINUITY: usize = 14;
    pub const ACCELERATION_DISCONTINUITY: usize = 15;
    pub const COMMUNICATION_CONSTRAINTS: usize = 25;
}

/// Bytes of one robot state datagram: `message_id` (u64), 284 f64 (poses, loads,
/// torques, joint vectors, Cartesian vectors, motor positions), two mode bytes, 41 error
/// flags, 41 reflex-reason flags, `robot_mode` (u8), `control_command_success_rate`.
pub const STATE_SIZE: usize = 8 + 284 * 8 + 2 + 2 * ERROR_COUNT + 1 + 8;
/// Bytes of one robot command datagram: `message_id` (u64), the motion generator
/// command (`q_c`, `dq_c` 7 each, `O_T_EE_c` 16, `O_dP_EE_c` 6, `elbow_c` 2, two flags)
/// and the controller command (`tau_J_d`, 7).
pub const COMMAND_SIZE: usize = 8 + (7 + 7 + 16 + 6 + 2) * 8 + 2 + 7 * 8;

/// The fields of a robot state the fake fills; the rest go out as zeros.
/// Poses are 4x4 column-major, metres; joint vectors rad, rad/s, rad/s².
#[derive(Debug, Clone, PartialEq)]
#[allow(non_snake_case)]
pub struct StateOut {
    pub message_id: u64,
    /// Measured end-effector pose in the base frame.
    pub O_T_EE: [f64; 16],
    /// Last desired end-effector pose.
    pub O_T_EE_d: [f64; 16],
    /// End-effector frame in the flange frame (`F_T_NE * NE_T_EE`).
    pub F_T_EE: [f64; 16],
    /// Stiffness frame in the end-effector frame.
    pub EE_T_K: [f64; 16],
    /// Nominal end effector (set in Desk) in the flange frame.
    pub F_T_NE: [f64; 16],
    /// End effector in the nominal end-effector frame (`SetNeToEe`).
    pub NE_T_EE: [f64; 16],
    pub q: [f64; 7],
    pub q_d: [f64; 7],
    pub dq: [f64; 7],
    pub dq_d: [f64; 7],
    pub ddq_d: [f64; 7],
    pub motion_generator_mode: u8,
    pub controller_mode: u8,
    pub errors: [bool; ERROR_COUNT],
    pub reflex_reason: [bool; ERROR_COUNT],
    pub robot_mode: u8,
    pub control_command_success_rate: f64,
}

struct Writer(Vec<u8>);

impl Writer {
    fn f(&mut self, v: &[f64]) {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn zeros(&mut self, n_f64: usize) {
        self.0.resize(self.0.len() + 8 * n_f64, 0);
    }
    fn flags(&mut self, v: &[bool]) {
        self.0.extend(v.iter().map(|&b| b as u8));
    }
}

impl StateOut {
    /// The datagram, in the order of libfranka's `RobotState` message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(STATE_SIZE));
        w.0.extend_from_slice(&self.message_id.to_le_bytes());
        w.f(&self.O_T_EE);
        w.f(&self.O_T_EE_d);
        w.f(&self.F_T_EE);
        w.f(&self.EE_T_K);
        w.f(&self.F_T_NE);
        w.f(&self.NE_T_EE);
        // m_ee, I_ee[9], F_x_Cee[3], m_load, I_load[9], F_x_Cload[3]
        w.zeros(26);
        // elbow[2], elbow_d[2]
        w.zeros(4);
        // tau_J, tau_J_d, dtau_J
        w.zeros(21);
        w.f(&self.q);
        w.f(&self.q_d);
        w.f(&self.dq);
        w.f(&self.dq_d);
        w.f(&self.ddq_d);
        // joint_contact[7], cartesian_contact[6], joint_collision[7], cartesian_collision[6],
        // tau_ext_hat_filtered[7], O_F_ext_hat_K[6], K_F_ext_hat_K[6], O_dP_EE_d[6],
        // O_ddP_O[3], elbow_c[2], delbow_c[2], ddelbow_c[2]
        w.zeros(7 + 6 + 7 + 6 + 7 + 6 + 6 + 6 + 3 + 2 + 2 + 2);
        // O_T_EE_c: the commanded pose, which a joint motion leaves at O_T_EE_d.
        w.f(&self.O_T_EE_d);
        // O_dP_EE_c[6], O_ddP_EE_c[6]
        w.zeros(12);
        // theta (motor positions; equal to q on the fake), dtheta
        w.f(&self.q);
        w.f(&self.dq);
        w.0.push(self.motion_generator_mode);
        w.0.push(self.controller_mode);
        w.flags(&self.errors);
        w.flags(&self.reflex_reason);
        w.0.push(self.robot_mode);
        w.f(&[self.control_command_success_rate]);
        debug_assert_eq!(w.0.len(), STATE_SIZE);
        w.0
    }
}

/// A decoded robot command datagram (the parts a joint-position motion uses).
#[derive(Debug, Clone, PartialEq)]
pub struct CommandIn {
    /// `message_id` of the state this command answers.
    pub message_id: u64,
    /// Commanded joint positions, rad.
    pub q_c: [f64; 7],
    /// Commanded joint velocities, rad/s.
    pub dq_c: [f64; 7],
    /// The client's last command of this motion.
    pub motion_generation_finished: bool,
}

/// Little-endian reader over a byte slice; every read checks the length.
pub struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Reader { bytes, at: 0 }
    }
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.bytes.get(self.at..self.at + n)?;
        self.at += n;
        Some(s)
    }
    pub fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }
    pub fn u16(&mut self) -> Option<u16> {
        self.take(2)
            .and_then(|b| b.try_into().ok())
            .map(u16::from_le_bytes)
    }
    pub fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .and_then(|b| b.try_into().ok())
            .map(u32::from_le_bytes)
    }
    pub fn u64(&mut self) -> Option<u64> {
        self.take(8)
            .and_then(|b| b.try_into().ok())
            .map(u64::from_le_bytes)
    }
    pub fn f64(&mut self) -> Option<f64> {
        self.take(8)
            .and_then(|b| b.try_into().ok())
            .map(f64::from_le_bytes)
    }
    pub fn f64s<const N: usize>(&mut self) -> Option<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Some(out)
    }
    pub fn skip(&mut self, n: usize) -> Option<()> {
        self.take(n).map(|_| ())
    }
}

impl CommandIn {
    /// Decodes a command datagram; None unless it is exactly [`COMMAND_SIZE`] bytes.
    pub fn decode(bytes: &[u8]) -> Option<CommandIn> {
        if bytes.len() != COMMAND_SIZE {
            return None;
        }
        let mut r = Reader::new(bytes);
        let message_id = r.u64()?;
        let q_c = r.f64s::<7>()?;
        let dq_c = r.f64s::<7>()?;
        r.skip((16 + 6 + 2) * 8)?; // O_T_EE_c, O_dP_EE_c, elbow_c
        let _valid_elbow = r.u8()?;
        let finished = r.u8()?;
        Some(CommandIn {
            message_id,
            q_c,
            dq_c,
            motion_generation_finished: finished != 0,
        })
    }
}

/// TCP header of a request or response.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub command: u32,
    pub command_id: u32,
    /// Whole message size, header included, bytes.
    pub size: u32,
}

impl Header {
    pub fn decode(b: &[u8; HEADER_SIZE]) -> Header {
        let w = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Header {
            command: w(0),
            command_id: w(4),
            size: w(8),
        }
    }
}

/// A response: the request's header fields with `size` set, then `body`.
pub fn response(command: u32, command_id: u32, body: &[u8]) -> Vec<u8> {
    let size = (HEADER_SIZE + body.len()) as u32;
    let mut out = Vec::with_capacity(size as usize);
    out.extend_from_slice(&command.to_le_bytes());
    out.extend_from_slice(&command_id.to_le_bytes());
    out.extend_from_slice(&size.to_le_bytes());
    out.extend_from_slice(body);
    out
}

/// Column-major 4x4 (libfranka's layout) from a row-major matrix.
pub fn column_major(m: &[[f64; 4]; 4]) -> [f64; 16] {
    let mut out = [0.0; 16];
    for (c, col) in out.chunks_mut(4).enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = m[r][c];
        }
    }
    out
}

/// Row-major 4x4 from libfranka's column-major layout.
pub fn row_major(m: &[f64; 16]) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[4 * c + r];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_match_libfranka_0_9() {
        // libfranka 0.9's RobotState message and RobotCommand, packed.
        assert_eq!(STATE_SIZE, 2373);
        assert_eq!(COMMAND_SIZE, 370);
        assert_eq!(request_size(command::CONNECT), Some(16));
        assert_eq!(request_size(command::MOVE), Some(68));
        assert_eq!(request_size(command::SET_COLLISION_BEHAVIOR), Some(428));
        assert_eq!(request_size(command::SET_GUIDING_MODE), Some(19));
        assert_eq!(request_size(99), None);
        let s = StateOut {
            message_id: 7,
            O_T_EE: [0.0; 16],
            O_T_EE_d: [0.0; 16],
            F_T_EE: [0.0; 16],
            EE_T_K: [0.0; 16],
            F_T_NE: [0.0; 16],
            NE_T_EE: [0.0; 16],
            q: [1.0; 7],
            q_d: [0.0; 7],
            dq: [0.0; 7],
            dq_d: [0.0; 7],
            ddq_d: [0.0; 7],
            motion_generator_mode: 0,
            controller_mode: 3,
            errors: [false; ERROR_COUNT],
            reflex_reason: [false; ERROR_COUNT],
            robot_mode: robot_mode::IDLE,
            control_command_success_rate: 1.0,
        };
        let b = s.encode();
        assert_eq!(b.len(), STATE_SIZE);
        // q starts after message_id, 6 poses, 26 + 4 + 21 f64.
        let q_at = 8 + (96 + 26 + 4 + 21) * 8;
        assert_eq!(b[q_at..q_at + 8], 1.0f64.to_le_bytes());
        assert_eq!(b[STATE_SIZE - 9], robot_mode::IDLE);
    }

    #[test]
    fn column_major_round_trip() {
        let m = [
            [1.0, 2.0, 3.0, 4.0],
            [5.0, 6.0, 7.0, 8.0],
            [9.0, 10.0, 11.0, 12.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let c = column_major(&m);
        assert_eq!(&c[..4], &[1.0, 5.0, 9.0, 0.0]);
        assert_eq!(&c[12..], &[4.0, 8.0, 12.0, 1.0]);
        assert_eq!(row_major(&c), m);
    }

    #[test]
    fn command_decode_checks_length() {
        let mut b = vec![0u8; COMMAND_SIZE];
        b[..8].copy_from_slice(&42u64.to_le_bytes());
        b[8..16].copy_from_slice(&0.5f64.to_le_bytes());
        b[8 + 38 * 8 + 1] = 1;
        let c = CommandIn::decode(&b).unwrap();
        assert_eq!(c.message_id, 42);
        assert_eq!(c.q_c[0], 0.5);
        assert!(c.motion_generation_finished);
        assert!(CommandIn::decode(&b[1..]).is_none());
    }
}
