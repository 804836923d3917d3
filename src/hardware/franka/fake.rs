//! A fake Franka Panda controller speaking the research interface of system version
//! 4.x (libfranka 0.9, research-interface version 5; layouts in [`super::protocol`])
//! on one loopback address, driving seven simulated joints at 1 kHz.
//!
//! What it does as the robot does (as far as libfranka's side of the protocol shows):
//! * TCP command port 1337 on its address: `Connect` with the version check, `Move`
//!   (answered `MotionStarted` at once and `Success` when the client's command carries
//!   `motion_generation_finished`), `StopMove`, the setters (collision behaviour,
//!   impedances, guiding mode, EE/K frames, load, filters; refused during a motion),
//!   `AutomaticErrorRecovery`, `GetCartesianLimit`; `LoadModelLibrary` is answered with
//!   the error status (the fake has no model library to give).
//! * UDP: one robot state a millisecond to the client's UDP port, `message_id` counting
//!   milliseconds since start; a command counts only if its `message_id` is that of the
//!   state sent last (a late one is a lost cycle), `control_command_success_rate` kept over the last
//!   100 cycles, and a motion that gets no command for
//!   [`FakeFrankaConfig::max_missed_cycles`] cycles in a row ends in a
//!   `communication_constraints_violation` reflex.
//! * Joint-position motion generation checks every command like the controller does:
//!   the first command must be the start pose (`..._start_pose_invalid`), positions
//!   inside the joint limits, velocity, acceleration (`velocity_discontinuity`) and jerk
//!   (`acceleration_discontinuity`) within the Panda's limits. A violation is a reflex.
//!   The derivatives (also reported as `dq_d`, `ddq_d`, which libfranka's rate limiter
//!   reads) are differences over the commands' own times (`message_id`), so a cycle
//!   whose command was lost does not turn a smooth motion into a jump; how the real
//!   controller treats lost cycles is not documented, this is the fake's choice.
//! * A reflex or a user stop halts the joints where they are, ends the motion with
//!   `ReflexAborted` / `EmergencyAborted` and stays latched (robot mode `Reflex`) until
//!   an `AutomaticErrorRecovery`; a released user stop returns to `Idle`.
//! * The joints follow the commanded positions through a first-order lag
//!   ([`FakeFrankaConfig::tracking_time_constant`]), standing for the joint impedance
//!   controller; at rest they hold the desired position once within 1e-4 rad.
//! * The fake runs whole 1 ms cycles: when its thread is late its clock runs slow
//!   rather than skipping cycles, so only the client's lateness loses cycles. A lost
//!   cycle of a motion continues the desired state with constant acceleration (FCI's
//!   model, per libfranka's rate limiter), with constant velocity after 3 in a row.
//!
//! Modelling choices, not claims about the real controller: only the joint-position
//! motion generator is implemented (other `Move` modes are refused with
//! `CommandNotPossibleRejected`); `StopMove` answers `Success` whenever the robot is
//! connected, also when no motion runs (libfranka-rs 0.9 panics on any other answer);
//! `StopMove` during a motion holds the joints at once and answers the `Move` with
//! `Aborted`; one client connection is served at a time (a second waits until the
//! first closes); torques, contacts and Cartesian velocities are reported as zeros.
//!
//! libfranka connects to port 1337 of an address and nothing else, so parallel fakes
//! bind distinct loopback addresses (`127.0.0.2`, `127.0.0.3`, ... all route to `lo`
//! on Linux).
//!
//! Why one long file: the command port and the 1 kHz UDP loop are two halves of one
//! simulated controller and share its private state and fault switches; the unit tests
//! are the last sixth.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{IpAddr, Shutdown, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::protocol::{
    self, COMMAND_PORT, CommandIn, ERROR_COUNT, HEADER_SIZE, Header, Reader, StateOut, command,
    controller_mode, generator_mode, move_controller, move_generator, move_status, recovery_status,
    robot_mode, setter_status, stop_status,
};
use crate::hardware::robot::JointLimits;

/// Forward kinematics supplied by the caller: joint angles → `T_base_flange`
/// (row-major, metres).
pub type Kinematics = Box<dyn Fn(&[f64]) -> [[f64; 4]; 4] + Send + Sync>;

/// The Panda's jerk limits per joint, rad/s³ (Franka's datasheet; libfranka's
/// `kMaxJointJerk` plus its margin).
pub const PANDA_MAX_JERK: [f64; 7] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];

/// Configuration of a [`FakeFranka`].
pub struct FakeFrankaConfig {
    /// Address to bind port 1337 (TCP) and the state stream (UDP) on.
    pub address: IpAddr,
    /// Research-interface version the fake reports; a client of another version is
    /// refused with `IncompatibleLibraryVersion`.
    pub version: u16,
    /// Initial joint positions, rad.
    pub initial_q: [f64; 7],
    /// Flange pose of the simulated arm.
    pub kinematics: Kinematics,
    /// Nominal end effector in the flange frame (`F_T_NE`, row-major): what Desk's end
    /// effector setting gives; the default is the Franka Hand's (0.1034 m along z,
    /// rotated -45° about z).
    pub f_t_ne: [[f64; 4]; 4],
    /// Joint position limits and the velocity and acceleration limits the motion
    /// generator checks (the Panda's by default).
    pub limits: JointLimits,
    /// Jerk limits the motion generator checks, rad/s³.
    pub max_jerk: [f64; 7],
    /// Consecutive cycles without a command that end a motion in a
    /// `communication_constraints_violation` reflex.
    pub max_missed_cycles: u32,
    /// Time constant of the joints following the commanded positions, s.
    pub tracking_time_constant: f64,
}

