//! [`FrankaRobot`]: the [`Robot`] implementation for the Franka Emika Panda, through
//! libfranka-rs 0.9 (the FCI research interface of system version 4.x).
//!
//! # Threads
//! `franka::Robot` is not `Sync` and its control loop blocks its thread for the whole
//! motion, calling back once a millisecond. So one worker thread owns it: between
//! requests it reads the state stream (about 200 samples a second) and publishes each
//! sample; a [`Robot::move_joints`] is a request to that thread, which runs the joint
//! position control loop and publishes every state the callback sees. Reads
//! ([`Robot::joint_state`], [`Robot::status`], ...) only look at the latest published
//! sample. [`Robot::stop`] sets a flag the callback reads: it shortens the motion
//! profile to the quickest stop within the move's own velocity, acceleration and jerk
//! caps ([`super::profile`]), then finishes the motion at rest; an abrupt end at speed
//! would trip the controller's discontinuity reflexes.
//!
//! # Failures
//! libfranka-rs 0.9 has no timeouts on its TCP waits and panics on some network errors.
//! The worker runs every libfranka call under `catch_unwind`, and callers never wait on
//! it unboundedly: when no sample has arrived for [`FrankaConfig::stream_timeout`], the
//! call fails at once, with [`RobotError::Disconnected`] when a fresh TCP connection to
//! port 1337 is refused or times out (the controller is off the network), else
//! [`RobotError::Timeout`] (the stream stalled). A worker left blocked inside
//! libfranka by a lost connection is abandoned (it cannot be interrupted; it sleeps in
//! 10 ms polls and owns only its sockets) and the next call connects a new one. During
//! a motion the robot itself stops the arm when commands stop arriving
//! (`communication_constraints_violation`), so a stuck worker never leaves it moving.
//!
//! A reflex (collision, limit) or the user stop surfaces as
//! [`RobotError::ProtectiveStop`]; a reflex stays latched on the robot until an error
//! recovery: [`FrankaRobot::recover`], or before the next move when
//! [`FrankaConfig::auto_recover`] is set (then reported in [`Robot::status`] and on
//! stderr, never silently).
//!
//! # Frames
//! [`Robot::flange_pose`] is `T_base_flange`: libfranka's `O_T_EE` is the end effector
//! configured in Desk (`F_T_NE`, e.g. the Franka Hand's TCP) composed with `NE_T_EE`,
//! so the driver returns `O_T_EE * inverse(F_T_EE)` (`F_T_EE = F_T_NE * NE_T_EE`, all
//! from the same state), which is the flange (frame F, 0.107 m past joint 7) whatever
//! end effector is configured. libfranka's matrices are column-major; armcal's are
//! row-major.
//!
//! Why one long file: the worker thread that owns `franka::Robot` and the [`Robot`]
//! implementation that talks to it share the request channel, the published sample and
//! the stop flag, which stay private to this file.

use std::net::{TcpStream, ToSocketAddrs};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use franka::exception::FrankaException;
use franka::{ControllerMode, JointPositions, MAX_CUTOFF_FREQUENCY, MotionFinished, RobotState};

use super::fake::{PANDA_MAX_JERK, panda_limits};
use super::profile::{JointProfile, ProfileLimits};
use super::protocol::{COMMAND_PORT, ERROR_NAMES, row_major};
use super::{FrankaMode, to_robot_mode, to_safety_state};
use crate::hardware::robot::{
    JointLimits, JointState, MotionLimits, MoveReport, Robot, RobotError, RobotStatus, check_target,
};

/// Whether the control loop must run with real-time scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Realtime {
    /// SCHED_FIFO on a PREEMPT_RT kernel, or the move is refused (what a real robot
    /// needs: the controller reflexes when commands miss the 1 ms cycle).
    Enforce,
    /// Normal scheduling: for the fake controller and tests only.
    Ignore,
}

