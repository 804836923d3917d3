//! A fake UR controller speaking the real bytes on loopback (127.0.0.1 unless
//! [`FakeUrConfig::bind_address`] says otherwise): RTDE (v2) server,
//! secondary interface accepting URScript `movej`/`stopj`, the primary interface
//! streaming Robot State messages with a KinematicsInfo package (10 Hz, as
//! controllers send them; no other sub-packages), and the dashboard server,
//! driving six simulated joints. Faults can be injected to test client error paths.
//!
//! Modelling choices (not claims about real controllers): an output recipe with any
//! unknown variable gets the `NOT_FOUND` type for it and recipe id 0 (so `start` is
//! refused); only protocol version 2 is accepted; a movej follows a trapezoidal profile
//! on the leading axis (the others scaled to arrive together), then the program stays
//! PLAYING for a short settling phase with a small decaying overshoot.
//!
//! Why one long file: the four servers (RTDE, secondary, primary, dashboard) are views
//! of one private controller state with its fault switches, which stays private to
//! this file.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{IpAddr, Ipv4Addr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::primary::{self, KinematicsInfo};
use super::rtde::codec::{self, ClientPacket, DataType, Framer, ServerPacket, Value};
use super::script::{ScriptCommand, parse_commands};
use super::{robot_mode, robot_mode_name, runtime_state, safety_mode, safety_mode_name};
use crate::hardware::robot::rotvec_from_pose;

/// Forward kinematics supplied by the caller: joint angles → `T_base_tcp`.
pub type Kinematics = Box<dyn Fn(&[f64]) -> [[f64; 4]; 4] + Send + Sync>;

/// Configuration of a [`FakeUr`].
pub struct FakeUrConfig {
    /// Address every port is bound on (default 127.0.0.1). Another 127.0.0.0/8 address
    /// lets a client that hard-codes a UR port (ur_rtde always dials 30004) reach this
    /// fake while other fakes, or anything else on 127.0.0.1, use that port number.
    pub bind_address: IpAddr,
    /// Ports to bind on [`bind_address`](Self::bind_address); 0 picks a free port (see [`FakeUrHandle`]).
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    /// Primary-interface port (0 picks a free port).
    pub primary_port: u16,
    /// Calibrated kinematics sent on the primary interface; None sends Robot State
    /// messages without a KinematicsInfo package (as software before 3.6 does).
    pub kinematics_info: Option<KinematicsInfo>,
    /// Reported controller version (major 5+ = e-Series: 500 Hz maximum; else 125 Hz).
    pub controller_version: (u32, u32, u32, u32),
    /// Initial joint positions, rad.
    pub initial_q: [f64; 6],
    /// Powered with brakes released at start (robot mode RUNNING); else POWER_OFF.
    pub powered: bool,
    /// Answer of `get robot model`.
    pub robot_model: String,
    /// TCP pose of the simulated arm.
    pub kinematics: Kinematics,
    /// Settling phase after the profile ends (program still PLAYING).
    pub settle_time: Duration,
    /// Amplitude of the decaying overshoot during settling, rad.
    pub settle_overshoot: f64,
}

impl FakeUrConfig {
    /// Random ports, e-Series 5.11, arm at `initial_q`, TCP pose from `kinematics`.
    pub fn new(initial_q: [f64; 6], kinematics: Kinematics) -> Self {
        FakeUrConfig {
            bind_address: IpAddr::V4(Ipv4Addr::LOCALHOST),
            rtde_port: 0,
            script_port: 0,
            dashboard_port: 0,
            primary_port: 0,
            kinematics_info: None,
            controller_version: (5, 11, 1, 108_318),
            initial_q,
            powered: true,
            robot_model: "UR5".into(),
            kinematics,
            settle_time: Duration::from_millis(60),
            settle_overshoot: 2e-4,
        }
    }
}

/// Faults to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Close every RTDE connection (the script and dashboard ports stay up).
    DropConnection,
    /// Enter a protective stop: joints halt, safety mode PROTECTIVE_STOP, program stopped.
    ProtectiveStop,
    /// Keep RTDE connections open but stop sending data packages.
    StallStream,
    /// Leave remote control: the dashboard says `false` and URScript programs are ignored.
    NotInRemote,
    /// A controller reboot: the joints halt, RTDE and dashboard connections close, and
    /// RTDE, URScript and dashboard connections are refused until
    /// [`FakeUrHandle::clear_faults`] (the primary interface stays up; the robot mode
    /// stays as it was, a modelling shortcut).
    Unreachable,
}

/// Errors starting a fake controller.
#[derive(Debug, thiserror::Error)]
pub enum FakeUrError {
    #[error("fake UR: cannot bind {addr}:{port} for {what}: {source}; pick another port or 0")]
    Bind {
        what: &'static str,
        addr: IpAddr,
        port: u16,
        source: std::io::Error,
    },
    #[error("fake UR: cannot start a thread: {0}")]
    Thread(std::io::Error),
}

/// Entry point: `FakeUr::start(config)`.
pub struct FakeUr;

