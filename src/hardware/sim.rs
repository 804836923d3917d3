//! The simulated cell: a [`SimRobot`] and a [`SimCamera`] on one shared
//! [`World`], implementing the [`Robot`] and [`Camera`] traits, with
//! injectable faults ([`SimFaults`]).
//!
//! * **Motion.** Every move is checked with [`check_target`] before it starts, then
//!   follows a synchronised trapezoidal profile: every joint follows the same normalised
//!   path `s(t)` in `[0, 1]`, as fast as each joint's speed and acceleration limit allow
//!   (limit = fraction × the slowest joint's maximum, as [`MotionLimits`] documents), so
//!   the joint with the longest way leads and the others arrive with it. A settling phase
//!   of [`SimOptions::settle_time`] with a small decaying ringing follows; the move
//!   returns once it is over, exactly at the target. Stops are instantaneous (no braking
//!   distance).
//! * **Time.** All durations of [`SimOptions`] are *simulated* time, and the controller
//!   timestamps of [`JointState`] count simulated seconds since the cell was made.
//!   [`SimOptions::time_scale`] is wall-clock seconds per simulated second: `1` runs in
//!   real time, `0.1` ten times faster, and `0` is a discrete-event clock for tests:
//!   nothing sleeps, waits jump the clock to the next event, and every state read
//!   advances it by one [`SimOptions::state_period`] (a read waits for the next sample).
//!   At `0` a move finishes within the call, so it cannot be stopped from another
//!   thread; use a positive scale for that.
//! * **Pose.** [`Robot::flange_pose`] is what a controller with its own (factory)
//!   kinematics would report; here it is computed from the world's TRUE kinematics
//!   ([`World::true_mdh`](crate::sim::World)), i.e. it is the ground truth that no real
//!   controller gives you. Calibration code must not treat it as a measurement.
//! * **A real arm.** With [`SimOptions::imperfections`] (ideal by default) the arm
//!   carries the error sources of [`ArmImperfections`]: [`Robot::joint_state`] reports
//!   quantised, noisy encoder readings, the arm keeps a small decaying motion after each
//!   arrival (so a frame exposed after the joint reading sees a slightly different pose),
//!   and the true flange pose ([`Robot::flange_pose`], the camera's view) adds the lost
//!   motion of each joint's last approach, the compliance under gravity and the thermal
//!   growth of the links over simulated time. The arm's draws (true masses, payload,
//!   lost motion) come from [`SimOptions::seed`].
//! * **Camera.** [`Camera::grab`] exposes a frame after the call starts, at the arm's
//!   true pose at that moment, and delivers it [`SimOptions::camera_latency`] later. It
//!   renders the nearest board whose inner corners all project inside the image with
//!   [`render_board`] (and [`render_depth`] when [`SimOptions::depth`] is set); when no
//!   board is wholly in view, the nearest board with some inner corner in view (a close
//!   look at part of a board), else an empty background frame. Frames are 8-bit grey.
//!   Everything is seeded: the same world, options and call sequence give the same bytes.
//!
//! ```
//! use armcal::hardware::sim::{SimCell, SimFault, SimOptions};
//! use armcal::hardware::{MotionLimits, Robot, RobotError};
//! use armcal::sim::WorldOptions;
//!
//! let cell = SimCell::from_world_options(&WorldOptions::default(), 7, SimOptions::instant()).unwrap();
//! let robot = cell.robot();
//! let mut q = robot.joint_state().unwrap().positions;
//! q[0] += 0.2;
//! let report = robot.move_joints(&q, &MotionLimits::default()).unwrap();
//! assert_eq!(report.max_joint_error, 0.0);
//! cell.faults().inject_mid_move(SimFault::ProtectiveStop);
//! q[0] -= 0.4;
//! let err = robot.move_joints(&q, &MotionLimits::default()).unwrap_err();
//! assert!(matches!(err, RobotError::ProtectiveStop { .. }));
//! ```
//!
//! Why one long file: [`SimRobot`] and [`SimCamera`] are two handles on one private
//! state (the world, the clock, the motion in progress, the fault switches, with their
//! locks); in one file that state stays private to the two of them. The unit tests are
//! the last quarter.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::camera::{Camera, CameraError, CameraInfo, DepthImage, Frame, PixelFormat};
use super::robot::{
    JointLimits, JointState, MotionLimits, MoveReport, Robot, RobotError, RobotMode, RobotStatus,
    SafetyState, check_target,
};
use crate::geometry::{Pose, pose_to_rows};
use crate::kinematics::{KinematicsError, fk};
use crate::sim::{
    ArmImperfections, ImperfectArm, RenderOptions, World, WorldError, WorldOptions, render_board,
    render_depth,
};
use rand_distr::{Distribution, Normal};

/// Longest single wall-clock wait of a blocked call, so stop() and faults are noticed.
const MAX_WAIT: Duration = Duration::from_millis(20);

/// Tunables of a simulated cell. Durations are simulated time (see the module docs).
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Wall-clock seconds per simulated second: 1 = real time, 0 = instant (tests).
    pub time_scale: f64,
    /// Period of the simulated controller's state stream (500 Hz like a UR e-Series).
    pub state_period: Duration,
    /// Settling phase after the motion profile ends.
    pub settle_time: Duration,
    /// Amplitude of the decaying ringing during settling, rad.
    pub settle_overshoot: f64,
    /// A stalled state stream is reported as [`RobotError::Timeout`] after this long.
    pub stream_timeout: Duration,
    /// From exposure to delivery of a frame.
    pub camera_latency: Duration,
    /// How long [`Camera::grab`] waits before [`CameraError::Timeout`] under
    /// [`SimFault::CameraTimeout`].
    pub camera_timeout: Duration,
    /// Attach a simulated depth image (D435 error model) to every frame.
    pub depth: bool,
    /// Look of rendered frames.
    pub render: RenderOptions,
    /// Seed of the renderer's noise.
    pub seed: u64,
    /// Initial joints; None = the robot model's home configuration.
    pub initial_joints: Option<Vec<f64>>,
    /// Error sources of a real arm ([`ArmImperfections::ideal`]: an exact arm).
    pub imperfections: ArmImperfections,
}

impl Default for SimOptions {
    /// Real time, 500 Hz state, 50 ms settling, 30 ms camera latency, no depth.
    fn default() -> Self {
        SimOptions {
            time_scale: 1.0,
            state_period: Duration::from_millis(2),
            settle_time: Duration::from_millis(50),
            settle_overshoot: 2e-4,
            stream_timeout: Duration::from_millis(500),
            camera_latency: Duration::from_millis(30),
            camera_timeout: Duration::from_secs(1),
            depth: false,
            render: RenderOptions::default(),
            seed: 0,
            initial_joints: None,
            imperfections: ArmImperfections::ideal(),
        }
    }
}

impl SimOptions {
    /// [`SimOptions::default`] with `time_scale = 0`: nothing sleeps (unit tests).
    pub fn instant() -> Self {
        SimOptions {
            time_scale: 0.0,
            ..Default::default()
        }
    }

    fn validate(&self, joints: usize) -> Result<(), SimCellError> {
        let bad = |key: &'static str, reason: String| Err(SimCellError::Options { key, reason });
        if !(self.time_scale.is_finite() && self.time_scale >= 0.0) {
            return bad(
                "time_scale",
                format!("{} must be finite and >= 0", self.time_scale),
            );
        }
        if self.state_period.is_zero() {
            return bad("state_period", "must be positive".into());
        }
        if !(self.settle_overshoot.is_finite() && self.settle_overshoot >= 0.0) {
            return bad(
                "settle_overshoot",
                format!("{} must be finite and >= 0", self.settle_overshoot),
            );
        }
        if let Some(q) = &self.initial_joints {
            if q.len() != joints {
                return bad(
                    "initial_joints",
                    format!("has {} joints, the robot has {joints}", q.len()),
                );
            }
            if q.iter().any(|v| !v.is_finite()) {
                return bad("initial_joints", "must be finite".into());
            }
        }
        Ok(())
    }
}

