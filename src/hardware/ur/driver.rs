//! [`UrRobot`]: the [`Robot`] implementation for Universal Robots arms.
//!
//! State comes from an RTDE output stream read by a background thread; motions are
//! URScript `movej` programs sent to the secondary interface; remote-control mode is
//! checked on the dashboard server before each motion (e-Series).
//!
//! # Reconnecting
//! A daemon runs for months and controllers reboot. When the RTDE stream ends (the
//! reader thread records why), the move in flight fails with that error after `stopj`
//! was sent, and the stop is sent again as soon as a connection is back (a controller
//! that is going away may accept the program's bytes and never run it). The next
//! `move_joints` reconnects first: up to [`UrConfig::reconnect_attempts`] tries, waiting
//! [`UrConfig::reconnect_backoff`] before the second and doubling up to
//! [`UrConfig::reconnect_backoff_max`], then [`RobotError::Disconnected`] naming the
//! attempts and the last failure. Reads (`joint_state`, `flange_pose`, `status`) make
//! one attempt without back-off, and none while another call is reconnecting, so a
//! status poll (the dashboard's) answers at once; `stop` never waits for a reconnect. A stalled stream (no data, connection open) is not a
//! disconnect: calls time out until data flows again.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::dashboard::DashboardClient;
use super::rtde::codec::Value;
use super::rtde::{ControllerVersion, Incoming, RtdeClient};
use super::script::{movej_program, send_program, stopj_program};
use super::{
    robot_mode, robot_mode_name, runtime_state, safety_mode, safety_mode_name, to_robot_mode,
    to_safety_state,
};
use crate::hardware::robot::{
    JointLimits, JointState, MotionLimits, MoveReport, Robot, RobotError, RobotStatus,
    check_target, pose_from_rotvec,
};

/// The RTDE output recipe this driver uses, in order.
pub const OUTPUT_RECIPE: [&str; 7] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "robot_mode",
    "safety_mode",
    "runtime_state",
];

/// How to reach and drive a UR controller.
#[derive(Debug, Clone)]
pub struct UrConfig {
    pub host: String,
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    /// Model name returned by [`Robot::model`], e.g. `"ur5e"`.
    pub model: String,
    pub joint_limits: JointLimits,
    /// RTDE output frequency; None = 500 Hz on e-Series (software 5+), 125 Hz on CB3.
    pub frequency: Option<f64>,
    /// Timeout for connecting and for each request/reply.
    pub io_timeout: Duration,
    /// No RTDE data package for this long counts as a stalled stream.
    pub stream_timeout: Duration,
    /// Deceleration of `stopj` when aborting, rad/s².
    pub stop_deceleration: f64,
    /// Ask the dashboard `is in remote control` before each motion (e-Series 5.6+ only).
    pub check_remote_control: bool,
    /// How long after sending a movej the program must have started (runtime PLAYING).
    pub program_start_timeout: Duration,
    /// Connection attempts of one reconnect after the RTDE stream ended (0: never
    /// reconnect; the driver then keeps failing with the disconnect).
    pub reconnect_attempts: u32,
    /// Wait before the second attempt; doubled after each failure.
    pub reconnect_backoff: Duration,
    /// Longest wait between two attempts.
    pub reconnect_backoff_max: Duration,
}

impl UrConfig {
    /// Standard ports (30004, 30002, 29999) of `host`, UR e-Series limits.
    pub fn new(host: impl Into<String>, model: impl Into<String>) -> Self {
        UrConfig {
            host: host.into(),
            rtde_port: super::RTDE_PORT,
            script_port: super::SECONDARY_PORT,
            dashboard_port: super::DASHBOARD_PORT,
            model: model.into(),
            joint_limits: JointLimits::ur_e_series(),
            frequency: None,
            io_timeout: Duration::from_secs(2),
            stream_timeout: Duration::from_millis(500),
            stop_deceleration: 3.0,
            check_remote_control: true,
            program_start_timeout: Duration::from_secs(2),
            reconnect_attempts: 4,
            reconnect_backoff: Duration::from_millis(250),
            reconnect_backoff_max: Duration::from_secs(2),
        }
    }
}

#[derive(Debug, Clone)]
struct Sample {
    timestamp: f64,
    q: [f64; 6],
    qd: [f64; 6],
    tcp: [f64; 6],
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    received: Instant,
}