impl FakeUr {
    pub fn start(config: FakeUrConfig) -> Result<FakeUrHandle, FakeUrError> {
        let bind_ip = config.bind_address;
        let bind = |port: u16, what: &'static str| {
            let err = |source| FakeUrError::Bind {
                what,
                addr: bind_ip,
                port,
                source,
            };
            let l = TcpListener::bind((bind_ip, port)).map_err(err)?;
            l.set_nonblocking(true).map_err(err)?;
            Ok::<_, FakeUrError>(l)
        };
        let rtde = bind(config.rtde_port, "RTDE")?;
        let script = bind(config.script_port, "secondary/URScript")?;
        let dash = bind(config.dashboard_port, "dashboard")?;
        let prim = bind(config.primary_port, "primary interface")?;
        let addr = |l: &TcpListener| l.local_addr().map(|a| a.port()).unwrap_or(0);
        let ports = (addr(&rtde), addr(&script), addr(&dash), addr(&prim));
        let shared = Arc::new(Shared {
            sim: Mutex::new(Sim::new(&config)),
            stop: AtomicBool::new(false),
            stall: AtomicBool::new(false),
            remote: AtomicBool::new(true),
            unreachable: AtomicBool::new(false),
            drop_gen: AtomicU64::new(0),
            rtde_clients: AtomicUsize::new(0),
            data_packets: AtomicU64::new(0),
            conns: Mutex::new(Vec::new()),
            programs: Mutex::new(Vec::new()),
            script_order: Mutex::new(ScriptOrder::default()),
            script_turn: std::sync::Condvar::new(),
            messages: Mutex::new(Vec::new()),
            threads: Mutex::new(Vec::new()),
            config_version: config.controller_version,
            robot_model: config.robot_model.clone(),
            kin: config.kinematics,
            kinematics_info: config.kinematics_info,
            start: Instant::now(),
        });
        let mut threads = Vec::new();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(FakeUrError::Thread)
        };
        {
            let s = shared.clone();
            threads.push(spawn("fake-ur-sim", Box::new(move || sim_loop(s)))?);
        }
        for (listener, kind) in [
            (rtde, Service::Rtde),
            (script, Service::Script),
            (dash, Service::Dashboard),
            (prim, Service::Primary),
        ] {
            let s = shared.clone();
            threads.push(spawn(
                "fake-ur-accept",
                Box::new(move || accept_loop(s, listener, kind)),
            )?);
        }
        Ok(FakeUrHandle {
            shared,
            threads,
            ports,
        })
    }
}

/// Running fake controller. Dropping it shuts it down.
pub struct FakeUrHandle {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    ports: (u16, u16, u16, u16),
}

/// Snapshot of the simulated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeArmState {
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    /// True while any joint moves or a program runs.
    pub moving: bool,
}

impl FakeUrHandle {
    pub fn rtde_port(&self) -> u16 {
        self.ports.0
    }
    pub fn script_port(&self) -> u16 {
        self.ports.1
    }
    pub fn dashboard_port(&self) -> u16 {
        self.ports.2
    }
    pub fn primary_port(&self) -> u16 {
        self.ports.3
    }

    /// Apply a fault now.
    pub fn inject(&self, fault: Fault) {
        apply_fault(&self.shared, fault);
    }

    /// Apply a fault when the next (or current) movej has covered half its path.
    pub fn inject_mid_move(&self, fault: Fault) {
        self.shared.lock_sim().armed.push(fault);
    }

    /// Clear stall, not-in-remote and unreachable, release a protective stop, drop
    /// armed faults.
    pub fn clear_faults(&self) {
        self.shared.stall.store(false, Ordering::SeqCst);
        self.shared.unreachable.store(false, Ordering::SeqCst);
        self.shared.remote.store(true, Ordering::SeqCst);
        let mut sim = self.shared.lock_sim();
        sim.armed.clear();
        if sim.safety_mode == safety_mode::PROTECTIVE_STOP {
            sim.safety_mode = safety_mode::NORMAL;
        }
    }

    /// Current state of the simulated arm.
    pub fn arm_state(&self) -> FakeArmState {
        let sim = self.shared.lock_sim();
        FakeArmState {
            q: sim.q,
            qd: sim.qd,
            robot_mode: sim.robot_mode,
            safety_mode: sim.safety_mode,
            runtime_state: sim.runtime_state,
            moving: sim.motion.is_some() || sim.qd.iter().any(|v| v.abs() > 1e-9),
        }
    }

    /// Every URScript program received on the script port, in order.
    pub fn programs(&self) -> Vec<String> {
        self.shared
            .programs
            .lock()
            .map(|p| p.clone())
            .unwrap_or_default()
    }

    /// Text messages received from RTDE clients.
    pub fn client_messages(&self) -> Vec<String> {
        self.shared
            .messages
            .lock()
            .map(|p| p.clone())
            .unwrap_or_default()
    }

    /// RTDE connections currently open.
    pub fn rtde_clients(&self) -> usize {
        self.shared.rtde_clients.load(Ordering::SeqCst)
    }