/// Why a simulated cell could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SimCellError {
    /// A [`SimOptions`] field is out of range.
    #[error("simulated cell option {key}: {reason}")]
    Options {
        /// Field name.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The world could not be built.
    #[error("simulated world: {0}")]
    World(#[from] WorldError),
    /// The arm's error sources do not fit its model.
    #[error("simulated arm: {0}")]
    Arm(#[from] KinematicsError),
}

/// Faults the simulated cell can be given (see [`SimFaults`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimFault {
    /// The robot connection drops: every robot call fails with
    /// [`RobotError::Disconnected`] until [`SimFaults::clear`]; the arm halts.
    Disconnect,
    /// Protective stop: the arm halts, safety becomes [`SafetyState::ProtectiveStop`] and
    /// moves are refused until [`SimFaults::unlock_protective_stop`] or `clear`.
    ProtectiveStop,
    /// The state stream stalls: reads return the last sample (stale timestamp) until
    /// [`SimOptions::stream_timeout`] has passed, then [`RobotError::Timeout`]; a move in
    /// progress halts the arm and fails with `Timeout` once the stall is that old.
    StallStream,
    /// Every grab waits [`SimOptions::camera_timeout`] and fails with [`CameraError::Timeout`].
    CameraTimeout,
    /// The next frame arrives corrupt: that grab fails with [`CameraError::BadFrame`]
    /// (one-shot; inject again for more).
    CorruptFrame,
    /// The camera disappears: grabs fail with [`CameraError::Disconnected`].
    CameraDisconnect,
}

/// Normalised synchronised trapezoid: path `s` from 0 to 1 in `duration` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    /// Normalised acceleration, 1/s².
    accel: f64,
    /// Peak normalised speed, 1/s.
    peak: f64,
    /// End of the acceleration phase, s.
    t_acc: f64,
    /// Whole profile, s.
    duration: f64,
}

impl Profile {
    /// Fastest profile for which every joint `i` keeps `|Δ_i| ṡ <= v_i`, `|Δ_i| s̈ <= a_i`.
    fn new(delta: &[f64], v: &[f64], a: &[f64]) -> Profile {
        let mut vn = f64::INFINITY;
        let mut an = f64::INFINITY;
        for ((d, v), a) in delta.iter().zip(v).zip(a) {
            let d = d.abs();
            if d > 0.0 {
                vn = vn.min(v / d);
                an = an.min(a / d);
            }
        }
        if !vn.is_finite() || !an.is_finite() {
            return Profile {
                accel: 0.0,
                peak: 0.0,
                t_acc: 0.0,
                duration: 0.0,
            };
        }
        if vn * vn / an >= 1.0 {
            // Triangle: accelerate to half way, then brake.
            let t_acc = (1.0 / an).sqrt();
            Profile {
                accel: an,
                peak: an * t_acc,
                t_acc,
                duration: 2.0 * t_acc,
            }
        } else {
            let t_acc = vn / an;
            Profile {
                accel: an,
                peak: vn,
                t_acc,
                duration: 1.0 / vn + vn / an,
            }
        }
    }

    /// `(s, ṡ)` at time `t` after the start.
    fn at(&self, t: f64) -> (f64, f64) {
        if self.duration <= 0.0 || t >= self.duration {
            return (1.0, 0.0);
        }
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        if t < self.t_acc {
            (0.5 * self.accel * t * t, self.accel * t)
        } else if t <= self.duration - self.t_acc {
            (
                0.5 * self.accel * self.t_acc * self.t_acc + self.peak * (t - self.t_acc),
                self.peak,
            )
        } else {
            let r = self.duration - t;
            (1.0 - 0.5 * self.accel * r * r, self.accel * r)
        }
    }
}

/// Travel time of the synchronised trapezoid the simulated arm uses for a move from
/// `from` to `to` under `joints` and `motion` (without settling), seconds.
pub fn motion_duration(
    from: &[f64],
    to: &[f64],
    joints: &JointLimits,
    motion: &MotionLimits,
) -> f64 {
    let (v, a) = joint_rates(joints, motion);
    let delta: Vec<f64> = to.iter().zip(from).map(|(t, f)| t - f).collect();
    Profile::new(&delta, &v, &a).duration
}

/// Per-joint speed and acceleration limits of a move: the fractions of the slowest
/// joint's maxima, as [`MotionLimits`] documents.
fn joint_rates(joints: &JointLimits, motion: &MotionLimits) -> (Vec<f64>, Vec<f64>) {
    let vmin = joints
        .max_velocity
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let amin = joints
        .max_acceleration
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let n = joints.joint_count();
    (
        vec![motion.speed_fraction * vmin; n],
        vec![motion.acceleration_fraction * amin; n],
    )
}

#[derive(Debug, Clone)]
struct Motion {
    start: Vec<f64>,
    target: Vec<f64>,
    /// Simulated start time, s.
    t0: f64,
    profile: Profile,
    settle: f64,
    overshoot: f64,
}

impl Motion {
    fn end(&self) -> f64 {
        self.t0 + self.profile.duration + self.settle
    }

    /// Joint positions and velocities at simulated time `t`.
    fn sample(&self, t: f64) -> (Vec<f64>, Vec<f64>) {
        let tau = t - self.t0;
        let travel = self.profile.duration;
        if tau < travel {
            let (s, sd) = self.profile.at(tau);
            let q = self
                .start
                .iter()
                .zip(&self.target)
                .map(|(a, b)| a + (b - a) * s)
                .collect();
            let qd = self
                .start
                .iter()
                .zip(&self.target)
                .map(|(a, b)| (b - a) * sd)
                .collect();
            return (q, qd);
        }
        if tau < travel + self.settle && self.settle > 0.0 {
            // Ringing sin(4πu)(1-u)² along each moving joint's direction of travel.
            let u = (tau - travel) / self.settle;
            let f = (4.0 * std::f64::consts::PI * u).sin() * (1.0 - u) * (1.0 - u);
            let df = (4.0
                * std::f64::consts::PI
                * (4.0 * std::f64::consts::PI * u).cos()
                * (1.0 - u)
                * (1.0 - u)
                - 2.0 * (4.0 * std::f64::consts::PI * u).sin() * (1.0 - u))
                / self.settle;
            let dir = |a: &f64, b: &f64| {
                if b > a {
                    1.0
                } else if b < a {
                    -1.0
                } else {
                    0.0
                }
            };
            let q = self
                .start
                .iter()
                .zip(&self.target)
                .map(|(a, b)| b + dir(a, b) * self.overshoot * f)
                .collect();
            let qd = self
                .start
                .iter()
                .zip(&self.target)
                .map(|(a, b)| dir(a, b) * self.overshoot * df)
                .collect();
            return (q, qd);
        }
        (self.target.clone(), vec![0.0; self.target.len()])
    }
}

/// Simulated clock: wall-driven for a positive scale, discrete-event for scale 0.
#[derive(Debug)]
struct Clock {
    scale: f64,
    anchor: Instant,
    /// Simulated seconds at `anchor` (scale > 0) or now (scale 0).
    base: f64,
}

impl Clock {
    fn now(&self) -> f64 {
        if self.scale > 0.0 {
            self.base + self.anchor.elapsed().as_secs_f64() / self.scale
        } else {
            self.base
        }
    }

    /// Discrete-event clock only: move the clock forward to `t`.
    fn jump_to(&mut self, t: f64) {
        if self.scale <= 0.0 && t > self.base {
            self.base = t;
        }
    }
}

#[derive(Debug, Clone)]
struct Stall {
    since: f64,
    frozen: JointState,
    frozen_q: Vec<f64>,
}