/// The Panda's joint limits (Franka's datasheet, the same as `config/robots/panda.toml`).
pub fn panda_limits() -> JointLimits {
    JointLimits {
        lower: vec![
            -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
        ],
        upper: vec![2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
        max_velocity: vec![2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        max_acceleration: vec![15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
    }
}

/// The Franka Hand's `F_T_NE`: 0.1034 m along the flange's z, rotated -45° about z.
pub fn franka_hand_f_t_ne() -> [[f64; 4]; 4] {
    let (s, c) = (-std::f64::consts::FRAC_PI_4).sin_cos();
    [
        [c, -s, 0.0, 0.0],
        [s, c, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.1034],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

impl FakeFrankaConfig {
    /// A fake on `address` with the arm at `initial_q`, flange pose from `kinematics`,
    /// the Franka Hand mounted, the Panda's limits, 20 missed cycles to a
    /// communication reflex and a 3 ms tracking lag.
    pub fn new(address: IpAddr, initial_q: [f64; 7], kinematics: Kinematics) -> Self {
        FakeFrankaConfig {
            address,
            version: protocol::VERSION,
            initial_q,
            kinematics,
            f_t_ne: franka_hand_f_t_ne(),
            limits: panda_limits(),
            max_jerk: PANDA_MAX_JERK,
            max_missed_cycles: 20,
            tracking_time_constant: 0.003,
        }
    }
}

/// Faults to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The controller drops off the network: the TCP connection is closed, the state
    /// stream stops and port 1337 refuses connections until [`FakeFrankaHandle::clear`].
    /// A motion in progress ends in a communication reflex, as commands stop arriving.
    Disconnect,
    /// A collision reflex (`joint_reflex`): the joints halt, the motion ends with
    /// `ReflexAborted`, robot mode `Reflex` until an error recovery.
    Reflex,
    /// The state stream stops (TCP stays up) until cleared; a motion in progress ends
    /// in a communication reflex, as commands stop arriving.
    StalledStream,
    /// The user stop is pressed: the joints halt, the motion ends with
    /// `EmergencyAborted`, robot mode `UserStopped` until cleared (released).
    UserStop,
}

/// Errors starting a fake.
#[derive(Debug, thiserror::Error)]
pub enum FakeFrankaError {
    #[error(
        "cannot bind {what} on {address}: {source} (another fake or robot server on that address? use another 127.0.0.N)"
    )]
    Bind {
        what: &'static str,
        address: IpAddr,
        source: std::io::Error,
    },
    #[error("cannot start the fake's threads: {0}")]
    Thread(std::io::Error),
}

/// Counters of what the fake has seen, for tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FakeFrankaStats {
    /// Accepted `Connect` requests.
    pub connects: u64,
    /// `Move` requests (accepted or not).
    pub moves: u64,
    /// `StopMove` requests.
    pub stop_moves: u64,
    /// `AutomaticErrorRecovery` requests.
    pub recoveries: u64,
    /// Setter requests (collision behaviour, impedances, ...).
    pub setters: u64,
    /// Robot commands received over UDP.
    pub commands: u64,
    /// Of these, commands that did not answer the state sent last (dropped).
    pub late_commands: u64,
    /// States sent.
    pub states: u64,
    /// Requests the fake could not parse (it closed the connection after each).
    pub protocol_errors: Vec<String>,
}

struct Client {
    writer: TcpStream,
    udp_to: SocketAddr,
}

struct Motion {
    command_id: u32,
    start_q: [f64; 7],
    /// No command applied yet.
    first: bool,
    /// Cycles in a row without a command.
    missed: u32,
    /// Lost cycles in a row extrapolated so far (see [`extrapolate`]).
    lost_in_a_row: u32,
}

struct Sim {
    q: [f64; 7],
    dq: [f64; 7],
    q_d: [f64; 7],
    dq_d: [f64; 7],
    ddq_d: [f64; 7],
    robot_mode: u8,
    generator: u8,
    controller: u8,
    errors: [bool; ERROR_COUNT],
    last_motion_errors: [bool; ERROR_COUNT],
    message_id: u64,
    motion: Option<Motion>,
    /// Latest command received, not yet applied.
    pending: Option<CommandIn>,
    last_accepted_id: u64,
    history: VecDeque<bool>,
    client: Option<Client>,
    stalled: bool,
    unreachable: bool,
    guiding: bool,
    armed: Option<(Fault, f64)>,
    fired_at: Option<Instant>,
    ne_t_ee: [f64; 16],
    ee_t_k: [f64; 16],
    stats: FakeFrankaStats,
}

struct Shared {
    cfg: FakeFrankaConfig,
    sim: Mutex<Sim>,
    shutdown: AtomicBool,
    udp: UdpSocket,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Sim> {
        self.sim.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Starts fakes; see [`FakeFrankaHandle`].
pub struct FakeFranka;

/// A running fake. Dropping it stops its threads and frees the address.
pub struct FakeFrankaHandle {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

const IDENTITY: [f64; 16] = [
    1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
];

fn bind_listener(address: IpAddr) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind((address, COMMAND_PORT))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

impl FakeFranka {
    /// Binds TCP `address:1337` and a UDP socket on `address`, then starts the
    /// acceptor and the 1 kHz simulation threads.
    pub fn start(cfg: FakeFrankaConfig) -> Result<FakeFrankaHandle, FakeFrankaError> {
        let address = cfg.address;
        let listener = bind_listener(address).map_err(|source| FakeFrankaError::Bind {
            what: "TCP port 1337",
            address,
            source,
        })?;
        let udp = UdpSocket::bind((address, 0))
            .and_then(|u| u.set_nonblocking(true).map(|_| u))
            .map_err(|source| FakeFrankaError::Bind {
                what: "a UDP socket",
                address,
                source,
            })?;
        let q = cfg.initial_q;
        let sim = Sim {
            q,
            dq: [0.0; 7],
            q_d: q,
            dq_d: [0.0; 7],
            ddq_d: [0.0; 7],
            robot_mode: robot_mode::IDLE,
            generator: generator_mode::IDLE,
            controller: controller_mode::JOINT_IMPEDANCE,
            errors: [false; ERROR_COUNT],
            last_motion_errors: [false; ERROR_COUNT],
            message_id: 0,
            motion: None,
            pending: None,
            last_accepted_id: 0,
            history: VecDeque::with_capacity(100),
            client: None,
            stalled: false,
            unreachable: false,
            guiding: false,
            armed: None,
            fired_at: None,
            ne_t_ee: IDENTITY,
            ee_t_k: IDENTITY,
            stats: FakeFrankaStats::default(),
        };
        let shared = Arc::new(Shared {
            cfg,
            sim: Mutex::new(sim),
            shutdown: AtomicBool::new(false),
            udp,
        });
        let s1 = shared.clone();
        let acceptor = std::thread::Builder::new()
            .name("fake-franka-tcp".into())
            .spawn(move || tcp_loop(s1, listener))
            .map_err(FakeFrankaError::Thread)?;
        let s2 = shared.clone();
        let sim = std::thread::Builder::new()
            .name("fake-franka-1khz".into())
            .spawn(move || sim_loop(s2))
            .map_err(FakeFrankaError::Thread)?;
        Ok(FakeFrankaHandle {
            shared,
            threads: vec![acceptor, sim],
        })
    }
}

impl FakeFrankaHandle {
    /// The address the fake listens on (port 1337).
    pub fn address(&self) -> IpAddr {
        self.shared.cfg.address
    }

    /// Measured joint positions (rad) and velocities (rad/s) of the simulated arm.
    pub fn joints(&self) -> ([f64; 7], [f64; 7]) {
        let s = self.shared.lock();
        (s.q, s.dq)
    }

    /// Whether the simulated arm is at rest (no motion, every |dq| below 1e-6 rad/s).
    pub fn arm_still(&self) -> bool {
        let s = self.shared.lock();
        s.motion.is_none() && s.dq.iter().all(|v| v.abs() < 1e-6)
    }

    /// The robot mode byte it reports ([`protocol::robot_mode`]).
    pub fn robot_mode(&self) -> u8 {
        self.shared.lock().robot_mode
    }

    /// Names of the flags in `last_motion_errors` (the reflex reasons of the last motion).
    pub fn last_motion_errors(&self) -> Vec<&'static str> {
        names(&self.shared.lock().last_motion_errors)
    }

    /// What the fake has seen.
    pub fn stats(&self) -> FakeFrankaStats {
        self.shared.lock().stats.clone()
    }

    /// Fires `fault` now.
    pub fn inject(&self, fault: Fault) {
        let mut s = self.shared.lock();
        fire(&mut s, fault);
    }

    /// Fires `fault` once a motion's commanded joints have travelled 0.4 rad (on the
    /// joint that moved most) from where the motion started.
    pub fn inject_mid_move(&self, fault: Fault) {
        self.inject_after(fault, 0.4);
    }

    /// Fires `fault` once a motion's commanded joints have travelled `travel` rad.
    pub fn inject_after(&self, fault: Fault, travel: f64) {
        let mut s = self.shared.lock();
        s.armed = Some((fault, travel));
        s.fired_at = None;
    }

    /// When the last injected fault fired.
    pub fn fault_fired_at(&self) -> Option<Instant> {
        self.shared.lock().fired_at
    }

    /// Clears what the injected faults hold: the stream resumes, port 1337 accepts
    /// again, a pressed user stop is released. A reflex stays latched until the client
    /// runs an error recovery, as on the robot.
    pub fn clear(&self) {
        let mut s = self.shared.lock();
        s.armed = None;
        s.stalled = false;
        s.unreachable = false;
        if s.robot_mode == robot_mode::USER_STOPPED {
            s.robot_mode = robot_mode::IDLE;
        }
    }

    /// Someone holds the pilot's guiding button (robot mode `Guiding` while idle).
    pub fn set_guiding(&self, on: bool) {
        let mut s = self.shared.lock();
        s.guiding = on;
        if on && s.robot_mode == robot_mode::IDLE {
            s.robot_mode = robot_mode::GUIDING;
        } else if !on && s.robot_mode == robot_mode::GUIDING {
            s.robot_mode = robot_mode::IDLE;
        }
    }

    /// Stops the threads and frees the address.
    pub fn shutdown(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let mut s = self.shared.lock();
        if let Some(c) = s.client.take() {
            let _ = c.writer.shutdown(Shutdown::Both);
        }
    }
}

impl Drop for FakeFrankaHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn names(flags: &[bool; ERROR_COUNT]) -> Vec<&'static str> {
    flags
        .iter()
        .zip(protocol::ERROR_NAMES)
        .filter(|(f, _)| **f)
        .map(|(_, n)| n)
        .collect()
}

/// Sends a TCP response to the connected client (dropping the client if that fails).
fn respond(s: &mut Sim, cmd: u32, id: u32, body: &[u8]) {
    let bytes = protocol::response(cmd, id, body);
    let failed = match &mut s.client {
        Some(c) => c.writer.write_all(&bytes).is_err(),
        None => false,
    };
    if failed {
        s.client = None;
    }
}

/// Ends the motion in progress with a Move response of `status`, holding the joints
/// where they are.
fn end_motion(s: &mut Sim, status: u8) {
    if let Some(m) = s.motion.take() {
        s.generator = generator_mode::IDLE;
        s.q_d = s.q;
        s.dq_d = [0.0; 7];
        s.ddq_d = [0.0; 7];
        s.dq = [0.0; 7];
        s.pending = None;
        respond(s, command::MOVE, m.command_id, &[status]);
    }
}

/// A reflex with the given error flags: joints halt, the motion is aborted, the mode
/// latches at Reflex.
fn reflex(s: &mut Sim, flags: &[usize]) {
    let mut e = [false; ERROR_COUNT];
    for &i in flags {
        e[i] = true;
    }
    s.errors = e;
    s.last_motion_errors = e;
    s.robot_mode = robot_mode::REFLEX;
    end_motion(s, move_status::REFLEX_ABORTED);
    s.q_d = s.q;
    s.dq = [0.0; 7];
}

fn fire(s: &mut Sim, fault: Fault) {
    s.armed = None;
    s.fired_at = Some(Instant::now());
    match fault {
        Fault::Disconnect => {
            s.unreachable = true;
            if let Some(c) = s.client.take() {
                let _ = c.writer.shutdown(Shutdown::Both);
            }
        }
        Fault::Reflex => reflex(s, &[protocol::error::JOINT_REFLEX]),
        Fault::StalledStream => s.stalled = true,
        Fault::UserStop => {
            s.robot_mode = robot_mode::USER_STOPPED;
            end_motion(s, move_status::EMERGENCY_ABORTED);
            s.q_d = s.q;
            s.dq = [0.0; 7];
        }
    }
}

/// One motion-generator command: the controller's checks, then the new desired state.
fn apply_command(shared: &Shared, s: &mut Sim, c: &CommandIn) {
    let cfg = &shared.cfg;
    let Some(m) = s.motion.as_ref() else {
        return;
    };
    let mut violation: Option<usize> = None;
    // One cycle (1 ms) after the desired state the client was sent: the same model
    // libfranka's rate limiter uses when it shapes the command.
    let dt = 1e-3;
    let mut dq = [0.0; 7];
    let mut ddq = [0.0; 7];
    if m.first {
        let off = c
            .q_c
            .iter()
            .zip(&m.start_q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if off > 1e-3 {
            violation = Some(protocol::error::START_POSE_INVALID);
        }
    }
    for i in 0..7 {
        dq[i] = (c.q_c[i] - s.q_d[i]) / dt;
        ddq[i] = (dq[i] - s.dq_d[i]) / dt;
        let jerk = (ddq[i] - s.ddq_d[i]) / dt;
        if dq[i].abs() > cfg.limits.max_velocity[i] {
            violation.get_or_insert(protocol::error::VELOCITY_LIMITS);
        } else if ddq[i].abs() > cfg.limits.max_acceleration[i] {
            violation.get_or_insert(protocol::error::VELOCITY_DISCONTINUITY);
        } else if jerk.abs() > cfg.max_jerk[i] {
            violation.get_or_insert(protocol::error::ACCELERATION_DISCONTINUITY);
        }
    }
    let Some(m) = s.motion.as_mut() else {
        return;
    };
    for i in 0..7 {
        if !(c.q_c[i] >= cfg.limits.lower[i] && c.q_c[i] <= cfg.limits.upper[i]) {
            violation.get_or_insert(protocol::error::POSITION_LIMITS);
        }
    }
    if let Some(v) = violation {
        reflex(s, &[v]);
        return;
    }
    m.first = false;
    m.lost_in_a_row = 0;
    m.missed = 0;
    let travelled = c
        .q_c
        .iter()
        .zip(&m.start_q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    s.q_d = c.q_c;
    s.dq_d = dq;
    s.ddq_d = ddq;
    if c.motion_generation_finished {
        s.robot_mode = robot_mode::IDLE;
        s.dq_d = [0.0; 7];
        s.ddq_d = [0.0; 7];
        if let Some(m) = s.motion.take() {
            s.generator = generator_mode::IDLE;
            respond(s, command::MOVE, m.command_id, &[move_status::SUCCESS]);
        }
        if s.guiding {
            s.robot_mode = robot_mode::GUIDING;
        }
        return;
    }
    if let Some((fault, after)) = s.armed
        && travelled >= after
    {
        fire(s, fault);
    }
}

fn sim_loop(shared: Arc<Shared>) {
    let cfg = &shared.cfg;
    let mut buf = [0u8; 4096];
    let mut next = Instant::now();
    while !shared.shutdown.load(Ordering::SeqCst) {
        next += Duration::from_millis(1);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(50) {
            next = now; // far behind (machine paused): do not race to catch up
        }
        let mut s = shared.lock();
        // Commands that arrived during the cycle. Only one answering the state sent
        // last counts; one for an older state came too late and is dropped (a lost
        // cycle), else it would be applied after the client had already computed the
        // next command from the state that did not contain it.
        while let Ok((n, _from)) = shared.udp.recv_from(&mut buf) {
            if let Some(c) = CommandIn::decode(&buf[..n]) {
                s.stats.commands += 1;
                if c.message_id == s.message_id && c.message_id > s.last_accepted_id {
                    s.last_accepted_id = c.message_id;
                    s.pending = Some(c);
                } else {
                    s.stats.late_commands += 1;
                }
            }
        }
        // One logical 1 ms cycle an iteration: when this thread runs late the fake's
        // clock (message ids, `time`) runs slow, but its cycles stay whole, as on a
        // real-time controller; only the client's lateness loses cycles.
        let id = s.message_id + 1;
        let dt = 1e-3;
        if s.motion.is_some() {
            match s.pending.take() {
                Some(c) => {
                    record(&mut s, true);
                    apply_command(&shared, &mut s, &c);
                }
                None => {
                    record(&mut s, false);
                    let max = cfg.max_missed_cycles;
                    let over = s.motion.as_mut().is_some_and(|m| {
                        m.missed += 1;
                        m.missed > max
                    });
                    if over {
                        reflex(&mut s, &[protocol::error::COMMUNICATION_CONSTRAINTS]);
                    } else {
                        extrapolate(&mut s, dt);
                    }
                }
            }
        } else {
            s.pending = None;
        }
        // Joints follow q_d through a first-order lag; at rest they hold q_d once within
        // 1e-4 rad (the fake's in-position band; without it the lag would creep forever).
        let k = 1.0 - (-dt / cfg.tracking_time_constant).exp();
        let band = if s.motion.is_some() { 0.0 } else { 1e-4 };
        for i in 0..7 {
            let q_new = if (s.q_d[i] - s.q[i]).abs() < band {
                s.q_d[i]
            } else {
                s.q[i] + (s.q_d[i] - s.q[i]) * k
            };
            let v = (q_new - s.q[i]) / dt;
            s.q[i] = q_new;
            s.dq[i] = if v.abs() < 1e-9 { 0.0 } else { v };
        }
        s.message_id = id;
        if s.stalled {
            continue;
        }
        let Some(to) = s.client.as_ref().map(|c| c.udp_to) else {
            continue;
        };
        let bytes = state_out(cfg, &s).encode();
        drop(s);
        if shared.udp.send_to(&bytes, to).is_ok() {
            shared.lock().stats.states += 1;
        }
    }
}

/// A cycle of a motion without a command: the desired state goes on with constant
/// acceleration (FCI's model for a lost packet, as libfranka's rate limiter describes
/// it, `kTolNumberPacketsLost`); after 3 lost cycles in a row the fake lets the
/// acceleration go (constant velocity) until commands return or the communication
/// reflex ends the motion. The command that follows is checked against this state.
fn extrapolate(s: &mut Sim, dt: f64) {
    let Some(m) = s.motion.as_mut() else {
        return;
    };
    m.lost_in_a_row += 1;
    if m.first {
        return; // not started: the desired state is the start pose at rest
    }
    if m.lost_in_a_row > 3 {
        s.ddq_d = [0.0; 7];
    }
    for i in 0..7 {
        s.dq_d[i] += s.ddq_d[i] * dt;
        s.q_d[i] += s.dq_d[i] * dt;
    }
}

fn record(s: &mut Sim, ok: bool) {
    if s.history.len() == 100 {
        s.history.pop_front();
    }
    s.history.push_back(ok);
}

fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut o = [[0.0; 4]; 4];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn state_out(cfg: &FakeFrankaConfig, s: &Sim) -> StateOut {
    let ne_t_ee = protocol::row_major(&s.ne_t_ee);
    let f_t_ee = mul(&cfg.f_t_ne, &ne_t_ee);
    let o_t_ee = mul(&(cfg.kinematics)(&s.q), &f_t_ee);
    let o_t_ee_d = mul(&(cfg.kinematics)(&s.q_d), &f_t_ee);
    let rate = if s.history.is_empty() {
        0.0
    } else {
        s.history.iter().filter(|&&b| b).count() as f64 / s.history.len() as f64
    };
    StateOut {
        message_id: s.message_id,
        O_T_EE: protocol::column_major(&o_t_ee),
        O_T_EE_d: protocol::column_major(&o_t_ee_d),
        F_T_EE: protocol::column_major(&f_t_ee),
        EE_T_K: s.ee_t_k,
        F_T_NE: protocol::column_major(&cfg.f_t_ne),
        NE_T_EE: s.ne_t_ee,
        q: s.q,
        q_d: s.q_d,
        dq: s.dq,
        dq_d: s.dq_d,
        ddq_d: s.ddq_d,
        motion_generator_mode: s.generator,
        controller_mode: s.controller,
        errors: s.errors,
        reflex_reason: s.last_motion_errors,
        robot_mode: s.robot_mode,
        control_command_success_rate: rate,
    }
}

fn tcp_loop(shared: Arc<Shared>, listener: TcpListener) {
    let mut listener = Some(listener);
    while !shared.shutdown.load(Ordering::SeqCst) {
        let unreachable = shared.lock().unreachable;
        if unreachable {
            listener = None; // refuse connections, as a controller off the network
        } else if listener.is_none() {
            listener = bind_listener(shared.cfg.address).ok();
        }
        let accepted = listener.as_ref().map(|l| l.accept());
        match accepted {
            Some(Ok((stream, peer))) => serve(&shared, stream, peer),
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Serves one client connection until it closes, a fault drops it or shutdown.
fn serve(shared: &Shared, stream: TcpStream, peer: SocketAddr) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(Some(Duration::from_millis(10)));
    let Ok(writer) = stream.try_clone() else {
        return;
    };
    let mut stream = stream;
    let mut buf: Vec<u8> = Vec::new();
    let mut chunk = [0u8; 2048];
    let mut connected = false;
    loop {
        if shared.shutdown.load(Ordering::SeqCst) {
            return;
        }
        {
            let s = shared.lock();
            // A Disconnect fault took the client away (or a newer one replaced it).
            if connected && s.client.is_none() {
                let _ = stream.shutdown(Shutdown::Both);
                return;
            }
        }
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                continue;
            }
            Err(_) => break,
        }
        while buf.len() >= HEADER_SIZE {
            let mut h = [0u8; HEADER_SIZE];
            h.copy_from_slice(&buf[..HEADER_SIZE]);
            let header = Header::decode(&h);
            let expected = protocol::request_size(header.command);
            if expected != Some(header.size as usize) {
                let mut s = shared.lock();
                s.stats.protocol_errors.push(format!(
                    "request {header:?}: expected size {expected:?}; connection closed"
                ));
                drop_client(&mut s);
                return;
            }
            if buf.len() < header.size as usize {
                break;
            }
            let msg: Vec<u8> = buf.drain(..header.size as usize).collect();
            let body = &msg[HEADER_SIZE..];
            let mut s = shared.lock();
            if header.command == command::CONNECT {
                let mut r = Reader::new(body);
                let (Some(version), Some(udp_port)) = (r.u16(), r.u16()) else {
                    return;
                };
                let ok = version == shared.cfg.version;
                let Ok(w) = writer.try_clone() else {
                    return;
                };
                // A repeated Connect on this connection starts over.
                drop_client(&mut s);
                s.client = Some(Client {
                    writer: w,
                    udp_to: SocketAddr::new(peer.ip(), udp_port),
                });
                let mut body = vec![if ok { 0 } else { 1 }];
                body.extend_from_slice(&shared.cfg.version.to_le_bytes());
                respond(&mut s, command::CONNECT, header.command_id, &body);
                if !ok {
                    // Refused: the robot closes the connection.
                    s.client = None;
                    return;
                }
                s.stats.connects += 1;
                connected = true;
                continue;
            }
            if !connected {
                s.stats
                    .protocol_errors
                    .push(format!("request {header:?} before Connect"));
                return;
            }
            handle(&mut s, header, body);
        }
    }
    let mut s = shared.lock();
    if connected {
        drop_client(&mut s);
    }
}

fn drop_client(s: &mut Sim) {
    if let Some(c) = s.client.take() {
        let _ = c.writer.shutdown(Shutdown::Both);
    }
}

fn all_finite(r: &mut Reader<'_>, n: usize) -> bool {
    (0..n).all(|_| r.f64().is_some_and(f64::is_finite))
}

/// One request after Connect (size already checked).
fn handle(s: &mut Sim, h: Header, body: &[u8]) {
    let mut r = Reader::new(body);
    let id = h.command_id;
    match h.command {
        command::MOVE => {
            s.stats.moves += 1;
            let (Some(ctrl), Some(gen_)) = (r.u32(), r.u32()) else {
                return;
            };
            let status = match s.robot_mode {
                robot_mode::USER_STOPPED => move_status::EMERGENCY_ABORTED,
                robot_mode::IDLE if s.motion.is_none() => {
                    if gen_ != move_generator::JOINT_POSITION
                        || ctrl == move_controller::EXTERNAL_CONTROLLER
                    {
                        move_status::COMMAND_NOT_POSSIBLE_REJECTED
                    } else if !all_finite(&mut r, 6) {
                        move_status::INVALID_ARGUMENT_REJECTED
                    } else {
                        move_status::MOTION_STARTED
                    }
                }
                _ => move_status::COMMAND_NOT_POSSIBLE_REJECTED,
            };
            if status == move_status::MOTION_STARTED {
                s.motion = Some(Motion {
                    command_id: id,
                    start_q: s.q_d,
                    first: true,
                    missed: 0,
                    lost_in_a_row: 0,
                });
                s.generator = generator_mode::JOINT_POSITION;
                s.controller = if ctrl == move_controller::CARTESIAN_IMPEDANCE {
                    controller_mode::CARTESIAN_IMPEDANCE
                } else {
                    controller_mode::JOINT_IMPEDANCE
                };
                s.robot_mode = robot_mode::MOVE;
                s.last_motion_errors = [false; ERROR_COUNT];
                s.pending = None;
                s.last_accepted_id = s.message_id;
            }
            respond(s, command::MOVE, id, &[status]);
        }
        command::STOP_MOVE => {
            s.stats.stop_moves += 1;
            if s.motion.is_some() {
                s.robot_mode = robot_mode::IDLE;
                end_motion(s, move_status::ABORTED);
            }
            respond(s, command::STOP_MOVE, id, &[stop_status::SUCCESS]);
        }
        command::AUTOMATIC_ERROR_RECOVERY => {
            s.stats.recoveries += 1;
            let status = match s.robot_mode {
                robot_mode::USER_STOPPED => recovery_status::EMERGENCY_ABORTED,
                _ if s.motion.is_some() => recovery_status::COMMAND_NOT_POSSIBLE_REJECTED,
                _ => {
                    s.errors = [false; ERROR_COUNT];
                    s.robot_mode = if s.guiding {
                        robot_mode::GUIDING
                    } else {
                        robot_mode::IDLE
                    };
                    recovery_status::SUCCESS
                }
            };
            respond(s, command::AUTOMATIC_ERROR_RECOVERY, id, &[status]);
        }
        command::GET_CARTESIAN_LIMIT => {
            // Virtual walls are gone from system version 4.x: an inactive, empty wall.
            let mut b = vec![setter_status::SUCCESS];
            b.resize(1 + 3 * 8 + 16 * 8 + 1, 0);
            respond(s, h.command, id, &b);
        }
        command::LOAD_MODEL_LIBRARY => {
            respond(s, h.command, id, &[1]); // LoadModelLibraryStatus::Error
        }
        cmd => {
            s.stats.setters += 1;
            let n_f64 = match cmd {
                command::SET_COLLISION_BEHAVIOR => 4 * 7 + 4 * 6,
                command::SET_JOINT_IMPEDANCE => 7,
                command::SET_CARTESIAN_IMPEDANCE => 6,
                command::SET_EE_TO_K | command::SET_NE_TO_EE => 16,
                command::SET_LOAD => 13,
                command::SET_FILTERS => 5,
                _ => 0, // SetGuidingMode: 7 flags
            };
            let mut check = Reader::new(body);
            let status = if s.motion.is_some() {
                setter_status::COMMAND_NOT_POSSIBLE_REJECTED
            } else if !all_finite(&mut check, n_f64) {
                setter_status::INVALID_ARGUMENT_REJECTED
            } else {
                if (cmd == command::SET_NE_TO_EE || cmd == command::SET_EE_TO_K)
                    && let Some(m) = r.f64s::<16>()
                {
                    if cmd == command::SET_NE_TO_EE {
                        s.ne_t_ee = m;
                    } else {
                        s.ee_t_k = m;
                    }
                }
                setter_status::SUCCESS
            };
            respond(s, cmd, id, &[status]);
        }
    }
}

#[cfg(test)]
mod tests {
    //! The fake's side of the protocol with raw sockets (no libfranka): the handshake,
    //! the state stream's size and ids, and the motion generator's checks.
    use super::*;
    use std::net::UdpSocket;

    const Q0: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

    fn start(last_octet: u8, max_missed_cycles: u32) -> FakeFrankaHandle {
        let addr: IpAddr = format!("127.0.0.{last_octet}").parse().unwrap();
        let fk = |_: &[f64]| {
            [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        };
        let mut cfg = FakeFrankaConfig::new(addr, Q0, Box::new(fk));
        cfg.max_missed_cycles = max_missed_cycles;
        FakeFranka::start(cfg).unwrap()
    }

    fn request(cmd: u32, id: u32, body: &[u8]) -> Vec<u8> {
        protocol::response(cmd, id, body) // same framing both ways
    }

    fn read_response(s: &mut TcpStream) -> (Header, Vec<u8>) {
        let mut h = [0u8; HEADER_SIZE];
        s.read_exact(&mut h).unwrap();
        let h = Header::decode(&h);
        let mut body = vec![0u8; h.size as usize - HEADER_SIZE];
        s.read_exact(&mut body).unwrap();
        (h, body)
    }

    /// Connects with `version`; returns the TCP stream, the UDP socket and the status.
    fn connect(f: &FakeFrankaHandle, version: u16) -> (TcpStream, UdpSocket, u8) {
        let mut tcp = TcpStream::connect((f.address(), COMMAND_PORT)).unwrap();
        tcp.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
        udp.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        let mut body = version.to_le_bytes().to_vec();
        body.extend_from_slice(&udp.local_addr().unwrap().port().to_le_bytes());
        tcp.write_all(&request(command::CONNECT, 7, &body)).unwrap();
        let (h, b) = read_response(&mut tcp);
        assert_eq!((h.command, h.command_id, h.size), (command::CONNECT, 7, 15));
        assert_eq!(u16::from_le_bytes([b[1], b[2]]), protocol::VERSION);
        (tcp, udp, b[0])
    }

    fn recv_state(udp: &UdpSocket) -> (Vec<u8>, SocketAddr) {
        let mut buf = vec![0u8; 4096];
        let (n, from) = udp.recv_from(&mut buf).unwrap();
        buf.truncate(n);
        (buf, from)
    }

    /// The next state sent after the call (older, queued ones dropped).
    fn fresh_state(udp: &UdpSocket) -> (u64, SocketAddr) {
        udp.set_nonblocking(true).unwrap();
        let mut buf = vec![0u8; 4096];
        while udp.recv_from(&mut buf).is_ok() {}
        udp.set_nonblocking(false).unwrap();
        let (s, from) = recv_state(udp);
        (u64::from_le_bytes(s[..8].try_into().unwrap()), from)
    }

    /// Sends `q` answering fresh states until the fake takes one (a command that
    /// misses its 1 ms cycle is dropped, as it must be).
    fn send_accepted(f: &FakeFrankaHandle, udp: &UdpSocket, q: &[f64; 7]) {
        let accepted = |f: &FakeFrankaHandle| {
            let st = f.stats();
            st.commands - st.late_commands
        };
        let before = accepted(f);
        for _ in 0..200 {
            let (id, from) = fresh_state(udp);
            udp.send_to(&command_bytes(id, q, false), from).unwrap();
            std::thread::sleep(Duration::from_millis(3));
            if accepted(f) > before {
                return;
            }
        }
        panic!("the fake never took a command");
    }

    fn command_bytes(id: u64, q: &[f64; 7], finished: bool) -> Vec<u8> {
        let mut b = id.to_le_bytes().to_vec();
        for v in q {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.resize(8 + 38 * 8, 0);
        b.push(0);
        b.push(finished as u8);
        b.resize(protocol::COMMAND_SIZE, 0);
        b
    }

    #[test]
    fn handshake_version_check_and_state_stream() {
        let f = start(200, 20);
        let (_tcp, _udp, status) = connect(&f, protocol::VERSION - 1);
        assert_eq!(status, 1, "an old client must be refused");
        let (tcp, udp, status) = connect(&f, protocol::VERSION);
        assert_eq!(status, 0);
        let (a, _) = recv_state(&udp);
        let (b, _) = recv_state(&udp);
        assert_eq!(a.len(), protocol::STATE_SIZE);
        let id = |s: &[u8]| u64::from_le_bytes(s[..8].try_into().unwrap());
        assert!(id(&b) > id(&a) && id(&a) > 0);
        assert_eq!(a[protocol::STATE_SIZE - 9], robot_mode::IDLE);
        // One client at a time: the next is served once this one closes.
        drop(tcp);
        // A request of the wrong size is a protocol error that closes the connection.
        let (mut tcp, _udp, _) = connect(&f, protocol::VERSION);
        tcp.write_all(&request(command::MOVE, 9, &[0; 3])).unwrap();
        let mut sink = [0u8; 16];
        assert_eq!(tcp.read(&mut sink).unwrap_or(0), 0);
        assert_eq!(f.stats().protocol_errors.len(), 1);
    }

    /// A motion whose commands jump is ended by the velocity check; one whose
    /// commands stop is ended by the communication check.
    #[test]
    fn motion_generator_checks_end_in_reflexes() {
        let f = start(201, 300);
        let (mut tcp, udp, _) = connect(&f, protocol::VERSION);
        let start_move = |tcp: &mut TcpStream, id: u32| {
            let mut body = move_controller::JOINT_IMPEDANCE.to_le_bytes().to_vec();
            body.extend_from_slice(&move_generator::JOINT_POSITION.to_le_bytes());
            for _ in 0..6 {
                body.extend_from_slice(&1.0f64.to_le_bytes());
            }
            tcp.write_all(&request(command::MOVE, id, &body)).unwrap();
            let (h, b) = read_response(tcp);
            assert_eq!((h.command_id, b[0]), (id, move_status::MOTION_STARTED));
        };
        start_move(&mut tcp, 1);
        send_accepted(&f, &udp, &Q0);
        let mut jump = Q0;
        jump[0] += 0.05; // 50 rad/s over one millisecond
        send_accepted(&f, &udp, &jump);
        let (h, b) = read_response(&mut tcp);
        assert_eq!(
            (h.command, h.command_id, b[0]),
            (command::MOVE, 1, move_status::REFLEX_ABORTED)
        );
        assert_eq!(f.robot_mode(), robot_mode::REFLEX);
        assert_eq!(
            f.last_motion_errors(),
            vec!["joint_motion_generator_velocity_limits_violation"]
        );
        // Moves are refused until an error recovery.
        let mut body = move_controller::JOINT_IMPEDANCE.to_le_bytes().to_vec();
        body.extend_from_slice(&move_generator::JOINT_POSITION.to_le_bytes());
        body.resize(4 + 4 + 48, 0);
        tcp.write_all(&request(command::MOVE, 2, &body)).unwrap();
        let (_, b) = read_response(&mut tcp);
        assert_eq!(b[0], move_status::COMMAND_NOT_POSSIBLE_REJECTED);
        tcp.write_all(&request(command::AUTOMATIC_ERROR_RECOVERY, 3, &[]))
            .unwrap();
        let (_, b) = read_response(&mut tcp);
        assert_eq!(b[0], recovery_status::SUCCESS);
        assert_eq!(f.robot_mode(), robot_mode::IDLE);
        // No commands at all: a communication reflex after max_missed_cycles.
        start_move(&mut tcp, 4);
        let t0 = Instant::now();
        let (_, b) = read_response(&mut tcp);
        assert_eq!(b[0], move_status::REFLEX_ABORTED);
        assert!(t0.elapsed() < Duration::from_millis(1000));
        assert_eq!(
            f.last_motion_errors(),
            vec!["communication_constraints_violation"]
        );
    }
}