#[derive(Debug, Default)]
struct StreamState {
    latest: Option<Sample>,
    seq: u64,
    /// Set when the stream ended for good.
    dead: Option<RobotError>,
    last_error_text: Option<String>,
    /// Controller software version of the current (or last) connection.
    version: ControllerVersion,
}

struct Inner {
    state: Mutex<StreamState>,
    cond: Condvar,
    shutdown: AtomicBool,
    abort_gen: AtomicU64,
    /// A `stopj` could not be sent after a failure: send it once a connection is back.
    /// An atomic, not part of [`Link`], so that `stop` never waits for a reconnect.
    stop_pending: AtomicBool,
}

impl Inner {
    fn lock(&self) -> MutexGuard<'_, StreamState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// How hard [`UrRobot::ensure_connected`] tries.
#[derive(Debug, Clone, Copy)]
enum Reconnect {
    /// Every configured attempt with back-off, waiting for another call's attempt.
    Full,
    /// At most one attempt, and none while another call is reconnecting.
    Quick,
}

/// The current RTDE connection: its reader thread and a handle to close its socket.
struct Link {
    reader: Option<JoinHandle<()>>,
    closer: Option<std::net::TcpStream>,
}

/// A connected UR arm.
pub struct UrRobot {
    cfg: UrConfig,
    inner: Arc<Inner>,
    link: Mutex<Link>,
    dashboard: Mutex<Option<DashboardClient>>,
    /// Serialises motions: one move at a time.
    motion: Mutex<()>,
}

fn v6(v: &Value) -> Option<[f64; 6]> {
    if let Value::Vector6d(a) = v {
        Some(*a)
    } else {
        None
    }
}

fn parse_sample(values: &[Value]) -> Result<Sample, RobotError> {
    let bad = || RobotError::Protocol {
        what: "RTDE data package does not match the output recipe".into(),
    };
    if values.len() != OUTPUT_RECIPE.len() {
        return Err(bad());
    }
    let Value::Double(timestamp) = values[0] else {
        return Err(bad());
    };
    let Value::Int32(robot_mode) = values[4] else {
        return Err(bad());
    };
    let Value::Int32(safety_mode) = values[5] else {
        return Err(bad());
    };
    let Value::Uint32(runtime_state) = values[6] else {
        return Err(bad());
    };
    Ok(Sample {
        timestamp,
        q: v6(&values[1]).ok_or_else(bad)?,
        qd: v6(&values[2]).ok_or_else(bad)?,
        tcp: v6(&values[3]).ok_or_else(bad)?,
        robot_mode,
        safety_mode,
        runtime_state,
        received: Instant::now(),
    })
}

fn reader_loop(mut client: RtdeClient, inner: Arc<Inner>) {
    loop {
        if inner.shutdown.load(Ordering::SeqCst) {
            break;
        }
        match client.read() {
            Ok(Incoming::Data(values)) => match parse_sample(&values) {
                Ok(s) => {
                    let mut st = inner.lock();
                    st.latest = Some(s);
                    st.seq += 1;
                    drop(st);
                    inner.cond.notify_all();
                }
                Err(e) => {
                    inner.lock().dead = Some(e);
                    inner.cond.notify_all();
                    break;
                }
            },
            Ok(Incoming::Text {
                message,
                source,
                level,
            }) => {
                if level <= super::rtde::codec::level::ERROR {
                    inner.lock().last_error_text = Some(format!("{source}: {message}"));
                }
            }
            // No data for a while: waiters notice the stale sample themselves.
            Err(RobotError::Timeout { .. }) => inner.cond.notify_all(),
            Err(e) => {
                let e = if inner.shutdown.load(Ordering::SeqCst) {
                    RobotError::Disconnected {
                        what: "driver shut down".into(),
                    }
                } else {
                    e
                };
                inner.lock().dead = Some(e);
                inner.cond.notify_all();
                break;
            }
        }
    }
    client.shutdown();
}

/// Connects RTDE (negotiate v2, set up [`OUTPUT_RECIPE`], start) and starts a reader
/// thread feeding `inner`.
fn open_stream(cfg: &UrConfig, inner: &Arc<Inner>) -> Result<Link, RobotError> {
    let mut client = RtdeClient::connect((cfg.host.as_str(), cfg.rtde_port), cfg.io_timeout)?;
    let version = client.controller_version();
    let freq = cfg
        .frequency
        .unwrap_or(if version.is_e_series() { 500.0 } else { 125.0 });
    client.setup_outputs(&OUTPUT_RECIPE, freq)?;
    client.start()?;
    client.set_read_timeout(cfg.stream_timeout)?;
    let closer = client.closer();
    let inner2 = inner.clone();
    let reader = std::thread::Builder::new()
        .name("ur-rtde-reader".into())
        .spawn(move || reader_loop(client, inner2))
        .map_err(|e| RobotError::Disconnected {
            what: format!("cannot start the RTDE reader thread: {e}"),
        })?;
    inner.lock().version = version;
    Ok(Link {
        reader: Some(reader),
        closer,
    })
}

impl UrRobot {
    /// Connect RTDE (negotiate v2, set up [`OUTPUT_RECIPE`], start) and wait for the first sample.
    pub fn connect(cfg: UrConfig) -> Result<Self, RobotError> {
        if cfg.joint_limits.joint_count() != 6 {
            return Err(RobotError::InvalidRequest {
                what: "UR arms have 6 joints; joint_limits must have 6 entries".into(),
            });
        }
        let inner = Arc::new(Inner {
            state: Mutex::new(StreamState::default()),
            cond: Condvar::new(),
            shutdown: AtomicBool::new(false),
            abort_gen: AtomicU64::new(0),
            stop_pending: AtomicBool::new(false),
        });
        let link = open_stream(&cfg, &inner)?;
        let robot = UrRobot {
            cfg,
            inner,
            link: Mutex::new(link),
            dashboard: Mutex::new(None),
            motion: Mutex::new(()),
        };
        robot.wait_sample(0, robot.first_sample_timeout())?;
        Ok(robot)
    }