#[derive(Debug)]
struct State {
    clock: Clock,
    /// Joint positions while no motion runs.
    q: Vec<f64>,
    motion: Option<Motion>,
    safety: SafetyState,
    connected: bool,
    stall: Option<Stall>,
    armed: Vec<SimFault>,
    abort_gen: u64,
    /// `Robot::stop` calls, connected or not (tests check the daemon asked).
    stop_requests: u64,
    camera_connected: bool,
    camera_timeout: bool,
    corrupt_frames: u32,
    last_error: Option<String>,
    /// Per joint, the direction of its last move (+1 / -1): the side of its lost motion.
    approach: Vec<f64>,
    /// Per joint, the direction of the last move (0: did not move) and when it arrived
    /// (simulated s): the residual motion after it.
    travel: Vec<f64>,
    arrived: Option<f64>,
}

impl State {
    /// True joints and velocities now.
    fn sample_now(&self) -> (Vec<f64>, Vec<f64>) {
        let t = self.clock.now();
        match &self.motion {
            Some(m) => m.sample(t),
            None => (self.q.clone(), vec![0.0; self.q.len()]),
        }
    }

    /// Stop any motion where the arm is now.
    fn halt(&mut self) {
        if self.motion.is_some() {
            self.q = self.sample_now().0;
            self.motion = None;
        }
        self.arrived = None;
    }
}

/// Stream of the arm's draws and encoder noise, apart from the renderer's.
const ARM_STREAM: u64 = 0xa3e1_5eed_0000_0011;

struct CamState {
    rng: ChaCha8Rng,
    sequence: u64,
}

struct Shared {
    world: World,
    opts: SimOptions,
    arm: ImperfectArm,
    limits: JointLimits,
    state: Mutex<State>,
    cond: Condvar,
    /// Serialises motions: one move at a time.
    motion_lock: Mutex<()>,
    camera: Mutex<CamState>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn period(&self) -> f64 {
        self.opts.state_period.as_secs_f64()
    }

    /// Controller timestamp of simulated time `t`: the last stream sample at or before it.
    fn stamp(&self, t: f64) -> f64 {
        let p = self.period();
        (t / p + 1e-9).floor() * p
    }

    /// Block until simulated time `t` (or at most [`MAX_WAIT`], or a notification).
    fn wait_until<'a>(&self, mut st: MutexGuard<'a, State>, t: f64) -> MutexGuard<'a, State> {
        if st.clock.scale <= 0.0 {
            st.clock.jump_to(t);
            return st;
        }
        let now = st.clock.now();
        if now >= t {
            return st;
        }
        let wall = Duration::from_secs_f64(((t - now) * st.clock.scale).max(0.0)).min(MAX_WAIT);
        self.cond
            .wait_timeout(st, wall)
            .map(|(g, _)| g)
            .unwrap_or_else(|p| p.into_inner().0)
    }

    /// Encoder-side joints and velocities now: the profile, plus the residual motion
    /// after the last arrival of an imperfect arm.
    fn sample(&self, st: &State) -> (Vec<f64>, Vec<f64>) {
        let (mut q, qd) = st.sample_now();
        if let (Some(t0), None) = (st.arrived, &st.motion) {
            let r = self.arm.residual(st.clock.now() - t0, &st.travel);
            q.iter_mut().zip(r).for_each(|(q, r)| *q += r);
        }
        (q, qd)
    }

    /// The true flange pose for encoder-side joints `q` at simulated time `t`: the true
    /// kinematics, plus the arm's lost motion, compliance and thermal growth.
    fn true_flange(&self, q: &[f64], approach: &[f64], t: f64) -> Result<Pose, KinematicsError> {
        if self.arm.is_ideal() {
            return fk(&self.world.true_mdh, q);
        }
        let mdh = self.arm.thermal_mdh(&self.world.true_mdh, t);
        let held: Vec<f64> = q
            .iter()
            .zip(self.arm.lost_motion(approach))
            .map(|(a, b)| a + b)
            .collect();
        let link: Vec<f64> = held
            .iter()
            .zip(self.arm.deflection(&mdh, &held)?)
            .map(|(a, b)| a + b)
            .collect();
        fk(&mdh, &link)
    }

    /// The controller's reading of encoder positions `q` at stream sample `stamp`: the
    /// noise is a function of the sample, so two reads of one sample agree.
    fn reported(&self, q: &[f64], stamp: f64) -> Vec<f64> {
        if self.opts.imperfections.encoder.is_none() {
            return q.to_vec();
        }
        let k = (stamp / self.period()).round() as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.opts.seed ^ ARM_STREAM ^ k.wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        let n = Normal::new(0.0, 1.0).expect("unit normal");
        self.arm.read(q, &mut || n.sample(&mut rng))
    }

    fn disconnected() -> RobotError {
        RobotError::Disconnected {
            what: "simulated controller connection dropped (SimFault::Disconnect)".into(),
        }
    }

    fn stall_timeout(&self) -> RobotError {
        RobotError::Timeout {
            what: "joint state from the simulated controller (stream stalled)".into(),
            after: self.opts.stream_timeout,
        }
    }

    /// A state read: ticks the discrete clock, honours disconnects and stalls.
    /// Returns the joint state, the true encoder-side joint positions behind it, the
    /// simulated time and the joints' directions of approach.
    fn read(&self) -> Result<(JointState, Vec<f64>, f64, Vec<f64>), RobotError> {
        let mut st = self.lock();
        if !st.connected {
            return Err(Self::disconnected());
        }
        let now = st.clock.now();
        st.clock.jump_to(now + self.period());
        let now = st.clock.now();
        if let Some(stall) = &st.stall {
            if now - stall.since >= self.opts.stream_timeout.as_secs_f64() {
                return Err(self.stall_timeout());
            }
            return Ok((
                stall.frozen.clone(),
                stall.frozen_q.clone(),
                stall.since,
                st.approach.clone(),
            ));
        }
        let (q, qd) = self.sample(&st);
        let stamp = self.stamp(now);
        Ok((
            JointState {
                positions: self.reported(&q, stamp),
                velocities: qd,
                timestamp: stamp,
            },
            q,
            now,
            st.approach.clone(),
        ))
    }

    fn apply(&self, st: &mut State, fault: SimFault) {
        match fault {
            SimFault::Disconnect => {
                st.halt();
                st.connected = false;
                st.last_error = Some("connection dropped".into());
            }
            SimFault::ProtectiveStop => {
                st.halt();
                st.safety = SafetyState::ProtectiveStop;
                st.last_error = Some("protective stop (simulated)".into());
            }
            SimFault::StallStream => {
                if st.stall.is_none() {
                    let now = st.clock.now();
                    let (q, qd) = self.sample(st);
                    let stamp = self.stamp(now);
                    st.stall = Some(Stall {
                        since: now,
                        frozen: JointState {
                            positions: self.reported(&q, stamp),
                            velocities: qd,
                            timestamp: stamp,
                        },
                        frozen_q: q,
                    });
                }
            }
            SimFault::CameraTimeout => st.camera_timeout = true,
            SimFault::CorruptFrame => st.corrupt_frames += 1,
            SimFault::CameraDisconnect => st.camera_connected = false,
        }
    }
}

/// A simulated cell: one world, one arm, one wrist camera. Cheap to clone handles from.
#[derive(Clone)]
pub struct SimCell {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for SimCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCell")
            .field("robot", &self.shared.world.model.name)
            .field("boards", &self.shared.world.boards.len())
            .field("time_scale", &self.shared.opts.time_scale)
            .finish()
    }
}