/// How to reach and drive a Panda.
#[derive(Debug, Clone)]
pub struct FrankaConfig {
    /// FCI address of the controller (the robot's network, not Desk's shop-floor port).
    pub host: String,
    pub realtime: Realtime,
    /// Joint limits [`check_target`] holds targets to (the Panda's by default).
    pub joint_limits: JointLimits,
    /// Jerk caps at `acceleration_fraction = 1`, rad/s³ per joint; a move's caps are
    /// these times its `acceleration_fraction`.
    pub max_jerk: [f64; 7],
    /// Share of the velocity, acceleration and jerk limits a move may use at fractions
    /// of 1, in (0, 1]: the controller reflexes on the smallest excess, so the profile
    /// keeps this headroom for timing jitter (default 0.9).
    pub headroom: f64,
    /// Longest wait for `franka::Robot::new` (TCP connect, `Connect`, first state).
    pub connect_timeout: Duration,
    /// No state for this long is a stalled stream (or, with port 1337 unreachable, a
    /// lost connection).
    pub stream_timeout: Duration,
    /// Longest wait for a command such as the error recovery.
    pub command_timeout: Duration,
    /// Run an automatic error recovery before a move when a reflex is latched (the
    /// recovery is reported in `status().error` and on stderr).
    pub auto_recover: bool,
    /// Set libfranka's default collision thresholds and impedances after connecting.
    pub default_behavior: bool,
    /// Connection attempts of one reconnect after a lost connection (at least 1).
    pub reconnect_attempts: u32,
    /// Wait between reconnect attempts.
    pub reconnect_backoff: Duration,
}

impl FrankaConfig {
    /// Real-time enforced, Panda limits with 10 % headroom, 5 s connect timeout, 300 ms stream timeout,
    /// no automatic recovery, default behaviour set, 2 reconnect attempts 200 ms apart.
    pub fn new(host: impl Into<String>) -> Self {
        FrankaConfig {
            host: host.into(),
            realtime: Realtime::Enforce,
            joint_limits: panda_limits(),
            max_jerk: PANDA_MAX_JERK,
            headroom: 0.9,
            connect_timeout: Duration::from_secs(5),
            stream_timeout: Duration::from_millis(300),
            command_timeout: Duration::from_secs(5),
            auto_recover: false,
            default_behavior: true,
            reconnect_attempts: 2,
            reconnect_backoff: Duration::from_millis(200),
        }
    }
}

/// One published robot state.
#[derive(Debug, Clone)]
struct Sample {
    q: [f64; 7],
    dq: [f64; 7],
    /// Last commanded (desired) positions.
    q_d: [f64; 7],
    /// `O_T_EE`, column-major.
    o_t_ee: [f64; 16],
    /// `F_T_EE`, column-major.
    f_t_ee: [f64; 16],
    mode: FrankaMode,
    current_errors: String,
    last_motion_errors: String,
    /// Controller time, s.
    time: f64,
    received: Instant,
}

impl Sample {
    fn of(s: &RobotState) -> Sample {
        Sample {
            q: s.q,
            dq: s.dq,
            q_d: s.q_d,
            o_t_ee: s.O_T_EE,
            f_t_ee: s.F_T_EE,
            mode: FrankaMode::from_debug_name(&format!("{:?}", s.robot_mode)),
            current_errors: error_list(&s.current_errors.to_string()),
            last_motion_errors: error_list(&s.last_motion_errors.to_string()),
            time: s.time.as_secs_f64(),
            received: Instant::now(),
        }
    }
}