    fn first_sample_timeout(&self) -> Duration {
        self.cfg.io_timeout.max(self.cfg.stream_timeout)
    }

    fn lock_link(&self) -> MutexGuard<'_, Link> {
        self.link.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Controller software version reported by RTDE (of the current connection).
    pub fn controller_version(&self) -> ControllerVersion {
        self.inner.lock().version
    }

    /// If the RTDE stream ended, reconnect (see the module doc); Ok when a stream runs.
    /// [`Reconnect::Quick`] (reads) does not wait for another call's reconnect and
    /// makes one attempt without back-off, so a status poll answers at once while the
    /// controller is away; [`Reconnect::Full`] (moves) makes every attempt.
    fn ensure_connected(&self, how: Reconnect) -> Result<(), RobotError> {
        let mut link = match how {
            Reconnect::Full => self.lock_link(),
            Reconnect::Quick => match self.link.try_lock() {
                Ok(g) => g,
                Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
                Err(std::sync::TryLockError::WouldBlock) => {
                    return match self.inner.lock().dead.clone() {
                        Some(cause) => Err(RobotError::Disconnected {
                            what: format!(
                                "RTDE stream ended ({cause}); another call is reconnecting, retry shortly"
                            ),
                        }),
                        None => Ok(()),
                    };
                }
            },
        };
        let Some(cause) = self.inner.lock().dead.clone() else {
            return Ok(());
        };
        let attempts = match how {
            Reconnect::Full => self.cfg.reconnect_attempts,
            Reconnect::Quick => self.cfg.reconnect_attempts.min(1),
        };
        if attempts == 0 || self.inner.shutdown.load(Ordering::SeqCst) {
            return Err(cause);
        }
        if let Some(h) = link.reader.take() {
            let _ = h.join(); // it ended when it recorded `dead`
        }
        let started = Instant::now();
        let mut wait = self.cfg.reconnect_backoff;
        let mut last = cause.clone();
        for attempt in 0..attempts {
            if attempt > 0 {
                std::thread::sleep(wait);
                wait = (wait * 2).min(self.cfg.reconnect_backoff_max);
            }
            let seq = {
                let mut st = self.inner.lock();
                st.dead = None;
                st.latest = None;
                st.seq
            };
            match open_stream(&self.cfg, &self.inner) {
                Ok(new) => {
                    *link = new;
                    match self.wait_sample(seq, self.first_sample_timeout()) {
                        Ok(_) => {
                            if self.inner.stop_pending.swap(false, Ordering::SeqCst)
                                && self.send_stopj().is_err()
                            {
                                self.inner.stop_pending.store(true, Ordering::SeqCst);
                            }
                            return Ok(());
                        }
                        Err(e) => {
                            self.close_link(&mut link);
                            last = e;
                        }
                    }
                }
                Err(e) => last = e,
            }
            self.inner.lock().dead = Some(last.clone());
        }
        Err(RobotError::Disconnected {
            what: format!(
                "RTDE stream ended ({cause}); {attempts} reconnect attempt{} over {:.1} s failed, the last with: {last}",
                if attempts == 1 { "" } else { "s" },
                started.elapsed().as_secs_f64()
            ),
        })
    }