impl SimCell {
    /// A cell on `world`, the arm at rest at [`SimOptions::initial_joints`] (or home).
    pub fn new(world: World, opts: SimOptions) -> Result<Self, SimCellError> {
        let n = world.model.joints();
        opts.validate(n)?;
        let arm = opts.imperfections.draw(
            &world.model,
            &mut ChaCha8Rng::seed_from_u64(opts.seed ^ ARM_STREAM),
        )?;
        let limits = JointLimits {
            lower: world.model.limits.iter().map(|l| l.lower).collect(),
            upper: world.model.limits.iter().map(|l| l.upper).collect(),
            max_velocity: world.model.limits.iter().map(|l| l.max_velocity).collect(),
            max_acceleration: world
                .model
                .limits
                .iter()
                .map(|l| l.max_acceleration)
                .collect(),
        };
        let q = opts
            .initial_joints
            .clone()
            .unwrap_or_else(|| world.model.home.clone());
        let state = State {
            clock: Clock {
                scale: opts.time_scale,
                anchor: Instant::now(),
                base: 0.0,
            },
            q,
            motion: None,
            safety: SafetyState::Normal,
            connected: true,
            stall: None,
            armed: Vec::new(),
            abort_gen: 0,
            stop_requests: 0,
            camera_connected: true,
            camera_timeout: false,
            corrupt_frames: 0,
            last_error: None,
            approach: vec![1.0; n],
            travel: vec![0.0; n],
            arrived: None,
        };
        let camera = CamState {
            rng: ChaCha8Rng::seed_from_u64(opts.seed),
            sequence: 0,
        };
        Ok(SimCell {
            shared: Arc::new(Shared {
                world,
                opts,
                arm,
                limits,
                state: Mutex::new(state),
                cond: Condvar::new(),
                motion_lock: Mutex::new(()),
                camera: Mutex::new(camera),
            }),
        })
    }

    /// A cell on a new world made from `world` options with `seed` (the same seed gives
    /// the same world as `armcal sim dataset --seed`).
    pub fn from_world_options(
        world: &WorldOptions,
        seed: u64,
        opts: SimOptions,
    ) -> Result<Self, SimCellError> {
        let w = World::new(world, &mut ChaCha8Rng::seed_from_u64(seed))?;
        Self::new(w, opts)
    }

    /// The arm.
    pub fn robot(&self) -> SimRobot {
        SimRobot {
            shared: self.shared.clone(),
        }
    }

    /// The wrist camera.
    pub fn camera(&self) -> SimCamera {
        SimCamera {
            shared: self.shared.clone(),
        }
    }

    /// Fault injection and ground-truth inspection.
    pub fn faults(&self) -> SimFaults {
        SimFaults {
            shared: self.shared.clone(),
        }
    }

    /// The world with its ground truth.
    pub fn world(&self) -> &World {
        &self.shared.world
    }

    /// The options the cell runs with.
    pub fn options(&self) -> &SimOptions {
        &self.shared.opts
    }

    /// The arm's drawn error sources (true masses, payload, lost motion).
    pub fn arm(&self) -> &ImperfectArm {
        &self.shared.arm
    }

    /// Joint limits of the arm (from the robot model).
    pub fn joint_limits(&self) -> JointLimits {
        self.shared.limits.clone()
    }
}

/// The simulated arm ([`Robot`]).
#[derive(Clone)]
pub struct SimRobot {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for SimRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRobot")
            .field("model", &self.shared.world.model.name)
            .finish()
    }
}

impl SimRobot {
    /// Joint limits of the arm.
    pub fn joint_limits(&self) -> &JointLimits {
        &self.shared.limits
    }

    fn fail(&self, st: &mut State, e: RobotError) -> RobotError {
        st.halt();
        self.shared.cond.notify_all();
        e
    }
}

impl Robot for SimRobot {
    fn model(&self) -> &str {
        &self.shared.world.model.name
    }

    fn joint_state(&self) -> Result<JointState, RobotError> {
        self.shared.read().map(|(s, ..)| s)
    }

    /// The TRUE flange pose (see the module docs): what a controller would report,
    /// computed from the world's true kinematics and, for an imperfect arm, every error
    /// source.
    fn flange_pose(&self) -> Result<[[f64; 4]; 4], RobotError> {
        let (_, q, now, approach) = self.shared.read()?;
        let t = self
            .shared
            .true_flange(&q, &approach, now)
            .map_err(|e| RobotError::Protocol {
                what: format!("simulated forward kinematics: {e}"),
            })?;
        Ok(pose_to_rows(&t))
    }

    fn move_joints(&self, target: &[f64], limits: &MotionLimits) -> Result<MoveReport, RobotError> {
        check_target(target, &self.shared.limits, limits)?;
        let _one_at_a_time = self
            .shared
            .motion_lock
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let started = Instant::now();
        let sh = &self.shared;
        let mut st = sh.lock();
        if !st.connected {
            return Err(Shared::disconnected());
        }
        if st.safety != SafetyState::Normal {
            return Err(RobotError::ProtectiveStop {
                detail: format!("simulated safety state {:?}", st.safety),
            });
        }
        let timeout = sh.opts.stream_timeout.as_secs_f64();
        if let Some(deadline) = st.stall.as_ref().map(|s| s.since + timeout) {
            // No fresh state: wait out the stream timeout, then fail like a real driver.
            while st.stall.is_some() && st.clock.now() < deadline {
                st = sh.wait_until(st, deadline);
            }
            if st.stall.is_some() {
                return Err(sh.stall_timeout());
            }
        }
        let abort_gen = st.abort_gen;
        let t0 = st.clock.now();
        let (v, a) = joint_rates(&sh.limits, limits);
        let start = st.q.clone();
        let delta: Vec<f64> = target.iter().zip(&start).map(|(t, s)| t - s).collect();
        st.arrived = None;
        st.travel = delta
            .iter()
            .map(|d| {
                if *d > 0.0 {
                    1.0
                } else if *d < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            })
            .collect();
        let travel = st.travel.clone();
        for (a, t) in st.approach.iter_mut().zip(travel) {
            if t != 0.0 {
                *a = t;
            }
        }
        let motion = Motion {
            start,
            target: target.to_vec(),
            t0,
            profile: Profile::new(&delta, &v, &a),
            settle: sh.opts.settle_time.as_secs_f64(),
            overshoot: sh.opts.settle_overshoot,
        };
        let t_end = motion.end();
        let t_half = t0 + motion.profile.duration / 2.0;
        let t_timeout = t0 + limits.settle_timeout.as_secs_f64();
        st.motion = Some(motion);
        let mut armed = std::mem::take(&mut st.armed);
        loop {
            let now = st.clock.now();
            if st.abort_gen != abort_gen {
                let e = RobotError::Aborted {
                    reason: "stop() was called during the move".into(),
                };
                return Err(self.fail(&mut st, e));
            }
            if !st.connected {
                return Err(self.fail(&mut st, Shared::disconnected()));
            }
            if st.safety != SafetyState::Normal {
                let e = RobotError::ProtectiveStop {
                    detail: format!("simulated safety state {:?} during the move", st.safety),
                };
                return Err(self.fail(&mut st, e));
            }
            let stall_deadline = st.stall.as_ref().map(|s| s.since + timeout);
            if let Some(d) = stall_deadline
                && now >= d
            {
                let e = RobotError::Timeout {
                    what:
                        "joint state from the simulated controller during a move (stream stalled)"
                            .into(),
                    after: sh.opts.stream_timeout,
                };
                return Err(self.fail(&mut st, e));
            }
            if !armed.is_empty() && now >= t_half {
                for f in armed.drain(..) {
                    sh.apply(&mut st, f);
                }
                sh.cond.notify_all();
                continue;
            }
            if now >= t_end {
                st.halt();
                st.arrived = Some(t_end);
                let q = st.q.clone();
                let max_err = q
                    .iter()
                    .zip(target)
                    .map(|(q, t)| (q - t).abs())
                    .fold(0.0, f64::max);
                sh.cond.notify_all();
                return Ok(MoveReport {
                    final_positions: q,
                    max_joint_error: max_err,
                    elapsed: started.elapsed(),
                    controller_timestamp: sh.stamp(now),
                });
            }
            if now >= t_timeout {
                let e = RobotError::Timeout {
                    what: "the simulated arm to reach and settle at the target (simulated time)"
                        .into(),
                    after: limits.settle_timeout,
                };
                return Err(self.fail(&mut st, e));
            }
            let mut next = t_end.min(t_timeout);
            if !armed.is_empty() {
                next = next.min(t_half);
            }
            if let Some(d) = stall_deadline {
                next = next.min(d);
            }
            st = sh.wait_until(st, next);
        }
    }