/// libfranka-rs prints an error set as `["JointReflex", "CartesianReflex"]` (and an
/// empty one as `[`); this gives libfranka's names, `joint_reflex, cartesian_reflex`.
pub(crate) fn error_list(s: &str) -> String {
    let flat = |n: &str| n.replace('_', "").to_ascii_lowercase();
    s.trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|n| n.trim().trim_matches('"'))
        .filter(|n| !n.is_empty())
        .map(|n| {
            ERROR_NAMES
                .iter()
                .find(|e| flat(e) == flat(n))
                .map(|e| e.to_string())
                .unwrap_or_else(|| n.to_string())
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// What the worker and the callers share.
struct LinkShared {
    latest: Mutex<Option<Sample>>,
    /// Tells the worker to end (and a motion in progress to stop).
    quit: AtomicBool,
    /// The motion in progress must stop (caller gave up on it).
    abort: AtomicBool,
}

impl LinkShared {
    fn latest(&self) -> MutexGuard<'_, Option<Sample>> {
        self.latest.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn publish(&self, s: &RobotState) {
        *self.latest() = Some(Sample::of(s));
    }
}

type Reply<T> = mpsc::Sender<Result<T, RobotError>>;

enum Request {
    Move {
        target: [f64; 7],
        caps: ProfileLimits,
        limits: MotionLimits,
        stop_gen: u64,
        reply: Reply<MoveReport>,
    },
    Recover {
        reply: Reply<()>,
    },
}

/// A connected worker.
struct Link {
    tx: mpsc::Sender<Request>,
    shared: Arc<LinkShared>,
    /// The worker ended (its libfranka connection is gone): reconnect on the next call.
    dead: Arc<AtomicBool>,
}

impl Link {
    fn abandon(&self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        self.shared.abort.store(true, Ordering::SeqCst);
    }
}

/// A connected Panda.
pub struct FrankaRobot {
    cfg: FrankaConfig,
    link: Mutex<Option<Link>>,
    /// Incremented by [`Robot::stop`]; a move stops when it changes.
    stop_gen: Arc<AtomicU64>,
    /// Serialises motions.
    motion: Mutex<()>,
    /// The last automatic error recovery, for `status()`.
    recovered: Arc<Mutex<Option<String>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// Correction moves after a motion the controller ended short of the target.
const MAX_CORRECTIONS: u32 = 2;

/// Guidance appended to reflex errors.
const REFLEX_HINT: &str = "remove the cause (collision, limit), then run an error recovery (`armcal robot recover`, or robot.auto_recover = true)";

/// Maps a libfranka error to armcal's, with the robot mode seen last.
pub(crate) fn classify(e: &FrankaException, mode: Option<FrankaMode>, reasons: &str) -> RobotError {
    match e {
        FrankaException::ControlException { error, .. }
        | FrankaException::CommandException { message: error } => {
            if error.contains("User Stop") || mode == Some(FrankaMode::UserStopped) {
                RobotError::ProtectiveStop {
                    detail: "the user stop is pressed; release it (the robot returns to idle), then retry".into(),
                }
            } else if error.contains("reflex") || mode == Some(FrankaMode::Reflex) {
                RobotError::ProtectiveStop {
                    detail: format!(
                        "Franka reflex [{}]; {REFLEX_HINT}",
                        if reasons.is_empty() {
                            error.as_str()
                        } else {
                            reasons
                        }
                    ),
                }
            } else if error.contains("rejected") {
                RobotError::Rejected {
                    reason: format!(
                        "{error} (robot mode {:?})",
                        mode.unwrap_or(FrankaMode::Other)
                    ),
                }
            } else {
                RobotError::Aborted {
                    reason: error.clone(),
                }
            }
        }
        FrankaException::NetworkException { message } => RobotError::Disconnected {
            what: format!("FCI at port {COMMAND_PORT}: {message}"),
        },
        FrankaException::RealTimeException { message } => RobotError::Rejected {
            reason: format!(
                "real-time scheduling unavailable ({message}): run armcal on a PREEMPT_RT kernel with an rtprio limit of 99 for its user (see README, Franka Panda), or set robot.realtime = \"ignore\" (fake controller and tests only)"
            ),
        },
        FrankaException::IncompatibleLibraryVersionError {
            server_version,
            library_version,
        } => RobotError::Protocol {
            what: format!(
                "the robot speaks research-interface version {server_version}, this driver (libfranka-rs 0.9) version {library_version}; it needs a Panda on system version 4.x compatible with libfranka 0.9"
            ),
        },
        other => RobotError::Protocol {
            what: other.to_string(),
        },
    }
}

/// Refusal of a move in a mode other than Idle (Reflex handled by the caller).
pub(crate) fn mode_refusal(mode: FrankaMode, last_motion_errors: &str) -> Option<RobotError> {
    let reason = match mode {
        FrankaMode::Idle => return None,
        FrankaMode::Reflex => {
            return Some(RobotError::ProtectiveStop {
                detail: format!("Franka reflex [{last_motion_errors}] is latched; {REFLEX_HINT}"),
            });
        }
        FrankaMode::UserStopped => {
            "the user stop is pressed: release it (the robot returns to idle), then retry"
        }
        FrankaMode::Guiding => {
            "the robot is in guiding mode (the pilot's guiding button is held, or Desk is guiding): release it, then retry"
        }
        FrankaMode::Move => "another motion is running on the robot",
        FrankaMode::AutomaticErrorRecovery => {
            "the robot is recovering from an error: retry in a moment"
        }
        FrankaMode::Other => {
            "robot mode Other: the brakes are locked or FCI is not active; in Desk, unlock the joints and activate FCI, then retry"
        }
    };
    Some(RobotError::Rejected {
        reason: reason.into(),
    })
}

fn to7(v: &[f64]) -> [f64; 7] {
    let mut out = [0.0; 7];
    for (o, x) in out.iter_mut().zip(v) {
        *o = *x;
    }
    out
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The worker: owns `franka::Robot` until the connection fails or `quit`.
struct Worker {
    robot: franka::Robot,
    cfg: FrankaConfig,
    shared: Arc<LinkShared>,
    stop_gen: Arc<AtomicU64>,
    recovered: Arc<Mutex<Option<String>>>,
}

enum Ended {
    /// The motion ran to its end.
    Finished,
    /// stop() (or the caller giving up) shortened it.
    Stopped,
    /// The settle timeout shortened it.
    TimedOut,
}

impl Worker {
    /// Runs `f` on the robot; a panic inside libfranka becomes `Err(text)`.
    fn guarded<T>(
        &mut self,
        f: impl FnOnce(&mut franka::Robot) -> Result<T, FrankaException>,
    ) -> Result<Result<T, FrankaException>, String> {
        catch_unwind(AssertUnwindSafe(|| f(&mut self.robot))).map_err(|p| panic_text(&*p))
    }

    fn read_once(&mut self) -> Result<(), String> {
        // An error is a stalled stream: callers see the stale sample.
        if let Ok(s) = self.guarded(|r| r.read_once())? {
            self.shared.publish(&s);
        }
        Ok(())
    }

    fn latest(&self) -> Option<Sample> {
        self.shared.latest().clone()
    }

    /// Serves requests until the connection fails (returns) or `quit`.
    fn run(mut self, rx: mpsc::Receiver<Request>) {
        loop {
            if self.shared.quit.load(Ordering::SeqCst) {
                return;
            }
            match rx.recv_timeout(Duration::from_millis(4)) {
                Ok(Request::Move {
                    target,
                    caps,
                    limits,
                    stop_gen,
                    reply,
                }) => {
                    let (res, alive) = self.do_move(target, caps, &limits, stop_gen);
                    let _ = reply.send(res);
                    if !alive {
                        return;
                    }
                }
                Ok(Request::Recover { reply }) => match self.recover() {
                    Ok(res) => {
                        let _ = reply.send(res);
                    }
                    Err(p) => {
                        let _ = reply.send(Err(RobotError::Disconnected {
                            what: format!("libfranka-rs failed during error recovery: {p}"),
                        }));
                        return;
                    }
                },
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
            if self.read_once().is_err() {
                return;
            }
        }
    }

    fn recover(&mut self) -> Result<Result<(), RobotError>, String> {
        let before = self.latest();
        let res = self.guarded(|r| r.automatic_error_recovery())?;
        self.read_once()?;
        Ok(res.map_err(|e| {
            let mode = before.as_ref().map(|s| s.mode);
            match &e {
                FrankaException::CommandException { message } if message.contains("manual") => {
                    RobotError::Rejected {
                        reason:
                            "the robot needs a manual error recovery: follow Desk's instructions"
                                .into(),
                    }
                }
                _ => classify(&e, mode, ""),
            }
        }))
    }

    /// One move; the bool is false when the connection is gone (worker must end).
    fn do_move(
        &mut self,
        target: [f64; 7],
        caps: ProfileLimits,
        limits: &MotionLimits,
        gen0: u64,
    ) -> (Result<MoveReport, RobotError>, bool) {
        let started = Instant::now();
        if let Err(p) = self.read_once() {
            return (Err(self.panicked(&p)), false);
        }
        let Some(s0) = self.latest() else {
            return (
                Err(RobotError::Timeout {
                    what: "a first robot state".into(),
                    after: self.cfg.stream_timeout,
                }),
                true,
            );
        };
        if s0.mode == FrankaMode::Reflex && self.cfg.auto_recover {
            let note = format!(
                "automatic error recovery from reflex [{}] before a move",
                s0.last_motion_errors
            );
            tracing::warn!(
                host = %self.cfg.host,
                reflex = %s0.last_motion_errors,
                "automatic error recovery from a reflex before a move"
            );
            match self.recover() {
                Ok(Ok(())) => *lock(&self.recovered) = Some(note),
                Ok(Err(e)) => return (Err(e), true),
                Err(p) => return (Err(self.panicked(&p)), false),
            }
        }
        let s0 = self.latest().unwrap_or(s0);
        if let Some(e) = mode_refusal(s0.mode, &s0.last_motion_errors) {
            return (Err(e), true);
        }

        let timeout = limits.settle_timeout;
        // libfranka's rate limiter reshapes commands after cycles the robot lost, and
        // the robot ends a motion at the last command it accepted, which can then fall
        // short of the target: a short correction move from there finishes the job.
        let mut attempt = 0;
        loop {
            let ended = match self.run_profile(target, &caps, started, timeout, gen0) {
                Ok(ended) => ended,
                Err(out) => return out,
            };
            match ended {
                Ended::Stopped => {
                    return (
                        Err(RobotError::Aborted {
                            reason:
                                "stop() was called during the move; the arm decelerated to rest"
                                    .into(),
                        }),
                        true,
                    );
                }
                Ended::TimedOut => {
                    return (
                        Err(RobotError::Timeout {
                            what: "the arm to reach the target (the move was decelerated to rest)"
                                .into(),
                            after: timeout,
                        }),
                        true,
                    );
                }
                Ended::Finished => {}
            }
            if let Err(p) = self.read_once() {
                return (Err(self.panicked(&p)), false);
            }
            let short = self
                .latest()
                .map(|s| max_abs_diff(&s.q_d, &target))
                .unwrap_or(0.0);
            // Half the tolerance: the joints still have to settle onto the last command.
            if short <= limits.joint_tolerance / 2.0 {
                break;
            }
            attempt += 1;
            if attempt > MAX_CORRECTIONS {
                return (
                    Err(RobotError::Aborted {
                        reason: format!(
                            "the controller ended the motion {short:.4} rad short of the target after {MAX_CORRECTIONS} correction moves (cycles lost? check the real-time setup)"
                        ),
                    }),
                    true,
                );
            }
        }
        // Settle: the joints catch up with the last command.
        loop {
            if let Err(p) = self.read_once() {
                return (Err(self.panicked(&p)), false);
            }
            if let Some(s) = self.latest() {
                let err = max_abs_diff(&s.q, &target);
                let still = s.dq.iter().all(|v| v.abs() <= limits.velocity_tolerance);
                if err <= limits.joint_tolerance && still {
                    return (
                        Ok(MoveReport {
                            final_positions: s.q.to_vec(),
                            max_joint_error: err,
                            elapsed: started.elapsed(),
                            controller_timestamp: s.time,
                        }),
                        true,
                    );
                }
            }
            if started.elapsed() > timeout {
                return (
                    Err(RobotError::Timeout {
                        what: "the arm to settle at the target".into(),
                        after: timeout,
                    }),
                    true,
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// One control loop along a fresh profile from the robot's desired position to
    /// `target`; Err holds the move's final answer and whether the worker lives on.
    fn run_profile(
        &mut self,
        target: [f64; 7],
        caps: &ProfileLimits,
        started: Instant,
        timeout: Duration,
        gen0: u64,
    ) -> Result<Ended, (Result<MoveReport, RobotError>, bool)> {
        let shared = self.shared.clone();
        let stop_gen = self.stop_gen.clone();
        let mut profile: Option<JointProfile> = None;
        let mut t = 0.0;
        let mut ended = Ended::Finished;
        let res = self.guarded(|r| {
            r.control_joint_positions(
                |state: &RobotState, step: &Duration| -> JointPositions {
                    t += step.as_secs_f64();
                    shared.publish(state);
                    let p =
                        profile.get_or_insert_with(|| JointProfile::new(&state.q_d, &target, caps));
                    if !p.stopped() {
                        if stop_gen.load(Ordering::SeqCst) != gen0
                            || shared.abort.load(Ordering::SeqCst)
                        {
                            p.stop_at(t);
                            ended = Ended::Stopped;
                        } else if started.elapsed() > timeout {
                            p.stop_at(t);
                            ended = Ended::TimedOut;
                        }
                    }
                    let s = p.sample(t);
                    let out = JointPositions::new(to7(&s.q));
                    if s.done { out.motion_finished() } else { out }
                },
                ControllerMode::JointImpedance,
                true,
                MAX_CUTOFF_FREQUENCY,
            )
        });
        match res {
            Err(p) => Err((Err(self.panicked(&p)), false)),
            Ok(Err(e)) => {
                let last = self.latest();
                let alive = self.read_once().is_ok();
                let now = self.latest();
                let mode = now.as_ref().or(last.as_ref()).map(|s| s.mode);
                let reasons = now
                    .as_ref()
                    .map(|s| s.last_motion_errors.clone())
                    .unwrap_or_default();
                Err((Err(classify(&e, mode, &reasons)), alive))
            }
            Ok(Ok(())) => Ok(ended),
        }
    }

    fn panicked(&self, p: &str) -> RobotError {
        match self.latest().map(|s| s.mode) {
            Some(FrankaMode::Reflex) | Some(FrankaMode::UserStopped) => {
                let s = self.latest();
                classify(
                    &FrankaException::ControlException {
                        log: None,
                        error: format!("reflex ({p})"),
                    },
                    s.as_ref().map(|s| s.mode),
                    &s.map(|s| s.last_motion_errors).unwrap_or_default(),
                )
            }
            _ => RobotError::Disconnected {
                what: format!("libfranka-rs failed ({p}); the driver reconnects on the next call"),
            },
        }
    }
}

/// Is something listening on port 1337 of `host` (within `timeout`)?
fn reachable(host: &str, timeout: Duration) -> bool {
    let Ok(addrs) = (host, COMMAND_PORT).to_socket_addrs() else {
        return false;
    };
    addrs
        .into_iter()
        .any(|a| TcpStream::connect_timeout(&a, timeout).is_ok())
}

impl FrankaRobot {
    /// Connects (`franka::Robot::new`, optionally libfranka's default behaviour) and
    /// waits for the first state.
    pub fn connect(cfg: FrankaConfig) -> Result<Self, RobotError> {
        if cfg.joint_limits.joint_count() != 7 {
            return Err(RobotError::InvalidRequest {
                what: "the Panda has 7 joints; joint_limits must have 7 entries".into(),
            });
        }
        let r = FrankaRobot {
            cfg,
            link: Mutex::new(None),
            stop_gen: Arc::new(AtomicU64::new(0)),
            motion: Mutex::new(()),
            recovered: Arc::new(Mutex::new(None)),
        };
        let link = r.open_link()?;
        *lock(&r.link) = Some(link);
        Ok(r)
    }

    /// The configuration in use.
    pub fn config(&self) -> &FrankaConfig {
        &self.cfg
    }

    /// One connection attempt: a worker thread that builds `franka::Robot`.
    fn open_link(&self) -> Result<Link, RobotError> {
        let shared = Arc::new(LinkShared {
            latest: Mutex::new(None),
            quit: AtomicBool::new(false),
            abort: AtomicBool::new(false),
        });
        let dead = Arc::new(AtomicBool::new(false));
        let (tx, rx) = mpsc::channel::<Request>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), RobotError>>();
        let cfg = self.cfg.clone();
        let (shared2, dead2) = (shared.clone(), dead.clone());
        let (stop_gen, recovered) = (self.stop_gen.clone(), self.recovered.clone());
        std::thread::Builder::new()
            .name("franka-worker".into())
            .spawn(move || {
                let rt = match cfg.realtime {
                    Realtime::Enforce => franka::RealtimeConfig::Enforce,
                    Realtime::Ignore => franka::RealtimeConfig::Ignore,
                };
                let made = catch_unwind(|| {
                    let mut robot = franka::Robot::new(&cfg.host, rt, 1)?;
                    if cfg.default_behavior {
                        robot.set_default_behavior()?;
                    }
                    let s = robot.read_once()?;
                    Ok::<_, FrankaException>((robot, s))
                });
                let (robot, s) = match made {
                    Ok(Ok(x)) => x,
                    Ok(Err(e)) => {
                        dead2.store(true, Ordering::SeqCst);
                        let _ = ready_tx.send(Err(classify(&e, None, "")));
                        return;
                    }
                    Err(p) => {
                        dead2.store(true, Ordering::SeqCst);
                        let _ = ready_tx.send(Err(RobotError::Disconnected {
                            what: format!(
                                "libfranka-rs failed while connecting: {}",
                                panic_text(&*p)
                            ),
                        }));
                        return;
                    }
                };
                shared2.publish(&s);
                if ready_tx.send(Ok(())).is_err() {
                    return; // the caller gave up waiting
                }
                Worker {
                    robot,
                    cfg,
                    shared: shared2,
                    stop_gen,
                    recovered,
                }
                .run(rx);
                dead2.store(true, Ordering::SeqCst);
            })
            .map_err(|e| RobotError::Disconnected {
                what: format!("cannot start the Franka worker thread: {e}"),
            })?;
        match ready_rx.recv_timeout(self.cfg.connect_timeout) {
            Ok(Ok(())) => Ok(Link { tx, shared, dead }),
            Ok(Err(e)) => Err(e),
            Err(_) => {
                shared.quit.store(true, Ordering::SeqCst);
                Err(RobotError::Disconnected {
                    what: format!(
                        "no answer from the FCI at {}:{COMMAND_PORT} within {:?} (is FCI activated in Desk?)",
                        self.cfg.host, self.cfg.connect_timeout
                    ),
                })
            }
        }
    }

    /// The live link, reconnecting when the last one died.
    fn ensure_link(&self) -> Result<(mpsc::Sender<Request>, Arc<LinkShared>), RobotError> {
        let mut guard = lock(&self.link);
        if let Some(l) = guard.as_ref()
            && !l.dead.load(Ordering::SeqCst)
        {
            return Ok((l.tx.clone(), l.shared.clone()));
        }
        if let Some(old) = guard.take() {
            old.abandon();
        }
        let mut last = None;
        for attempt in 0..self.cfg.reconnect_attempts.max(1) {
            if attempt > 0 {
                std::thread::sleep(self.cfg.reconnect_backoff);
            }
            match self.open_link() {
                Ok(l) => {
                    let out = (l.tx.clone(), l.shared.clone());
                    *guard = Some(l);
                    return Ok(out);
                }
                Err(e) => last = Some(e),
            }
        }
        Err(match last {
            Some(RobotError::Disconnected { what }) => RobotError::Disconnected {
                what: format!(
                    "{what} ({} connection attempts)",
                    self.cfg.reconnect_attempts.max(1)
                ),
            },
            Some(e) => e,
            None => RobotError::Disconnected {
                what: "no connection attempt was made".into(),
            },
        })
    }

    /// Gives up the current link (the next call reconnects).
    fn drop_link(&self, shared: &Arc<LinkShared>) {
        let mut guard = lock(&self.link);
        if let Some(l) = guard.as_ref()
            && Arc::ptr_eq(&l.shared, shared)
        {
            l.abandon();
            *guard = None;
        }
    }

    /// Why no state has arrived for `age`: Disconnected (dropping the link) when port
    /// 1337 does not answer, else a stalled stream.
    fn silence(&self, shared: &Arc<LinkShared>, age: Duration) -> RobotError {
        if reachable(&self.cfg.host, self.cfg.stream_timeout) {
            RobotError::Timeout {
                what: format!(
                    "robot state from the FCI (none for {} ms; stream stalled, port {COMMAND_PORT} still answers)",
                    age.as_millis()
                ),
                after: self.cfg.stream_timeout,
            }
        } else {
            self.drop_link(shared);
            RobotError::Disconnected {
                what: format!(
                    "no robot state for {} ms and {}:{COMMAND_PORT} does not answer",
                    age.as_millis(),
                    self.cfg.host
                ),
            }
        }
    }

    /// The latest sample if it is fresh.
    fn fresh(&self) -> Result<Sample, RobotError> {
        let (_, shared) = self.ensure_link()?;
        let s = shared.latest().clone();
        match s {
            Some(s) if s.received.elapsed() <= self.cfg.stream_timeout => Ok(s),
            Some(s) => Err(self.silence(&shared, s.received.elapsed())),
            None => Err(self.silence(&shared, self.cfg.stream_timeout)),
        }
    }

    /// Runs an automatic error recovery (clears a latched reflex once its cause is gone).
    pub fn recover(&self) -> Result<(), RobotError> {
        let _one_at_a_time = lock(&self.motion);
        let (tx, shared) = self.ensure_link()?;
        let (reply, rx) = mpsc::channel();
        tx.send(Request::Recover { reply })
            .map_err(|_| RobotError::Disconnected {
                what: "the Franka worker has ended".into(),
            })?;
        let res = rx
            .recv_timeout(self.cfg.command_timeout)
            .unwrap_or_else(|_| {
                Err(RobotError::Timeout {
                    what: "the robot to answer the error recovery".into(),
                    after: self.cfg.command_timeout,
                })
            });
        if matches!(res, Err(RobotError::Disconnected { .. })) {
            self.drop_link(&shared);
        }
        res
    }

    /// Profile caps of one move: fractions of the joint limits and jerk caps.
    fn caps(&self, limits: &MotionLimits) -> ProfileLimits {
        let l = &self.cfg.joint_limits;
        let k = self.cfg.headroom.clamp(0.01, 1.0);
        ProfileLimits {
            velocity: l
                .max_velocity
                .iter()
                .map(|v| v * limits.speed_fraction * k)
                .collect(),
            acceleration: l
                .max_acceleration
                .iter()
                .map(|a| a * limits.acceleration_fraction * k)
                .collect(),
            jerk: self
                .cfg
                .max_jerk
                .iter()
                .map(|j| j * limits.acceleration_fraction * k)
                .collect(),
        }
    }
}

impl Drop for FrankaRobot {
    fn drop(&mut self) {
        if let Some(l) = lock(&self.link).take() {
            l.abandon();
        }
    }
}

impl Robot for FrankaRobot {
    fn model(&self) -> &str {
        "panda"
    }

    fn joint_state(&self) -> Result<JointState, RobotError> {
        let s = self.fresh()?;
        Ok(JointState {
            positions: s.q.to_vec(),
            velocities: s.dq.to_vec(),
            timestamp: s.time,
        })
    }

    /// `T_base_flange` = `O_T_EE * inverse(F_T_EE)` (see the module doc), row-major, m.
    fn flange_pose(&self) -> Result<[[f64; 4]; 4], RobotError> {
        let s = self.fresh()?;
        Ok(flange_from(&s.o_t_ee, &s.f_t_ee))
    }

    fn move_joints(&self, target: &[f64], limits: &MotionLimits) -> Result<MoveReport, RobotError> {
        check_target(target, &self.cfg.joint_limits, limits)?;
        let _one_at_a_time = lock(&self.motion);
        let gen0 = self.stop_gen.load(Ordering::SeqCst);
        // Fails fast on a dead or silent link.
        self.fresh()?;
        let (tx, shared) = self.ensure_link()?;
        shared.abort.store(false, Ordering::SeqCst);
        let (reply, rx) = mpsc::channel();
        tx.send(Request::Move {
            target: to7(target),
            caps: self.caps(limits),
            limits: limits.clone(),
            stop_gen: gen0,
            reply,
        })
        .map_err(|_| RobotError::Disconnected {
            what: "the Franka worker has ended".into(),
        })?;
        let started = Instant::now();
        let grace = Duration::from_secs(2);
        loop {
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(res) => {
                    if matches!(res, Err(RobotError::Disconnected { .. })) {
                        self.drop_link(&shared);
                    }
                    return res;
                }
                Err(RecvTimeoutError::Disconnected) => {
                    self.drop_link(&shared);
                    return Err(RobotError::Disconnected {
                        what: "the Franka worker ended during the move".into(),
                    });
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            let age = shared
                .latest()
                .as_ref()
                .map(|s| s.received.elapsed())
                .unwrap_or(Duration::MAX);
            if age > self.cfg.stream_timeout {
                // The robot stops a motion whose commands stop arriving; should the
                // stream come back first, the callback decelerates.
                shared.abort.store(true, Ordering::SeqCst);
                return Err(self.silence(&shared, age));
            }
            if started.elapsed() > limits.settle_timeout + grace {
                shared.abort.store(true, Ordering::SeqCst);
                return Err(RobotError::Timeout {
                    what: "the Franka worker to finish the move".into(),
                    after: limits.settle_timeout,
                });
            }
        }
    }

    /// Asks the motion in progress to decelerate to rest (a flag the 1 kHz callback
    /// reads); returns at once. With no motion running it does nothing.
    fn stop(&self) -> Result<(), RobotError> {
        self.stop_gen.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }

    fn status(&self) -> Result<RobotStatus, RobotError> {
        let s = self.fresh()?;
        let error = match s.mode {
            FrankaMode::Reflex => Some(format!("reflex [{}]; {REFLEX_HINT}", s.last_motion_errors)),
            FrankaMode::UserStopped => Some("user stop pressed; release it".into()),
            _ if !s.current_errors.is_empty() => Some(s.current_errors.clone()),
            _ => lock(&self.recovered).clone(),
        };
        Ok(RobotStatus {
            mode: to_robot_mode(s.mode),
            safety: to_safety_state(s.mode),
            program_running: s.mode == FrankaMode::Move,
            remote_control: None,
            error,
        })
    }
}

/// `T_base_flange` (row-major) from libfranka's column-major `O_T_EE` and `F_T_EE`.
pub fn flange_from(o_t_ee: &[f64; 16], f_t_ee: &[f64; 16]) -> [[f64; 4]; 4] {
    let a = row_major(o_t_ee);
    let b = row_major(f_t_ee);
    // inverse of a rigid transform: [R^T, -R^T t]
    let mut inv = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = b[j][i];
        }
        inv[i][3] = -(0..3).map(|k| b[k][i] * b[k][3]).sum::<f64>();
    }
    inv[3][3] = 1.0;
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * inv[k][j]).sum();
        }
    }
    out
}