    /// Data packages sent so far over all RTDE connections.
    pub fn data_packets_sent(&self) -> u64 {
        self.shared.data_packets.load(Ordering::SeqCst)
    }

    /// Stop all threads and close all sockets. Also done on drop.
    pub fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        close_all(&self.shared);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let conn_threads: Vec<JoinHandle<()>> = self
            .shared
            .threads
            .lock()
            .map(|mut v| v.drain(..).collect())
            .unwrap_or_default();
        for t in conn_threads {
            let _ = t.join();
        }
    }
}

impl Drop for FakeUrHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

// ---------------------------------------------------------------------------------------

struct Shared {
    sim: Mutex<Sim>,
    stop: AtomicBool,
    stall: AtomicBool,
    remote: AtomicBool,
    unreachable: AtomicBool,
    drop_gen: AtomicU64,
    rtde_clients: AtomicUsize,
    data_packets: AtomicU64,
    conns: Mutex<Vec<(Service, TcpStream)>>,
    programs: Mutex<Vec<String>>,
    /// Programs run in the order their connections were accepted, as a controller
    /// runs what arrives on its secondary interface; with one thread per connection a
    /// `stopj` sent before a `movej` could otherwise run after it.
    script_order: Mutex<ScriptOrder>,
    script_turn: std::sync::Condvar,
    messages: Mutex<Vec<String>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    config_version: (u32, u32, u32, u32),
    robot_model: String,
    kin: Kinematics,
    kinematics_info: Option<KinematicsInfo>,
    start: Instant,
}

/// Tickets of script connections: each runs its first program when `turn` reaches its
/// ticket (or after [`SCRIPT_TURN_WAIT`], so a client that never sends cannot hold the
/// others up for long).
#[derive(Default)]
struct ScriptOrder {
    next_ticket: u64,
    turn: u64,
}

/// Longest a script connection waits for the ones accepted before it.
const SCRIPT_TURN_WAIT: Duration = Duration::from_secs(1);

impl Shared {
    fn script_ticket(&self) -> u64 {
        let mut o = self.script_order.lock().unwrap_or_else(|p| p.into_inner());
        o.next_ticket += 1;
        o.next_ticket - 1
    }