    fn stop(&self) -> Result<(), RobotError> {
        let mut st = self.shared.lock();
        st.stop_requests += 1;
        if !st.connected {
            return Err(Shared::disconnected());
        }
        st.abort_gen += 1;
        st.halt();
        self.shared.cond.notify_all();
        Ok(())
    }

    fn status(&self) -> Result<RobotStatus, RobotError> {
        let st = self.shared.lock();
        if !st.connected {
            return Err(Shared::disconnected());
        }
        if let Some(stall) = &st.stall
            && st.clock.now() - stall.since >= self.shared.opts.stream_timeout.as_secs_f64()
        {
            return Err(self.shared.stall_timeout());
        }
        let running = st.motion.is_some();
        let error = match &st.safety {
            SafetyState::Normal => None,
            s => Some(format!("safety state {s:?}")),
        };
        Ok(RobotStatus {
            mode: if running {
                RobotMode::Running
            } else {
                RobotMode::Idle
            },
            safety: st.safety.clone(),
            program_running: running,
            remote_control: Some(true),
            error: error.or_else(|| st.last_error.clone()),
        })
    }
}

/// The simulated wrist camera ([`Camera`]).
#[derive(Clone)]
pub struct SimCamera {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera")
            .field("image", &self.shared.world.image)
            .finish()
    }
}

/// Which board a simulated frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardInView {
    /// Placement index into [`World::boards`](crate::sim::World).
    pub placement: usize,
    /// Distance from the camera centre to the board's centre, metres.
    pub distance: f64,
}

impl SimCamera {
    /// The board a frame taken at joints `q` shows: the nearest one whose inner corners
    /// all project inside the image (None: the frame shows part of a board or none).
    /// (Through the true kinematics of `q`, without an imperfect arm's error sources.)
    pub fn board_in_view(&self, q: &[f64]) -> Option<BoardInView> {
        let t_base_cam = self.shared.world.t_base_cam(q).ok()?;
        board_in_view(&self.shared.world, &t_base_cam).map(|(b, _)| b)
    }

    fn render(&self, t_base_cam: &Pose, rng: &mut ChaCha8Rng) -> (Vec<u8>, Option<DepthImage>) {
        let w = &self.shared.world;
        let opts = &self.shared.opts;
        let size = w.image;
        match board_in_view(w, t_base_cam).or_else(|| board_in_part(w, t_base_cam)) {
            Some((_, t_cam_board)) => {
                let img = render_board(
                    &w.intrinsics,
                    size,
                    &w.board,
                    &t_cam_board,
                    &opts.render,
                    rng,
                );
                let depth = opts.depth.then(|| {
                    let d = render_depth(
                        &w.intrinsics,
                        size,
                        &w.board,
                        &t_cam_board,
                        &crate::sim::DepthModel::default(),
                        rng,
                    );
                    DepthImage {
                        width: size.width,
                        height: size.height,
                        data_mm: d.into_raw(),
                    }
                });
                (img.into_raw(), depth)
            }
            None => {
                // A plane behind the camera: every ray misses it, so the renderer draws
                // only the background (with lighting and noise).
                let behind = Pose::translation(0.0, 0.0, -1.0);
                let img = render_board(&w.intrinsics, size, &w.board, &behind, &opts.render, rng);
                let depth = opts.depth.then(|| DepthImage {
                    width: size.width,
                    height: size.height,
                    data_mm: vec![0; size.width as usize * size.height as usize],
                });
                (img.into_raw(), depth)
            }
        }
    }
}

/// Nearest board with at least one inner corner in view of a camera at `t_base_cam` (in
/// front of the camera, projecting inside the image), with its `t_cam_board`: what a
/// camera close to a board sees when no board is wholly in view.
fn board_in_part(w: &World, t_base_cam: &Pose) -> Option<(BoardInView, Pose)> {
    let (width, height) = (w.image.width as f64, w.image.height as f64);
    let k = &w.intrinsics;
    let mut best: Option<(BoardInView, Pose)> = None;
    for (placement, board) in w.boards.iter().enumerate() {
        let t_cam_board = t_base_cam.inverse() * board;
        let mut distance = f64::INFINITY;
        for p in w.board.object_points() {
            let pc = t_cam_board * p;
            if !(pc.z > 1e-3) {
                continue;
            }
            // Within the undistorted field of view too (no folded-back points).
            let (up, vp) = (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy);
            if !(up > -0.5 * width && up < 1.5 * width && vp > -0.5 * height && vp < 1.5 * height) {
                continue;
            }
            if let Ok(px) = k.project(&pc.coords)
                && px.x >= 0.0
                && px.x <= width - 1.0
                && px.y >= 0.0
                && px.y <= height - 1.0
            {
                distance = distance.min(pc.coords.norm());
            }
        }
        if distance.is_finite() && best.as_ref().is_none_or(|(b, _)| distance < b.distance) {
            best = Some((
                BoardInView {
                    placement,
                    distance,
                },
                t_cam_board,
            ));
        }
    }
    best
}

/// Nearest board wholly in view of a camera at `t_base_cam`, with its `t_cam_board`.
fn board_in_view(w: &World, t_base_cam: &Pose) -> Option<(BoardInView, Pose)> {
    let (width, height) = (w.image.width as f64, w.image.height as f64);
    let s = w.board.square_mm * 1e-3;
    let centre = nalgebra::Point3::new(
        (w.board.cols - 1) as f64 * s / 2.0,
        (w.board.rows - 1) as f64 * s / 2.0,
        0.0,
    );
    let k = &w.intrinsics;
    let mut best: Option<(BoardInView, Pose)> = None;
    for (placement, board) in w.boards.iter().enumerate() {
        let t_cam_board = t_base_cam.inverse() * board;
        let inside = w.board.object_points().iter().all(|p| {
            let pc = t_cam_board * p;
            if !(pc.z > 1e-3) {
                return false;
            }
            // Keep to the field of view of the undistorted model too, so that strong
            // distortion cannot fold far-off points back into the image.
            let (xn, yn) = (pc.x / pc.z, pc.y / pc.z);
            let (up, vp) = (k.fx * xn + k.cx, k.fy * yn + k.cy);
            if !(up > -0.5 * width && up < 1.5 * width && vp > -0.5 * height && vp < 1.5 * height) {
                return false;
            }
            match k.project(&pc.coords) {
                Ok(px) => px.x >= 0.0 && px.x <= width - 1.0 && px.y >= 0.0 && px.y <= height - 1.0,
                Err(_) => false,
            }
        });
        if !inside {
            continue;
        }
        let distance = (t_cam_board * centre).coords.norm();
        if best.as_ref().is_none_or(|(b, _)| distance < b.distance) {
            best = Some((
                BoardInView {
                    placement,
                    distance,
                },
                t_cam_board,
            ));
        }
    }
    best
}

impl Camera for SimCamera {
    fn info(&self) -> CameraInfo {
        CameraInfo {
            width: self.shared.world.image.width,
            height: self.shared.world.image.height,
            format: PixelFormat::Gray8,
            has_depth: self.shared.opts.depth,
        }
    }