    /// Closes the link's socket and joins its reader.
    fn close_link(&self, link: &mut Link) {
        if let Some(c) = &link.closer {
            let _ = c.shutdown(std::net::Shutdown::Both);
        }
        if let Some(h) = link.reader.take() {
            let _ = h.join();
        }
    }

    /// Wait for a sample newer than `after_seq`.
    fn wait_sample(&self, after_seq: u64, timeout: Duration) -> Result<(Sample, u64), RobotError> {
        let now = Instant::now();
        let deadline = now
            .checked_add(timeout)
            .unwrap_or(now + Duration::from_secs(86_400));
        let mut st = self.inner.lock();
        loop {
            if let Some(e) = &st.dead {
                return Err(e.clone());
            }
            if st.seq > after_seq
                && let Some(s) = &st.latest
            {
                return Ok((s.clone(), st.seq));
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RobotError::Timeout {
                    what: "RTDE data from the controller (stream stalled)".into(),
                    after: timeout,
                });
            }
            st = self
                .inner
                .cond
                .wait_timeout(st, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    /// Latest sample, reconnecting first if the stream ended; fails if the stream is
    /// (still) dead or stale.
    fn fresh(&self, how: Reconnect) -> Result<Sample, RobotError> {
        self.ensure_connected(how)?;
        let st = self.inner.lock();
        if let Some(e) = &st.dead {
            return Err(e.clone());
        }
        match &st.latest {
            Some(s) if s.received.elapsed() <= self.cfg.stream_timeout => Ok(s.clone()),
            Some(s) => Err(RobotError::Timeout {
                what: format!(
                    "RTDE data (last sample {:?} ago; stream stalled)",
                    s.received.elapsed()
                ),
                after: self.cfg.stream_timeout,
            }),
            None => Err(RobotError::Timeout {
                what: "first RTDE data package".into(),
                after: self.cfg.stream_timeout,
            }),
        }
    }

    fn dashboard<T>(
        &self,
        f: impl Fn(&mut DashboardClient) -> Result<T, RobotError>,
    ) -> Result<T, RobotError> {
        let mut guard = self.dashboard.lock().unwrap_or_else(|p| p.into_inner());
        for attempt in 0..2 {
            if guard.is_none() {
                *guard = Some(DashboardClient::connect(
                    (self.cfg.host.as_str(), self.cfg.dashboard_port),
                    self.cfg.io_timeout,
                )?);
            }
            let Some(c) = guard.as_mut() else { continue };
            match f(c) {
                Ok(v) => return Ok(v),
                Err(RobotError::Disconnected { what }) if attempt == 0 => {
                    let _ = what;
                    *guard = None; // stale connection: reconnect once
                }
                Err(e) => {
                    *guard = None;
                    return Err(e);
                }
            }
        }
        Err(RobotError::Disconnected {
            what: "dashboard server".into(),
        })
    }

    /// Dashboard `is in remote control`.
    pub fn is_in_remote_control(&self) -> Result<bool, RobotError> {
        self.dashboard(|d| d.is_in_remote_control())
    }

    /// Dashboard `power on` then `brake release`.
    pub fn power_on_and_release_brakes(&self) -> Result<(), RobotError> {
        self.dashboard(|d| d.power_on())?;
        self.dashboard(|d| d.brake_release())
    }

    /// Dashboard `unlock protective stop`.
    pub fn unlock_protective_stop(&self) -> Result<(), RobotError> {
        self.dashboard(|d| d.unlock_protective_stop())
    }

    /// Dashboard `safetystatus`.
    pub fn safety_status_text(&self) -> Result<String, RobotError> {
        self.dashboard(|d| d.safety_status())
    }

    fn send_stopj(&self) -> Result<(), RobotError> {
        send_program(
            (self.cfg.host.as_str(), self.cfg.script_port),
            &stopj_program(self.cfg.stop_deceleration),
            self.cfg.io_timeout,
        )
    }

    /// Stop the arm after a failure and return the failure. The stop is sent again after
    /// the next reconnect when it could not be sent now, or when the failure is a lost
    /// connection: a controller going away may accept the bytes and never run them.
    fn abort_with(&self, e: RobotError) -> RobotError {
        let sent = self.send_stopj().is_ok();
        if !sent || matches!(e, RobotError::Disconnected { .. }) {
            self.inner.stop_pending.store(true, Ordering::SeqCst);
        }
        e
    }

    fn safety_error(mode: i32) -> RobotError {
        RobotError::ProtectiveStop {
            detail: format!("safety mode {}", safety_mode_name(mode)),
        }
    }

    fn remote_check(&self) -> Result<(), RobotError> {
        let v = self.controller_version();
        // `is in remote control` exists from PolyScope 5.6 on.
        if !self.cfg.check_remote_control || v.major < 5 || (v.major == 5 && v.minor < 6) {
            return Ok(());
        }
        if self.is_in_remote_control()? {
            Ok(())
        } else {
            Err(RobotError::Rejected {
                reason: "not in remote control mode: switch the teach pendant to Remote (top-right mode menu), then retry".into(),
            })
        }
    }
}

impl Drop for UrRobot {
    fn drop(&mut self) {
        self.inner.shutdown.store(true, Ordering::SeqCst);
        let mut link = self.lock_link();
        self.close_link(&mut link);
    }
}

impl Robot for UrRobot {
    fn model(&self) -> &str {
        &self.cfg.model
    }

    fn joint_state(&self) -> Result<JointState, RobotError> {
        let s = self.fresh(Reconnect::Quick)?;
        Ok(JointState {
            positions: s.q.to_vec(),
            velocities: s.qd.to_vec(),
            timestamp: s.timestamp,
        })
    }

    fn flange_pose(&self) -> Result<[[f64; 4]; 4], RobotError> {
        Ok(pose_from_rotvec(&self.fresh(Reconnect::Quick)?.tcp))
    }

    fn move_joints(&self, target: &[f64], limits: &MotionLimits) -> Result<MoveReport, RobotError> {
        check_target(target, &self.cfg.joint_limits, limits)?;
        let _one_at_a_time = self.motion.lock().unwrap_or_else(|p| p.into_inner());
        let abort_gen = self.inner.abort_gen.load(Ordering::SeqCst);
        let s = self.fresh(Reconnect::Full)?;
        if s.safety_mode != safety_mode::NORMAL && s.safety_mode != safety_mode::REDUCED {
            return Err(Self::safety_error(s.safety_mode));
        }
        if s.robot_mode != robot_mode::RUNNING {
            return Err(RobotError::Rejected {
                reason: format!(
                    "robot mode is {}: power on and release the brakes (teach pendant, or dashboard 'power on' + 'brake release')",
                    robot_mode_name(s.robot_mode)
                ),
            });
        }
        self.remote_check()?;
        let l = &self.cfg.joint_limits;
        let v =
            limits.speed_fraction * l.max_velocity.iter().cloned().fold(f64::INFINITY, f64::min);
        let a = limits.acceleration_fraction
            * l.max_acceleration
                .iter()
                .cloned()
                .fold(f64::INFINITY, f64::min);
        let started = Instant::now();
        let mut seq = self.inner.lock().seq;
        send_program(
            (self.cfg.host.as_str(), self.cfg.script_port),
            &movej_program(target, a, v),
            self.cfg.io_timeout,
        )?;

        let mut seen_playing = false;
        let mut stopped_since: Option<Instant> = None;
        loop {
            if self.inner.abort_gen.load(Ordering::SeqCst) != abort_gen {
                return Err(RobotError::Aborted {
                    reason: "stop() was called during the move".into(),
                });
            }
            let elapsed = started.elapsed();
            if elapsed > limits.settle_timeout {
                return Err(self.abort_with(RobotError::Timeout {
                    what: "the arm to reach and settle at the target".into(),
                    after: limits.settle_timeout,
                }));
            }
            // Wake at least every 50 ms to notice stop() promptly.
            let wait = self.cfg.stream_timeout.min(Duration::from_millis(50));
            let (s, new_seq) = match self.wait_sample(seq, wait) {
                Ok(x) => x,
                Err(RobotError::Timeout { .. }) => {
                    let st = self.inner.lock();
                    let stale = st
                        .latest
                        .as_ref()
                        .map(|s| s.received.elapsed())
                        .unwrap_or(elapsed);
                    drop(st);
                    if stale > self.cfg.stream_timeout {
                        return Err(self.abort_with(RobotError::Timeout {
                            what: "RTDE data from the controller during a move (stream stalled)"
                                .into(),
                            after: self.cfg.stream_timeout,
                        }));
                    }
                    continue;
                }
                Err(e) => return Err(self.abort_with(e)),
            };
            seq = new_seq;
            if s.safety_mode != safety_mode::NORMAL && s.safety_mode != safety_mode::REDUCED {
                return Err(self.abort_with(Self::safety_error(s.safety_mode)));
            }
            if s.robot_mode != robot_mode::RUNNING {
                return Err(self.abort_with(RobotError::Aborted {
                    reason: format!(
                        "robot mode changed to {} during the move",
                        robot_mode_name(s.robot_mode)
                    ),
                }));
            }
            let playing = s.runtime_state == runtime_state::PLAYING;
            seen_playing |= playing;
            let max_err =
                s.q.iter()
                    .zip(target)
                    .map(|(q, t)| (q - t).abs())
                    .fold(0.0, f64::max);
            let max_vel = s.qd.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let still = max_vel <= limits.velocity_tolerance;
            if !playing && still && max_err <= limits.joint_tolerance {
                return Ok(MoveReport {
                    final_positions: s.q.to_vec(),
                    max_joint_error: max_err,
                    elapsed: started.elapsed(),
                    controller_timestamp: s.timestamp,
                });
            }
            if !playing && still && max_err > limits.joint_tolerance {
                let since = *stopped_since.get_or_insert_with(Instant::now);
                if seen_playing && since.elapsed() > Duration::from_millis(200) {
                    return Err(RobotError::Aborted {
                        reason: format!(
                            "the motion program stopped {max_err:.4} rad short of the target (stopped on the pendant or by another client?)"
                        ),
                    });
                }
                if !seen_playing && elapsed > self.cfg.program_start_timeout {
                    let text = self.inner.lock().last_error_text.clone();
                    return Err(RobotError::Rejected {
                        reason: format!(
                            "the controller did not run the movej program within {:?}{}; check remote control mode and the pendant for errors",
                            self.cfg.program_start_timeout,
                            text.map(|t| format!(" (last controller message: {t})"))
                                .unwrap_or_default()
                        ),
                    });
                }
            } else {
                stopped_since = None;
            }
        }
    }

    fn stop(&self) -> Result<(), RobotError> {
        self.inner.abort_gen.fetch_add(1, Ordering::SeqCst);
        self.inner.cond.notify_all();
        self.send_stopj()
    }

    fn status(&self) -> Result<RobotStatus, RobotError> {
        let s = self.fresh(Reconnect::Quick)?;
        let remote = if self.controller_version().major >= 5 && self.cfg.check_remote_control {
            self.is_in_remote_control().ok()
        } else {
            None
        };
        let text = self.inner.lock().last_error_text.clone();
        let error = if s.safety_mode != safety_mode::NORMAL && s.safety_mode != safety_mode::REDUCED
        {
            Some(format!("safety mode {}", safety_mode_name(s.safety_mode)))
        } else {
            text
        };
        Ok(RobotStatus {
            mode: to_robot_mode(s.robot_mode, s.runtime_state),
            safety: to_safety_state(s.safety_mode),
            program_running: s.runtime_state == runtime_state::PLAYING,
            remote_control: remote,
            error,
        })
    }
}