    fn wait_script_turn(&self, ticket: u64) {
        let deadline = Instant::now() + SCRIPT_TURN_WAIT;
        let mut o = self.script_order.lock().unwrap_or_else(|p| p.into_inner());
        while o.turn < ticket {
            let now = Instant::now();
            if now >= deadline {
                return;
            }
            o = self
                .script_turn
                .wait_timeout(o, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    fn end_script_turn(&self, ticket: u64) {
        let mut o = self.script_order.lock().unwrap_or_else(|p| p.into_inner());
        o.turn = o.turn.max(ticket + 1);
        self.script_turn.notify_all();
    }

    fn lock_sim(&self) -> MutexGuard<'_, Sim> {
        self.sim.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Service {
    Rtde,
    Script,
    Dashboard,
    Primary,
}

fn close_all(shared: &Shared) {
    if let Ok(conns) = shared.conns.lock() {
        for (_, c) in conns.iter() {
            let _ = c.shutdown(Shutdown::Both);
        }
    }
}

fn apply_fault(shared: &Shared, fault: Fault) {
    match fault {
        Fault::Unreachable => {
            shared.unreachable.store(true, Ordering::SeqCst);
            shared.lock_sim().halt();
            apply_fault(shared, Fault::DropConnection);
            if let Ok(mut conns) = shared.conns.lock() {
                conns.retain(|(kind, c)| {
                    let keep = *kind == Service::Primary;
                    if !keep {
                        let _ = c.shutdown(Shutdown::Both);
                    }
                    keep
                });
            }
        }
        Fault::DropConnection => {
            shared.drop_gen.fetch_add(1, Ordering::SeqCst);
            if let Ok(mut conns) = shared.conns.lock() {
                conns.retain(|(kind, c)| {
                    if *kind == Service::Rtde {
                        let _ = c.shutdown(Shutdown::Both);
                        false
                    } else {
                        true
                    }
                });
            }
        }
        Fault::ProtectiveStop => shared.lock_sim().protective_stop(),
        Fault::StallStream => shared.stall.store(true, Ordering::SeqCst),
        Fault::NotInRemote => shared.remote.store(false, Ordering::SeqCst),
    }
}

// ----------------------------------------------------------------------------- simulation

#[derive(Debug, Clone)]
struct Motion {
    start: [f64; 6],
    target: [f64; 6],
    /// Leading-axis distance, rad.
    length: f64,
    s: f64,
    sdot: f64,
    a: f64,
    v: f64,
    /// Some(deceleration) once stopj was received.
    braking: Option<f64>,
}

#[derive(Debug)]
struct Sim {
    q: [f64; 6],
    qd: [f64; 6],
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    motion: Option<Motion>,
    queue: VecDeque<(Vec<f64>, f64, f64)>,
    /// Settling phase: (target, time left, total).
    settling: Option<([f64; 6], f64)>,
    armed: Vec<Fault>,
    settle_time: f64,
    overshoot: f64,
    program_name: String,
}

impl Sim {
    fn new(c: &FakeUrConfig) -> Self {
        Sim {
            q: c.initial_q,
            qd: [0.0; 6],
            robot_mode: if c.powered {
                robot_mode::RUNNING
            } else {
                robot_mode::POWER_OFF
            },
            safety_mode: safety_mode::NORMAL,
            runtime_state: runtime_state::STOPPED,
            motion: None,
            queue: VecDeque::new(),
            settling: None,
            armed: Vec::new(),
            settle_time: c.settle_time.as_secs_f64(),
            overshoot: c.settle_overshoot,
            program_name: "<unnamed>".into(),
        }
    }

    fn halt(&mut self) {
        self.motion = None;
        self.settling = None;
        self.queue.clear();
        self.qd = [0.0; 6];
        self.runtime_state = runtime_state::STOPPED;
    }

    fn protective_stop(&mut self) {
        self.halt();
        self.safety_mode = safety_mode::PROTECTIVE_STOP;
    }

    fn start_next(&mut self) {
        let Some((q, a, v)) = self.queue.pop_front() else {
            return;
        };
        let mut target = self.q;
        for (t, x) in target.iter_mut().zip(q.iter()) {
            *t = *x;
        }
        let length = self
            .q
            .iter()
            .zip(&target)
            .map(|(a, b)| (b - a).abs())
            .fold(0.0, f64::max);
        self.settling = None;
        self.motion = Some(Motion {
            start: self.q,
            target,
            length,
            s: 0.0,
            sdot: 0.0,
            a,
            v,
            braking: None,
        });
        self.runtime_state = runtime_state::PLAYING;
    }

    /// Advance by `dt` seconds. Returns faults that fired.
    #[allow(clippy::needless_range_loop)]
    fn step(&mut self, dt: f64) -> Vec<Fault> {
        let mut fired = Vec::new();
        if self.motion.is_none() && self.settling.is_none() && !self.queue.is_empty() {
            self.start_next();
        }
        if let Some(m) = &mut self.motion {
            let prev_q = self.q;
            let remaining = (m.length - m.s).max(0.0);
            match m.braking {
                Some(dec) => m.sdot = (m.sdot - dec * dt).max(0.0),
                None => {
                    let cap = (2.0 * m.a * remaining).sqrt();
                    m.sdot = (m.sdot + m.a * dt).min(m.v).min(cap.max(m.a * dt * 0.5));
                }
            }
            m.s = (m.s + m.sdot * dt).min(m.length);
            let frac = if m.length > 0.0 { m.s / m.length } else { 1.0 };
            for i in 0..6 {
                self.q[i] = m.start[i] + (m.target[i] - m.start[i]) * frac;
                self.qd[i] = if dt > 0.0 {
                    (self.q[i] - prev_q[i]) / dt
                } else {
                    0.0
                };
            }
            if !self.armed.is_empty() && m.braking.is_none() && frac >= 0.5 {
                fired.append(&mut self.armed);
            }
            let done_braking = m.braking.is_some() && m.sdot <= 0.0;
            let arrived = m.length - m.s <= 1e-12;
            if done_braking {
                self.motion = None;
                self.qd = [0.0; 6];
                if self.queue.is_empty() {
                    self.runtime_state = runtime_state::STOPPED;
                } else {
                    self.start_next();
                }
            } else if arrived {
                let target = m.target;
                self.motion = None;
                self.q = target;
                if self.queue.is_empty() {
                    self.settling = Some((target, self.settle_time));
                } else {
                    self.start_next();
                }
            }
        } else if let Some((target, left)) = &mut self.settling {
            *left -= dt;
            let elapsed = self.settle_time - *left;
            if *left <= 0.0 {
                self.q = *target;
                self.qd = [0.0; 6];
                self.settling = None;
                self.runtime_state = runtime_state::STOPPED;
            } else {
                // Small decaying oscillation around the target (tau = settle_time / 4).
                let tau = (self.settle_time / 4.0).max(1e-3);
                let w = 2.0 * std::f64::consts::PI / (self.settle_time / 2.0).max(1e-3);
                let env = self.overshoot * (-elapsed / tau).exp();
                for i in 0..6 {
                    self.q[i] = target[i] + env * (w * elapsed).cos();
                    self.qd[i] = env * (-(w * elapsed).cos() / tau - w * (w * elapsed).sin());
                }
            }
        }
        fired
    }

    fn run_program(&mut self, cmds: Vec<ScriptCommand>, name: String) {
        // A new program replaces the running one.
        for c in cmds {
            match c {
                ScriptCommand::Movej { q, a, v } => {
                    if self.queue.is_empty()
                        && self
                            .motion
                            .as_ref()
                            .map(|m| m.braking.is_none())
                            .unwrap_or(false)
                    {
                        // Replace the current motion: continue from where we are.
                        self.motion = None;
                    }
                    self.queue.push_back((q, a, v));
                }
                ScriptCommand::Stopj { a } => {
                    self.queue.clear();
                    self.settling = None;
                    match &mut self.motion {
                        Some(m) => m.braking = Some(a),
                        None => self.halt(),
                    }
                }
            }
        }
        self.program_name = name;
        if self.motion.is_none() && !self.queue.is_empty() {
            self.start_next();
        }
    }
}

fn sim_loop(shared: Arc<Shared>) {
    let tick = Duration::from_millis(2);
    let mut last = Instant::now();
    while !shared.stopped() {
        std::thread::sleep(tick);
        let now = Instant::now();
        let dt = (now - last).as_secs_f64().min(0.05);
        last = now;
        let fired = shared.lock_sim().step(dt);
        for f in fired {
            apply_fault(&shared, f);
        }
    }
}

// ----------------------------------------------------------------------------- networking

fn accept_loop(shared: Arc<Shared>, listener: TcpListener, kind: Service) {
    while !shared.stopped() {
        match listener.accept() {
            Ok((stream, peer)) => {
                if kind != Service::Primary && shared.unreachable.load(Ordering::SeqCst) {
                    let _ = stream.shutdown(Shutdown::Both);
                    continue;
                }
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                if let Ok(clone) = stream.try_clone()
                    && let Ok(mut c) = shared.conns.lock()
                {
                    c.push((kind, clone));
                }
                let s = shared.clone();
                let ticket = (kind == Service::Script).then(|| shared.script_ticket());
                let handle = std::thread::Builder::new()
                    .name("fake-ur-conn".into())
                    .spawn(move || match kind {
                        Service::Rtde => {
                            s.rtde_clients.fetch_add(1, Ordering::SeqCst);
                            rtde_conn(&s, stream, peer);
                            s.rtde_clients.fetch_sub(1, Ordering::SeqCst);
                        }
                        Service::Script => {
                            let ticket = ticket.unwrap_or_default();
                            script_conn(&s, stream, ticket);
                            s.end_script_turn(ticket);
                        }
                        Service::Dashboard => dashboard_conn(&s, stream),
                        Service::Primary => primary_conn(&s, stream),
                    });
                if let (Ok(h), Ok(mut t)) = (handle, shared.threads.lock()) {
                    t.retain(|h| !h.is_finished());
                    t.push(h);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

struct Recipe {
    names: Vec<String>,
    types: Vec<DataType>,
    period: Duration,
}

fn value_for(name: &str, t: DataType, snap: &Snapshot, shared: &Shared) -> Value {
    match name {
        "timestamp" => Value::Double(snap.time),
        "actual_q" | "target_q" => Value::Vector6d(snap.q),
        "actual_qd" | "target_qd" => Value::Vector6d(snap.qd),
        "actual_TCP_pose" | "target_TCP_pose" => {
            Value::Vector6d(rotvec_from_pose(&(shared.kin)(&snap.q)))
        }
        "robot_mode" => Value::Int32(snap.robot_mode),
        "safety_mode" | "safety_status" => Value::Int32(snap.safety_mode),
        "runtime_state" => Value::Uint32(snap.runtime_state),
        "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
        "joint_mode" => Value::Vector6Int32([253; 6]), // JOINT_RUNNING_MODE
        "robot_status_bits" => {
            let powered = snap.robot_mode >= robot_mode::POWER_ON;
            let running = snap.runtime_state == runtime_state::PLAYING;
            Value::Uint32(powered as u32 | (running as u32) << 1)
        }
        "safety_status_bits" => {
            let normal = snap.safety_mode == safety_mode::NORMAL;
            let pstop = snap.safety_mode == safety_mode::PROTECTIVE_STOP;
            Value::Uint32(normal as u32 | (pstop as u32) << 2)
        }
        _ => Value::zero(t),
    }
}

struct Snapshot {
    time: f64,
    q: [f64; 6],
    qd: [f64; 6],
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
}

fn snapshot(shared: &Shared) -> Snapshot {
    let time = shared.start.elapsed().as_secs_f64();
    let sim = shared.lock_sim();
    Snapshot {
        time,
        q: sim.q,
        qd: sim.qd,
        robot_mode: sim.robot_mode,
        safety_mode: sim.safety_mode,
        runtime_state: sim.runtime_state,
    }
}

fn send_server(stream: &mut TcpStream, p: &ServerPacket) -> bool {
    match codec::encode_server(p) {
        Ok(b) => stream.write_all(&b).is_ok(),
        Err(_) => false,
    }
}

/// State of one RTDE connection shared by its reader (requests) and streamer (data).
struct RtdeConn {
    writer: Mutex<TcpStream>,
    recipe: Mutex<Option<Arc<Recipe>>>,
    started: AtomicBool,
    closed: AtomicBool,
    generation: u64,
}

impl RtdeConn {
    fn send(&self, p: &ServerPacket) -> bool {
        let mut w = self.writer.lock().unwrap_or_else(|e| e.into_inner());
        let ok = send_server(&mut w, p);
        if !ok {
            self.closed.store(true, Ordering::SeqCst);
        }
        ok
    }
    fn alive(&self, shared: &Shared) -> bool {
        !self.closed.load(Ordering::SeqCst)
            && !shared.stopped()
            && shared.drop_gen.load(Ordering::SeqCst) == self.generation
    }
}

/// Sends data packages at the recipe frequency (sleep-timed: socket read timeouts are
/// too coarse for 500 Hz).
fn rtde_streamer(shared: Arc<Shared>, conn: Arc<RtdeConn>) {
    let mut next_send = Instant::now();
    let mut was_started = false;
    while conn.alive(&shared) {
        let recipe = conn.recipe.lock().map(|r| r.clone()).unwrap_or(None);
        let started = conn.started.load(Ordering::SeqCst);
        let Some(r) = recipe.filter(|_| started) else {
            was_started = false;
            std::thread::sleep(Duration::from_millis(2));
            continue;
        };
        if !was_started {
            next_send = Instant::now();
            was_started = true;
        }
        let now = Instant::now();
        if next_send > now {
            std::thread::sleep(next_send - now);
        }
        if !shared.stall.load(Ordering::SeqCst) {
            let snap = snapshot(&shared);
            let values: Vec<Value> = r
                .names
                .iter()
                .zip(&r.types)
                .map(|(n, t)| value_for(n, *t, &snap, &shared))
                .collect();
            let pkt = ServerPacket::Data {
                recipe_id: 1,
                payload: codec::encode_values(&values),
            };
            if !conn.send(&pkt) {
                break;
            }
            shared.data_packets.fetch_add(1, Ordering::SeqCst);
        }
        next_send += r.period;
        let now = Instant::now();
        if next_send + r.period < now {
            next_send = now + r.period; // fell behind: skip, as a real controller does
        }
    }
}

fn rtde_conn(shared: &Arc<Shared>, mut stream: TcpStream, _peer: SocketAddr) {
    let max_freq = if shared.config_version.0 >= 5 {
        500.0
    } else {
        125.0
    };
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let Ok(writer) = stream.try_clone() else {
        return;
    };
    let conn = Arc::new(RtdeConn {
        writer: Mutex::new(writer),
        recipe: Mutex::new(None),
        started: AtomicBool::new(false),
        closed: AtomicBool::new(false),
        generation: shared.drop_gen.load(Ordering::SeqCst),
    });
    let streamer = {
        let (s, c) = (shared.clone(), conn.clone());
        std::thread::Builder::new()
            .name("fake-ur-rtde-stream".into())
            .spawn(move || rtde_streamer(s, c))
    };
    let mut framer = Framer::new();
    let mut buf = [0u8; 4096];
    'outer: while conn.alive(shared) {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => framer.push(&buf[..n]),
            Err(e) if super::is_transient(&e) => continue,
            Err(_) => break,
        }
        loop {
            let (kind, payload) = match framer.next_packet() {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(_) => break 'outer, // corrupt stream: cannot resynchronise
            };
            let packet = match codec::decode_client(kind, &payload) {
                Ok(p) => p,
                Err(e) => {
                    let msg = ServerPacket::TextMessage {
                        message: format!("bad packet: {e}"),
                        source: "RTDE".into(),
                        level: codec::level::ERROR,
                    };
                    if !conn.send(&msg) {
                        break 'outer;
                    }
                    continue;
                }
            };
            let started = conn.started.load(Ordering::SeqCst);
            let reply = match packet {
                ClientPacket::RequestProtocolVersion(v) => {
                    Some(ServerPacket::ProtocolVersionAccepted(v == 2))
                }
                ClientPacket::GetControllerVersion => {
                    let (major, minor, bugfix, build) = shared.config_version;
                    Some(ServerPacket::ControllerVersion {
                        major,
                        minor,
                        bugfix,
                        build,
                    })
                }
                ClientPacket::SetupOutputs {
                    frequency,
                    variables,
                } => {
                    let found: Vec<Option<DataType>> =
                        variables.iter().map(|n| codec::output_type(n)).collect();
                    let type_names: Vec<String> = found
                        .iter()
                        .map(|t| {
                            t.map(|t| t.name().to_string())
                                .unwrap_or_else(|| "NOT_FOUND".into())
                        })
                        .collect();
                    let ok_freq = frequency.is_finite() && frequency > 0.0 && frequency <= max_freq;
                    let ok = !variables.is_empty()
                        && found.iter().all(Option::is_some)
                        && ok_freq
                        && !started;
                    if ok {
                        let recipe = Recipe {
                            names: variables,
                            types: found.into_iter().flatten().collect(),
                            period: Duration::from_secs_f64(1.0 / frequency),
                        };
                        if let Ok(mut r) = conn.recipe.lock() {
                            *r = Some(Arc::new(recipe));
                        }
                    }
                    if !ok_freq {
                        conn.send(&ServerPacket::TextMessage {
                            message: format!("frequency {frequency} outside (0, {max_freq}]"),
                            source: "RTDE".into(),
                            level: codec::level::ERROR,
                        });
                    }
                    Some(ServerPacket::SetupOutputsReply {
                        recipe_id: if ok { 1 } else { 0 },
                        types: type_names,
                    })
                }
                ClientPacket::SetupInputs { variables } => Some(ServerPacket::SetupInputsReply {
                    recipe_id: 0,
                    types: variables.iter().map(|_| "NOT_FOUND".to_string()).collect(),
                }),
                ClientPacket::Start => {
                    let has_recipe = conn.recipe.lock().map(|r| r.is_some()).unwrap_or(false);
                    // Reply first so the accept precedes the first data package.
                    let ok = conn.send(&ServerPacket::StartAccepted(has_recipe));
                    conn.started.store(has_recipe, Ordering::SeqCst);
                    if !ok {
                        break 'outer;
                    }
                    None
                }
                ClientPacket::Pause => {
                    conn.started.store(false, Ordering::SeqCst);
                    Some(ServerPacket::PauseAccepted(true))
                }
                ClientPacket::TextMessage {
                    message,
                    source,
                    level,
                } => {
                    if let Ok(mut m) = shared.messages.lock() {
                        m.push(format!("[{level}] {source}: {message}"));
                    }
                    None
                }
                ClientPacket::Data { .. } => None,
            };
            if let Some(r) = reply
                && !conn.send(&r)
            {
                break 'outer;
            }
        }
    }
    conn.closed.store(true, Ordering::SeqCst);
    let _ = stream.shutdown(Shutdown::Both);
    if let Ok(h) = streamer {
        let _ = h.join();
    }
}

fn script_conn(shared: &Shared, stream: TcpStream, ticket: u64) {
    let mut my_turn = false;
    let mut run = |program: String| {
        if !my_turn {
            shared.wait_script_turn(ticket);
            my_turn = true;
        }
        execute_program(shared, program);
        // Later connections need not wait for this one to close.
        shared.end_script_turn(ticket);
    };
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut reader = BufReader::new(stream);
    let mut program = String::new();
    let mut depth: i32 = 0;
    let mut line = String::new();
    loop {
        if shared.stopped() {
            return;
        }
        match (&mut reader).take(65_536).read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {
                if !line.ends_with('\n') && line.len() < 65_536 {
                    continue; // partial line; keep reading
                }
                let t = line.trim().to_string();
                program.push_str(&line);
                line.clear();
                let first = t
                    .split(|c: char| !c.is_alphanumeric() && c != '_')
                    .next()
                    .unwrap_or("");
                match first {
                    "def" | "sec" | "if" | "while" | "for" | "thread" => depth += 1,
                    "end" => depth -= 1,
                    _ => {}
                }
                if depth <= 0 {
                    let p = std::mem::take(&mut program);
                    depth = 0;
                    if !p.trim().is_empty() {
                        run(p);
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => break,
        }
    }
    if !program.trim().is_empty() {
        run(program);
    }
}

fn execute_program(shared: &Shared, program: String) {
    let name = program
        .lines()
        .find_map(|l| {
            l.trim()
                .strip_prefix("def ")
                .map(|r| r.split('(').next().unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "<unnamed>".into());
    if let Ok(mut p) = shared.programs.lock() {
        p.push(program.clone());
    }
    if !shared.remote.load(Ordering::SeqCst) {
        return; // local control: the secondary interface ignores programs
    }
    let Ok(cmds) = parse_commands(&program) else {
        return;
    };
    let mut sim = shared.lock_sim();
    let is_stop_only = cmds
        .iter()
        .all(|c| matches!(c, ScriptCommand::Stopj { .. }));
    if sim.safety_mode != safety_mode::NORMAL && !is_stop_only {
        return; // programs cannot start during a protective stop
    }
    if sim.robot_mode != robot_mode::RUNNING && !is_stop_only {
        return; // not powered / brakes engaged
    }
    sim.run_program(cmds, name);
}

/// Robot State messages every 100 ms until the client leaves or the fake stops.
fn primary_conn(shared: &Shared, mut stream: TcpStream) {
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let payload = shared
        .kinematics_info
        .map(|k| {
            primary::encode_sub_package(
                primary::KINEMATICS_INFO,
                &primary::encode_kinematics_info(&k),
            )
        })
        .unwrap_or_default();
    let message = primary::encode_message(primary::ROBOT_STATE, &payload);
    while !shared.stopped() {
        if stream.write_all(&message).is_err() {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn dashboard_conn(shared: &Shared, stream: TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(stream);
    if writer
        .write_all(b"Connected: Universal Robots Dashboard Server\n")
        .is_err()
    {
        return;
    }
    let mut line = String::new();
    loop {
        if shared.stopped() {
            return;
        }
        match (&mut reader).take(4096).read_line(&mut line) {
            Ok(0) => return,
            Ok(_) => {
                if !line.ends_with('\n') && line.len() < 4096 {
                    continue;
                }
                let cmd = line.trim().to_string();
                line.clear();
                let (reply, quit) = dashboard_reply(shared, &cmd);
                if writer.write_all(format!("{reply}\n").as_bytes()).is_err() || quit {
                    return;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => return,
        }
    }
}

fn dashboard_reply(shared: &Shared, cmd: &str) -> (String, bool) {
    let remote = shared.remote.load(Ordering::SeqCst);
    let lower = cmd.to_ascii_lowercase();
    let local_refusal =
        "Command is not allowed due to the robot being in local control mode".to_string();
    let mut sim = shared.lock_sim();
    let reply = match lower.as_str() {
        "robotmode" => format!("Robotmode: {}", robot_mode_name(sim.robot_mode)),
        "safetystatus" => format!("Safetystatus: {}", safety_mode_name(sim.safety_mode)),
        "safetymode" => format!("Safetymode: {}", safety_mode_name(sim.safety_mode)),
        "is in remote control" => remote.to_string(),
        "power on" if !remote => local_refusal,
        "power on" => {
            if sim.robot_mode == robot_mode::POWER_OFF {
                sim.robot_mode = robot_mode::IDLE;
            }
            "Powering on".into()
        }
        "power off" if !remote => local_refusal,
        "power off" => {
            sim.halt();
            sim.robot_mode = robot_mode::POWER_OFF;
            "Powering off".into()
        }
        "brake release" if !remote => local_refusal,
        "brake release" => {
            if sim.robot_mode == robot_mode::IDLE || sim.robot_mode == robot_mode::POWER_ON {
                sim.robot_mode = robot_mode::RUNNING;
            }
            "Brake releasing".into()
        }
        "unlock protective stop" => {
            if sim.safety_mode == safety_mode::PROTECTIVE_STOP {
                sim.safety_mode = safety_mode::NORMAL;
            }
            "Protective stop releasing".into()
        }
        "close safety popup" => "closing safety popup".into(),
        "stop" => {
            sim.halt();
            "Stopped".into()
        }
        "running" => format!(
            "Program running: {}",
            sim.runtime_state == runtime_state::PLAYING
        ),
        "programstate" => {
            let playing = sim.runtime_state == runtime_state::PLAYING;
            format!(
                "{} {}",
                if playing { "PLAYING" } else { "STOPPED" },
                sim.program_name
            )
        }
        "polyscopeversion" => {
            let (a, b, c, d) = shared.config_version;
            format!("URSoftware {a}.{b}.{c}.{d} (Jan 01 2024)")
        }
        "get robot model" => shared.robot_model.clone(),
        "get serial number" => "20000000000".into(),
        "quit" => return ("Disconnected".into(), true),
        _ => format!("could not understand: '{cmd}'"),
    };
    (reply, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim() -> Sim {
        let cfg = FakeUrConfig::new(
            [0.0; 6],
            Box::new(|_| {
                [
                    [1.0, 0.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                    [0.0; 4],
                ]
            }),
        );
        Sim::new(&cfg)
    }

    #[test]
    fn movej_profile_reaches_target_and_respects_speed() {
        let mut s = sim();
        s.run_program(
            vec![ScriptCommand::Movej {
                q: vec![1.0, 0.5, 0.0, 0.0, 0.0, -1.0],
                a: 2.0,
                v: 0.5,
            }],
            "p".into(),
        );
        assert_eq!(s.runtime_state, runtime_state::PLAYING);
        let mut t = 0.0;
        let mut peak: f64 = 0.0;
        while s.runtime_state == runtime_state::PLAYING && t < 10.0 {
            s.step(0.002);
            t += 0.002;
            peak = peak.max(s.qd[0].abs());
        }
        // Leading axis 1 rad at 0.5 rad/s with a = 2: 2 s + 0.25 s, plus settling.
        assert!(t > 2.2 && t < 2.5, "took {t}");
        assert!(peak <= 0.5 + 1e-6 && peak > 0.49, "peak {peak}");
        assert_eq!(s.q, [1.0, 0.5, 0.0, 0.0, 0.0, -1.0]);
        assert_eq!(s.qd, [0.0; 6]);
    }

    #[test]
    fn stopj_brakes_and_protective_stop_halts() {
        let mut s = sim();
        s.run_program(
            vec![ScriptCommand::Movej {
                q: vec![2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                a: 10.0,
                v: 1.0,
            }],
            "p".into(),
        );
        for _ in 0..200 {
            s.step(0.002);
        }
        let q_at_stop = s.q[0];
        s.run_program(vec![ScriptCommand::Stopj { a: 10.0 }], "s".into());
        for _ in 0..200 {
            s.step(0.002);
        }
        assert_eq!(s.runtime_state, runtime_state::STOPPED);
        assert!(s.motion.is_none());
        // From 1 rad/s at 10 rad/s² the brake distance is 0.05 rad.
        assert!(
            (s.q[0] - q_at_stop - 0.05).abs() < 0.01,
            "{} {}",
            s.q[0],
            q_at_stop
        );
        s.run_program(
            vec![ScriptCommand::Movej {
                q: vec![0.0; 6],
                a: 10.0,
                v: 1.0,
            }],
            "p".into(),
        );
        s.step(0.01);
        s.protective_stop();
        assert_eq!(s.safety_mode, safety_mode::PROTECTIVE_STOP);
        assert_eq!(s.qd, [0.0; 6]);
        assert!(s.motion.is_none());
    }
}