    fn grab(&self) -> Result<Frame, CameraError> {
        let sh = &self.shared;
        // One grab at a time: the sequence and the noise stream stay deterministic.
        let mut cam = sh.camera.lock().unwrap_or_else(|p| p.into_inner());
        let mut st = sh.lock();
        if !st.camera_connected {
            return Err(CameraError::Disconnected {
                what: "simulated camera unplugged (SimFault::CameraDisconnect)".into(),
            });
        }
        if st.camera_timeout {
            let deadline = st.clock.now() + sh.opts.camera_timeout.as_secs_f64();
            while st.clock.now() < deadline && st.camera_timeout {
                st = sh.wait_until(st, deadline);
            }
            if st.camera_timeout {
                return Err(CameraError::Timeout {
                    after: sh.opts.camera_timeout,
                });
            }
        }
        // Exposure: now, at the arm's true pose.
        let timestamp = SystemTime::now();
        let exposed = st.clock.now();
        let (q, _) = sh.sample(&st);
        let approach = st.approach.clone();
        let corrupt = st.corrupt_frames > 0;
        if corrupt {
            st.corrupt_frames -= 1;
        }
        drop(st);
        let t_base_cam = sh
            .true_flange(&q, &approach, exposed)
            .map(|t| t * sh.world.t_ee_cam)
            .map_err(|e| CameraError::BadFrame {
                reason: format!("simulated camera pose: {e}"),
            })?;
        let (data, depth) = self.render(&t_base_cam, &mut cam.rng);
        // Delivery after the latency.
        let delivered = exposed + sh.opts.camera_latency.as_secs_f64();
        let mut st = sh.lock();
        while st.clock.now() < delivered {
            st = sh.wait_until(st, delivered);
        }
        drop(st);
        let sequence = cam.sequence;
        cam.sequence += 1;
        if corrupt {
            return Err(CameraError::BadFrame {
                reason: format!(
                    "simulated frame {sequence} arrived corrupt (SimFault::CorruptFrame); grab again"
                ),
            });
        }
        Ok(Frame {
            width: sh.world.image.width,
            height: sh.world.image.height,
            format: PixelFormat::Gray8,
            data,
            timestamp,
            sequence,
            depth,
        })
    }
}

/// Snapshot of the simulated arm as the controller sees it (ground truth, available even
/// while the robot connection is down).
#[derive(Debug, Clone, PartialEq)]
pub struct SimArmState {
    /// True joint positions, rad.
    pub q: Vec<f64>,
    /// True joint velocities, rad/s.
    pub qd: Vec<f64>,
    /// True while a motion (or its settling) runs.
    pub moving: bool,
    /// Safety state.
    pub safety: SafetyState,
    /// Whether the robot connection is up.
    pub connected: bool,
    /// Simulated time, s.
    pub time: f64,
    /// How many times `Robot::stop` was called (also while disconnected).
    pub stop_requests: u64,
}

/// Fault injection and ground-truth inspection of a [`SimCell`].
#[derive(Clone)]
pub struct SimFaults {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for SimFaults {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimFaults").finish_non_exhaustive()
    }
}

impl SimFaults {
    /// Apply a fault now.
    pub fn inject(&self, fault: SimFault) {
        let mut st = self.shared.lock();
        self.shared.apply(&mut st, fault);
        self.shared.cond.notify_all();
    }

    /// Apply a fault when the next (or current) move has covered half its path.
    pub fn inject_mid_move(&self, fault: SimFault) {
        self.shared.lock().armed.push(fault);
    }

    /// Release a protective stop (the pendant's "unlock protective stop").
    pub fn unlock_protective_stop(&self) {
        let mut st = self.shared.lock();
        if st.safety == SafetyState::ProtectiveStop {
            st.safety = SafetyState::Normal;
        }
        self.shared.cond.notify_all();
    }

    /// Clear every fault: reconnect, resume the stream and the camera, release a
    /// protective stop, drop armed and pending faults.
    pub fn clear(&self) {
        let mut st = self.shared.lock();
        st.connected = true;
        st.stall = None;
        st.safety = SafetyState::Normal;
        st.armed.clear();
        st.camera_connected = true;
        st.camera_timeout = false;
        st.corrupt_frames = 0;
        st.last_error = None;
        self.shared.cond.notify_all();
    }

    /// The true state of the arm now.
    pub fn arm_state(&self) -> SimArmState {
        let st = self.shared.lock();
        let (q, qd) = self.shared.sample(&st);
        SimArmState {
            moving: st.motion.is_some(),
            q,
            qd,
            safety: st.safety.clone(),
            connected: st.connected,
            time: st.clock.now(),
            stop_requests: st.stop_requests,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::conformance;
    use crate::target::ImageSize;

    fn small_world() -> WorldOptions {
        WorldOptions {
            placements: 3,
            image: ImageSize {
                width: 320,
                height: 180,
            },
            image_margin: 5.0,
            ..Default::default()
        }
    }

    fn cell(opts: SimOptions) -> SimCell {
        SimCell::from_world_options(&small_world(), 3, opts).expect("sim cell")
    }

    fn fast() -> MotionLimits {
        MotionLimits {
            speed_fraction: 0.5,
            acceleration_fraction: 1.0,
            ..Default::default()
        }
    }

    #[test]
    fn profile_matches_closed_form_and_respects_limits() {
        // Trapezoid: 1 rad at 0.5 rad/s, 2 rad/s²: 2 s + 0.25 s.
        let p = Profile::new(&[1.0, -0.5], &[0.5, 0.5], &[2.0, 2.0]);
        assert!((p.duration - 2.25).abs() < 1e-12, "{p:?}");
        // Triangle: 0.1 rad at 1 rad/s, 1 rad/s²: 2 sqrt(0.1) s.
        let t = Profile::new(&[0.1], &[1.0], &[1.0]);
        assert!((t.duration - 2.0 * 0.1f64.sqrt()).abs() < 1e-12, "{t:?}");
        let mut prev = (0.0, 0.0);
        for i in 1..=1000 {
            let (s, sd) = p.at(p.duration * i as f64 / 1000.0);
            assert!(s >= prev.0 - 1e-12 && sd <= 0.5 + 1e-9);
            prev = (s, sd);
        }
        assert_eq!(p.at(p.duration), (1.0, 0.0));
        assert_eq!(Profile::new(&[0.0], &[1.0], &[1.0]).duration, 0.0);
    }

    #[test]
    fn move_reaches_target_in_profile_time_at_scale_zero() {
        let c = cell(SimOptions::instant());
        let r = c.robot();
        let lim = c.joint_limits();
        let q0 = r.joint_state().unwrap();
        let mut t = q0.positions.clone();
        t[0] += 0.5;
        t[3] -= 0.2;
        let m = MotionLimits::default();
        let expect = motion_duration(&q0.positions, &t, &lim, &m);
        // Leading joint 0.5 rad at 0.2·2.175 rad/s, 0.2·7.5 rad/s²: trapezoid.
        let (v, a) = (0.2 * 2.175, 0.2 * 7.5);
        assert!((expect - (0.5 / v + v / a)).abs() < 1e-9, "{expect}");
        let wall = Instant::now();
        let rep = r.move_joints(&t, &m).unwrap();
        assert!(
            wall.elapsed() < Duration::from_millis(500),
            "scale 0 sleeps"
        );
        assert_eq!(rep.final_positions, t);
        assert_eq!(rep.max_joint_error, 0.0);
        let travel = rep.controller_timestamp - q0.timestamp;
        let settle = c.options().settle_time.as_secs_f64();
        assert!(
            (travel - (expect + settle)).abs() < 0.005,
            "{travel} vs {expect} + {settle}"
        );
        let js = r.joint_state().unwrap();
        assert_eq!(js.positions, t);
        assert!(js.velocities.iter().all(|v| *v == 0.0));
        assert!(js.timestamp > rep.controller_timestamp);
        assert!(!c.faults().arm_state().moving);
        // The pose is the true forward kinematics.
        let truth = pose_to_rows(&fk(&c.world().true_mdh, &t).unwrap());
        assert_eq!(r.flange_pose().unwrap(), truth);
        assert_eq!(r.status().unwrap().mode, RobotMode::Idle);
    }

    #[test]
    fn wall_time_follows_time_scale() {
        let scale = 0.1;
        let c = cell(SimOptions {
            time_scale: scale,
            ..SimOptions::default()
        });
        let r = c.robot();
        let q0 = r.joint_state().unwrap().positions;
        let mut t = q0.clone();
        t[0] += 0.6;
        let expect = motion_duration(&q0, &t, &c.joint_limits(), &fast())
            + c.options().settle_time.as_secs_f64();
        let wall = Instant::now();
        let rep = r.move_joints(&t, &fast()).unwrap();
        let took = wall.elapsed().as_secs_f64();
        assert!(took >= expect * scale * 0.95, "{took} < {}", expect * scale);
        assert!(took < expect * scale + 0.5, "{took}");
        assert_eq!(rep.final_positions, t);
    }

    #[test]
    fn joint_state_mid_move_is_on_the_path_and_settles() {
        let c = cell(SimOptions {
            time_scale: 0.5,
            ..SimOptions::default()
        });
        let r = c.robot();
        let q0 = r.joint_state().unwrap().positions;
        let mut t = q0.clone();
        t[1] += 0.8;
        std::thread::scope(|s| {
            let h = s.spawn(|| r.move_joints(&t, &fast()));
            let t0 = Instant::now();
            let mut seen_moving = false;
            while !h.is_finished() && t0.elapsed() < Duration::from_secs(5) {
                let js = r.joint_state().unwrap();
                if js.velocities[1].abs() > 1e-3 {
                    seen_moving = true;
                    assert!(js.positions[1] > q0[1] - 1e-3 && js.positions[1] < t[1] + 1e-3);
                    assert!(js.velocities[1] <= 0.5 * 2.175 + 1e-9);
                    assert_eq!(r.status().unwrap().mode, RobotMode::Running);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            assert!(seen_moving);
            h.join().unwrap().unwrap();
        });
        assert_eq!(r.joint_state().unwrap().positions, t);
    }

    #[test]
    fn limits_are_rejected_before_moving() {
        let c = cell(SimOptions::instant());
        let r = c.robot();
        let before = c.faults().arm_state();
        let mut t = before.q.clone();
        t[3] = 10.0;
        assert!(matches!(
            r.move_joints(&t, &fast()),
            Err(RobotError::LimitViolation { joint: 3, .. })
        ));
        let after = c.faults().arm_state();
        assert_eq!(after.q, before.q);
        assert!(!after.moving);
        conformance::robot_rejects_out_of_limits(&r, &c.joint_limits()).unwrap();
    }

    #[test]
    fn settle_timeout_fails_and_stops_at_scale_zero() {
        let c = cell(SimOptions::instant());
        let r = c.robot();
        let mut t = r.joint_state().unwrap().positions;
        t[0] += 1.0;
        let lim = MotionLimits {
            settle_timeout: Duration::from_millis(500),
            ..MotionLimits::default()
        };
        let e = r.move_joints(&t, &lim).unwrap_err();
        assert!(matches!(e, RobotError::Timeout { .. }), "{e:?}");
        let arm = c.faults().arm_state();
        assert!(!arm.moving);
        assert!(arm.q[0] < t[0] - 0.1, "{arm:?}");
    }

    #[test]
    fn protective_stop_mid_move_is_typed_and_arm_stopped() {
        let c = cell(SimOptions::instant());
        let r = c.robot();
        let q0 = r.joint_state().unwrap().positions;
        let mut t = q0.clone();
        t[0] += 1.0;
        c.faults().inject_mid_move(SimFault::ProtectiveStop);
        let e = r.move_joints(&t, &fast()).unwrap_err();
        assert!(matches!(e, RobotError::ProtectiveStop { .. }), "{e:?}");
        let arm = c.faults().arm_state();
        assert!(!arm.moving);
        // Half the path by time is half the way (symmetric profile).
        assert!((arm.q[0] - (q0[0] + 0.5)).abs() < 1e-9, "{arm:?}");
        assert_eq!(r.status().unwrap().safety, SafetyState::ProtectiveStop);
        assert!(matches!(
            r.move_joints(&q0, &fast()),
            Err(RobotError::ProtectiveStop { .. })
        ));
        c.faults().unlock_protective_stop();
        r.move_joints(&q0, &fast()).unwrap();
    }

    #[test]
    fn disconnect_and_stall_are_typed_and_bounded() {
        let c = cell(SimOptions {
            stream_timeout: Duration::from_millis(10),
            ..SimOptions::instant()
        });
        let r = c.robot();
        let f = c.faults();
        let q0 = r.joint_state().unwrap().positions;
        let mut t = q0.clone();
        t[0] += 1.0;
        f.inject_mid_move(SimFault::Disconnect);
        assert!(matches!(
            r.move_joints(&t, &fast()),
            Err(RobotError::Disconnected { .. })
        ));
        assert!(!f.arm_state().moving && !f.arm_state().connected);
        assert!(matches!(
            r.joint_state(),
            Err(RobotError::Disconnected { .. })
        ));
        assert!(matches!(r.stop(), Err(RobotError::Disconnected { .. })));
        f.clear();
        // Stalled stream: stale samples (same timestamp) for 10 ms, then Timeout.
        f.inject(SimFault::StallStream);
        let a = r.joint_state().unwrap();
        let b = r.joint_state().unwrap();
        assert_eq!(a.timestamp, b.timestamp);
        let mut n = 0;
        while r.joint_state().is_ok() {
            n += 1;
            assert!(n < 10, "stall never timed out");
        }
        assert!(matches!(r.joint_state(), Err(RobotError::Timeout { .. })));
        assert!(matches!(r.status(), Err(RobotError::Timeout { .. })));
        f.clear();
        let js = r.joint_state().unwrap();
        assert!(js.timestamp > a.timestamp);
        // Stall mid-move: the arm halts once the stall is older than the timeout.
        f.inject_mid_move(SimFault::StallStream);
        let e = r.move_joints(&q0, &fast()).unwrap_err();
        assert!(
            matches!(&e, RobotError::Timeout { what, .. } if what.contains("stalled")),
            "{e:?}"
        );
        assert!(!f.arm_state().moving);
        f.clear();
        r.move_joints(&q0, &fast()).unwrap();
    }

    #[test]
    fn conformance_suite_passes_on_the_sim() {
        let c = cell(SimOptions::instant());
        let lim = c.joint_limits();
        conformance::robot_basic(&c.robot(), &lim).unwrap();
        conformance::camera_fresh_frames(&c.camera(), 3).unwrap();
        let real = cell(SimOptions {
            time_scale: 0.5,
            ..SimOptions::default()
        });
        conformance::robot_stop_from_other_thread(&real.robot(), &real.joint_limits()).unwrap();
    }

    #[test]
    fn conformance_faults_pass_on_the_sim() {
        use conformance::{FaultHooks, MidMoveFault};
        for (fault, kind) in [
            (SimFault::ProtectiveStop, MidMoveFault::ProtectiveStop),
            (SimFault::Disconnect, MidMoveFault::Disconnect),
            (SimFault::StallStream, MidMoveFault::StalledStream),
        ] {
            for scale in [0.0, 0.1] {
                let c = cell(SimOptions {
                    time_scale: scale,
                    stream_timeout: Duration::from_millis(100),
                    ..SimOptions::default()
                });
                let f = c.faults();
                let hooks = FaultHooks {
                    arm: &|| f.inject_mid_move(fault),
                    arm_still: &|| !f.arm_state().moving,
                    clear: &|| f.clear(),
                };
                conformance::robot_fault_mid_move(&c.robot(), &c.joint_limits(), kind, &hooks)
                    .unwrap_or_else(|e| panic!("{fault:?} at scale {scale}: {e}"));
            }
        }
    }

    /// A pose that sees board 0 and the true corner pixels there.
    fn view(c: &SimCell) -> (Vec<f64>, Vec<[f64; 2]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let q = c.world().sample_view(0, None, &mut rng).unwrap();
        let px = c.world().project_corners(&q, 0).unwrap().unwrap();
        (q, px)
    }

    #[test]
    fn camera_shows_the_board_at_a_viewing_pose() {
        let c = cell(SimOptions {
            depth: true,
            ..SimOptions::instant()
        });
        let (r, cam) = (c.robot(), c.camera());
        let empty = cam.grab().unwrap();
        let home = r.joint_state().unwrap().positions;
        assert!(cam.board_in_view(&home).is_none());
        let (q, px) = view(&c);
        r.move_joints(&q, &fast()).unwrap();
        assert_eq!(cam.board_in_view(&q).map(|b| b.placement), Some(0));
        let f = cam.grab().unwrap();
        assert_eq!(f.sequence, empty.sequence + 1);
        assert_eq!(f.data.len(), 320 * 180);
        let (w, h) = (f.width as usize, f.height as usize);
        let at = |x: f64, y: f64| -> i32 {
            let (x, y) = (x.round() as usize, y.round() as usize);
            f.data[y.min(h - 1) * w + x.min(w - 1)] as i32
        };
        // Around every inner corner the four diagonal neighbours alternate dark/bright:
        // (top-left + bottom-right) - (top-right + bottom-left) is large.
        let d = 2.0;
        let mut strong = 0;
        for p in &px {
            let (x, y) = (p[0], p[1]);
            let c = (at(x - d, y - d) + at(x + d, y + d)) - (at(x + d, y - d) + at(x - d, y + d));
            if c.abs() > 60 {
                strong += 1;
            }
        }
        assert!(strong * 10 >= px.len() * 8, "{strong}/{} corners", px.len());
        // The empty frame is flat background; the board frame is not.
        let spread = |d: &[u8]| {
            let (lo, hi) = d
                .iter()
                .fold((255u8, 0u8), |(l, h), v| (l.min(*v), h.max(*v)));
            hi as i32 - lo as i32
        };
        // At the start pose the camera may look at part of a board (rendered since the
        // close views of the validation move need it); otherwise the frame is empty.
        let part = board_in_part(c.world(), &c.world().t_base_cam(&home).unwrap());
        if part.is_none() {
            assert!(spread(&f.data) > spread(&empty.data) + 80);
        }
        let depth = f.depth.as_ref().unwrap();
        let cx = px.iter().map(|p| p[0]).sum::<f64>() / px.len() as f64;
        let cy = px.iter().map(|p| p[1]).sum::<f64>() / px.len() as f64;
        let z = depth.data_mm[cy.round() as usize * w + cx.round() as usize];
        assert!(z > 200 && z < 1500, "depth {z} mm");
        if part.is_none() {
            assert!(empty.depth.unwrap().data_mm.iter().all(|v| *v == 0));
        }
    }

    #[test]
    fn camera_frames_are_fresh_deterministic_and_latent() {
        let a = cell(SimOptions::instant());
        let b = cell(SimOptions::instant());
        let fa = a.camera().grab().unwrap();
        let fb = b.camera().grab().unwrap();
        assert_eq!(fa.data, fb.data);
        let before = SystemTime::now();
        let f2 = a.camera().grab().unwrap();
        assert!(f2.timestamp >= before);
        assert_ne!(f2.data, fa.data, "fresh noise in every frame");
        // Latency in simulated time: a grab advances the discrete clock by it.
        let t0 = a.faults().arm_state().time;
        a.camera().grab().unwrap();
        let dt = a.faults().arm_state().time - t0;
        assert!((dt - a.options().camera_latency.as_secs_f64()).abs() < 1e-9);
        // Real-time scale: the wall clock waits for the latency.
        let rt = cell(SimOptions {
            time_scale: 1.0,
            camera_latency: Duration::from_millis(80),
            ..SimOptions::default()
        });
        let wall = Instant::now();
        rt.camera().grab().unwrap();
        assert!(wall.elapsed() >= Duration::from_millis(80));
    }

    #[test]
    fn camera_faults_are_typed() {
        let c = cell(SimOptions {
            camera_timeout: Duration::from_millis(50),
            time_scale: 1.0,
            camera_latency: Duration::ZERO,
            ..SimOptions::default()
        });
        let (cam, f) = (c.camera(), c.faults());
        f.inject(SimFault::CameraTimeout);
        let wall = Instant::now();
        assert!(matches!(cam.grab(), Err(CameraError::Timeout { .. })));
        let took = wall.elapsed();
        assert!(took >= Duration::from_millis(50) && took < Duration::from_secs(1));
        f.clear();
        let ok = cam.grab().unwrap();
        f.inject(SimFault::CorruptFrame);
        assert!(matches!(cam.grab(), Err(CameraError::BadFrame { .. })));
        let next = cam.grab().unwrap();
        assert_eq!(next.sequence, ok.sequence + 2);
        f.inject(SimFault::CameraDisconnect);
        assert!(matches!(cam.grab(), Err(CameraError::Disconnected { .. })));
        // The robot is unaffected by camera faults.
        assert!(c.robot().joint_state().is_ok());
    }

    #[test]
    fn an_imperfect_arm_reads_noisy_joints_and_sits_off_its_kinematics() {
        let model = crate::kinematics::RobotModel::load("panda").unwrap();
        let c = cell(SimOptions {
            imperfections: ArmImperfections::realistic(&model),
            ..SimOptions::instant()
        });
        assert!(!c.arm().is_ideal());
        let r = c.robot();
        let (q, _) = view(&c);
        let settled = |r: &SimRobot| {
            // 0.6 s of state samples at scale 0: the residual motion has decayed.
            for _ in 0..300 {
                r.joint_state().unwrap();
            }
        };
        let pose =
            |r: &SimRobot| crate::geometry::pose_from_rows(&r.flange_pose().unwrap()).unwrap();
        let mut above = q.clone();
        above.iter_mut().for_each(|v| *v += 0.01);
        let mut below = q.clone();
        below.iter_mut().for_each(|v| *v -= 0.01);
        r.move_joints(&above, &fast()).unwrap();
        r.move_joints(&q, &fast()).unwrap();
        // Right after the arrival the arm still moves a little.
        let first = r.joint_state().unwrap().positions;
        let moving = first
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(moving > 1e-6 && moving < 1e-3, "{moving}");
        settled(&r);
        let reported = r.joint_state().unwrap().positions;
        let off = reported
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            off > 0.0 && off < 1e-4,
            "encoder reading {off} rad from the target"
        );
        let from_above = pose(&r);
        let kinematics = fk(&c.world().true_mdh, &reported).unwrap();
        let d = (from_above.translation.vector - kinematics.translation.vector).norm();
        assert!(
            d > 2e-5 && d < 2e-3,
            "{d} m from the kinematics of the readings"
        );
        // The same target approached from below: the gears' lost motion on the other side.
        r.move_joints(&below, &fast()).unwrap();
        r.move_joints(&q, &fast()).unwrap();
        settled(&r);
        let from_below = pose(&r);
        let lost = (from_above.translation.vector - from_below.translation.vector).norm();
        assert!(
            lost > 5e-6 && lost < 1e-3,
            "lost motion moves the flange {lost} m"
        );
        // The camera sees the true pose: frames of an ideal and an imperfect cell differ.
        let ideal = cell(SimOptions::instant());
        ideal.robot().move_joints(&q, &fast()).unwrap();
        assert_ne!(
            ideal.camera().grab().unwrap().data,
            c.camera().grab().unwrap().data
        );
    }

    #[test]
    fn bad_options_name_the_field() {
        let e = SimCell::from_world_options(
            &small_world(),
            1,
            SimOptions {
                time_scale: -1.0,
                ..SimOptions::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("time_scale"), "{e}");
        let e = SimCell::from_world_options(
            &small_world(),
            1,
            SimOptions {
                initial_joints: Some(vec![0.0; 3]),
                ..SimOptions::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("initial_joints"), "{e}");
    }
}
