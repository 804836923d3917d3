//! A conformance suite every [`Robot`] and [`Camera`] implementation must pass.
//!
//! Plain functions on `&dyn Robot` / `&dyn Camera` returning `Err(text)` on the first
//! broken promise, so that the unit tests of one driver and the integration tests of
//! another (the UR client against the fake controller, the replay camera, the simulated
//! cell) check the same behaviour:
//!
//! ```no_run
//! use armcal::hardware::conformance;
//! use armcal::hardware::sim::{SimCell, SimOptions};
//! use armcal::sim::WorldOptions;
//!
//! let cell = SimCell::from_world_options(&WorldOptions::default(), 0, SimOptions::instant()).unwrap();
//! conformance::robot_basic(&cell.robot(), &cell.joint_limits()).unwrap();
//! conformance::camera_fresh_frames(&cell.camera(), 3).unwrap();
//! ```
//!
//! The robot checks move the arm by small amounts around where it stands (0.1 rad per
//! joint, 1.2 rad on the first joint for the stop and fault checks), staying
//! [`conformance_motion`]'s `limit_margin` inside the limits, and bring it back.
//! The stop and fault checks need moves that take wall-clock time (a simulated cell
//! with `time_scale > 0`, or a real or fake controller).

use std::time::{Duration, Instant, SystemTime};

use super::camera::{Camera, PixelFormat};
use super::robot::{JointLimits, MotionLimits, Robot, RobotError, SafetyState};

/// Motion limits the suite moves with: half speed, full acceleration, 1 mrad and
/// 10 mrad/s settling tolerances, 20 s timeout, 0.05 rad margin.
pub fn conformance_motion() -> MotionLimits {
    MotionLimits {
        speed_fraction: 0.5,
        acceleration_fraction: 1.0,
        joint_tolerance: 1e-3,
        velocity_tolerance: 1e-2,
        settle_timeout: Duration::from_secs(20),
        limit_margin: 0.05,
    }
}

/// First joint moved by this much in the stop and fault checks, rad.
const LONG_MOVE: f64 = 1.2;
/// Travel time the long move aims at, s.
const LONG_MOVE_SECONDS: f64 = 2.0;

fn fmt_err(what: &str, e: impl std::fmt::Display) -> String {
    format!("{what}: {e}")
}

/// Poll `f` every 5 ms until it is true or `within` has passed.
fn eventually(within: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    loop {
        if f() {
            return true;
        }
        if t0.elapsed() > within {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn check_limits(r: &dyn Robot, limits: &JointLimits) -> Result<Vec<f64>, String> {
    let js = r.joint_state().map_err(|e| fmt_err("joint_state", e))?;
    let n = limits.joint_count();
    if js.positions.len() != n || js.velocities.len() != n {
        return Err(format!(
            "joint_state has {} positions and {} velocities, the limits {n} joints",
            js.positions.len(),
            js.velocities.len()
        ));
    }
    Ok(js.positions)
}

/// `q` with every joint moved by `delta` toward the side with room (inside the margin).
fn nearby(q: &[f64], limits: &JointLimits, margin: f64, delta: f64) -> Vec<f64> {
    q.iter()
        .enumerate()
        .map(|(i, &v)| {
            if v + delta <= limits.upper[i] - margin - 1e-6 {
                v + delta
            } else {
                v - delta
            }
        })
        .collect()
}

/// `q` with the first joint moved by up to [`LONG_MOVE`] toward the side with more room,
/// and motion limits that make the move take about [`LONG_MOVE_SECONDS`].
fn long_move(q: &[f64], limits: &JointLimits) -> (Vec<f64>, MotionLimits) {
    let m = conformance_motion();
    let mut t = q.to_vec();
    let up = limits.upper[0] - m.limit_margin - 0.01 - q[0];
    let down = q[0] - (limits.lower[0] + m.limit_margin + 0.01);
    let d = LONG_MOVE.min(up.max(down));
    t[0] = if up >= down { q[0] + d } else { q[0] - d };
    let vmin = limits
        .max_velocity
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let speed = (d / LONG_MOVE_SECONDS / vmin).clamp(0.01, 1.0);
    (
        t,
        MotionLimits {
            speed_fraction: speed,
            ..m
        },
    )
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn is_rigid(t: &[[f64; 4]; 4]) -> bool {
    if t.iter().flatten().any(|v| !v.is_finite()) || t[3] != [0.0, 0.0, 0.0, 1.0] {
        return false;
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| t[k][i] * t[k][j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-6 {
                return false;
            }
        }
    }
    true
}

/// Reading state, pose and status, and a small move there and back.
///
/// Checks: a model name; joint state with one finite entry a joint and non-decreasing
/// timestamps; a rigid flange pose; normal safety and no program running at rest; a
/// 0.1 rad move on every joint that settles within the tolerance with a consistent
/// [`MoveReport`](super::robot::MoveReport), after which the state reports the target
/// at rest and the pose has changed; and the move back.
pub fn robot_basic(r: &dyn Robot, limits: &JointLimits) -> Result<(), String> {
    if r.model().trim().is_empty() {
        return Err("model() is empty".into());
    }
    let a = r.joint_state().map_err(|e| fmt_err("joint_state", e))?;
    let q0 = check_limits(r, limits)?;
    if a.positions
        .iter()
        .chain(&a.velocities)
        .any(|v| !v.is_finite())
        || !a.timestamp.is_finite()
    {
        return Err(format!("joint_state has non-finite values: {a:?}"));
    }
    std::thread::sleep(Duration::from_millis(20));
    let b = r.joint_state().map_err(|e| fmt_err("joint_state", e))?;
    if b.timestamp < a.timestamp {
        return Err(format!(
            "controller timestamp went backwards: {} then {}",
            a.timestamp, b.timestamp
        ));
    }
    let pose0 = r.flange_pose().map_err(|e| fmt_err("flange_pose", e))?;
    if !is_rigid(&pose0) {
        return Err(format!("flange_pose is not a rigid transform: {pose0:?}"));
    }
    let st = r.status().map_err(|e| fmt_err("status", e))?;
    if st.safety != SafetyState::Normal || st.program_running {
        return Err(format!("status at rest is not normal and idle: {st:?}"));
    }
    let m = conformance_motion();
    let target = nearby(&q0, limits, m.limit_margin, 0.1);
    let rep = r
        .move_joints(&target, &m)
        .map_err(|e| fmt_err("move_joints to a nearby target", e))?;
    if rep.final_positions.len() != target.len() {
        return Err(format!("MoveReport has the wrong joint count: {rep:?}"));
    }
    let err = max_abs_diff(&rep.final_positions, &target);
    if rep.max_joint_error > m.joint_tolerance || (err - rep.max_joint_error).abs() > 1e-9 {
        return Err(format!(
            "MoveReport max_joint_error {} is not within {} or not |final - target| = {err}",
            rep.max_joint_error, m.joint_tolerance
        ));
    }
    if rep.elapsed > m.settle_timeout {
        return Err(format!("move took {:?}, past the timeout", rep.elapsed));
    }
    let js = r
        .joint_state()
        .map_err(|e| fmt_err("joint_state after a move", e))?;
    if max_abs_diff(&js.positions, &target) > m.joint_tolerance
        || js.velocities.iter().any(|v| v.abs() > m.velocity_tolerance)
        || js.timestamp < b.timestamp
    {
        return Err(format!(
            "after the move the state is not at rest at {target:?}: {js:?}"
        ));
    }
    let pose1 = r.flange_pose().map_err(|e| fmt_err("flange_pose", e))?;
    let moved = pose0
        .iter()
        .flatten()
        .zip(pose1.iter().flatten())
        .any(|(x, y)| (x - y).abs() > 1e-6);
    if !moved || !is_rigid(&pose1) {
        return Err(format!(
            "flange pose did not follow the move: {pose0:?} -> {pose1:?}"
        ));
    }
    r.move_joints(&q0, &m)
        .map_err(|e| fmt_err("move_joints back", e))?;
    Ok(())
}

/// Targets outside the limits (minus margin), of the wrong length, non-finite, or
/// with bad fractions are refused with typed errors before the arm moves.
pub fn robot_rejects_out_of_limits(r: &dyn Robot, limits: &JointLimits) -> Result<(), String> {
    let q0 = check_limits(r, limits)?;
    let m = conformance_motion();
    let n = q0.len();
    for joint in [0, n - 1] {
        for (side, value) in [
            ("upper", limits.upper[joint] - m.limit_margin / 2.0),
            ("lower", limits.lower[joint] - 0.1),
        ] {
            let mut t = q0.clone();
            t[joint] = value;
            match r.move_joints(&t, &m) {
                Err(RobotError::LimitViolation {
                    joint: j,
                    value: v,
                    lower,
                    upper,
                }) if j == joint && v == value => {
                    let (lo, up) = (
                        limits.lower[joint] + m.limit_margin,
                        limits.upper[joint] - m.limit_margin,
                    );
                    if (lower - lo).abs() > 1e-9 || (upper - up).abs() > 1e-9 {
                        return Err(format!(
                            "LimitViolation range [{lower}, {upper}] should be [{lo}, {up}]"
                        ));
                    }
                }
                other => {
                    return Err(format!(
                        "joint {joint} past its {side} limit: expected LimitViolation, got {other:?}"
                    ));
                }
            }
        }
    }
    let mut nan = q0.clone();
    nan[0] = f64::NAN;
    let bad_speed = MotionLimits {
        speed_fraction: 1.5,
        ..m.clone()
    };
    let short = q0[..n - 1].to_vec();
    for (what, res) in [
        ("wrong joint count", r.move_joints(&short, &m)),
        ("NaN target", r.move_joints(&nan, &m)),
        ("speed_fraction 1.5", r.move_joints(&q0, &bad_speed)),
    ] {
        if !matches!(res, Err(RobotError::InvalidRequest { .. })) {
            return Err(format!("{what}: expected InvalidRequest, got {res:?}"));
        }
    }
    std::thread::sleep(Duration::from_millis(20));
    let js = r.joint_state().map_err(|e| fmt_err("joint_state", e))?;
    if max_abs_diff(&js.positions, &q0) > 1e-6 || js.velocities.iter().any(|v| v.abs() > 1e-6) {
        return Err(format!(
            "the arm moved after refused requests: {q0:?} -> {js:?}"
        ));
    }
    Ok(())
}

/// [`Robot::stop`] from another thread aborts a blocking move with
/// [`RobotError::Aborted`] promptly, the arm comes to rest short of the target, and the
/// next move works.
pub fn robot_stop_from_other_thread(r: &dyn Robot, limits: &JointLimits) -> Result<(), String> {
    let q0 = check_limits(r, limits)?;
    let (target, m) = long_move(&q0, limits);
    std::thread::scope(|s| {
        let mover = s.spawn(|| r.move_joints(&target, &m));
        let moving = eventually(Duration::from_secs(5), || {
            mover.is_finished()
                || r.joint_state()
                    .map(|js| max_abs_diff(&js.positions, &q0) > 1e-3)
                    .unwrap_or(false)
        });
        if !moving || mover.is_finished() {
            let _ = r.stop();
            return Err(format!(
                "the arm did not start moving toward {target:?} (or the move ended at once: {:?})",
                mover.join().ok()
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
        let stopped_at = Instant::now();
        r.stop().map_err(|e| fmt_err("stop", e))?;
        let res = mover
            .join()
            .map_err(|_| "move_joints panicked".to_string())?;
        let took = stopped_at.elapsed();
        if !matches!(res, Err(RobotError::Aborted { .. })) {
            return Err(format!("a stopped move returned {res:?}, not Aborted"));
        }
        if took > Duration::from_secs(2) {
            return Err(format!("move_joints returned {took:?} after stop()"));
        }
        Ok(())
    })?;
    let mut last: Option<Vec<f64>> = None;
    let still = eventually(Duration::from_secs(3), || {
        let Ok(js) = r.joint_state() else {
            return false;
        };
        let at_rest = js.velocities.iter().all(|v| v.abs() <= 1e-3)
            && last
                .as_ref()
                .is_some_and(|l| max_abs_diff(l, &js.positions) < 1e-6);
        last = Some(js.positions);
        at_rest
    });
    if !still {
        return Err(format!("the arm is still moving after stop(): {last:?}"));
    }
    let q = last.unwrap_or_default();
    if max_abs_diff(&q, &target) < 1e-2 {
        return Err(format!(
            "the arm reached the target {target:?} despite stop()"
        ));
    }
    r.move_joints(&q0, &conformance_motion())
        .map_err(|e| fmt_err("a move after stop()", e))?;
    Ok(())
}

/// A fault that fires half way through a move (see [`robot_fault_mid_move`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MidMoveFault {
    /// The controller enters a protective stop.
    ProtectiveStop,
    /// The connection to the controller drops.
    Disconnect,
    /// The state stream stops delivering samples.
    StalledStream,
}

/// How [`robot_fault_mid_move`] reaches behind the driver, into the (fake or simulated)
/// controller.
pub struct FaultHooks<'a> {
    /// Arm the fault so that it fires half way through the next move.
    pub arm: &'a dyn Fn(),
    /// Whether the arm is physically still, asked of the controller itself (this must
    /// work while the driver has lost its connection).
    pub arm_still: &'a dyn Fn() -> bool,
    /// Clear the fault on the controller side (resume the stream, unlock a protective
    /// stop); a dropped connection may stay dropped for this driver instance.
    pub clear: &'a dyn Fn(),
}

/// A fault mid-move surfaces as its typed error within bounded time and leaves the arm
/// stopped short of the target:
///
/// * [`MidMoveFault::ProtectiveStop`] → [`RobotError::ProtectiveStop`]; status shows
///   it, the next move is refused with the same error, and after `clear` a move works.
/// * [`MidMoveFault::Disconnect`] → [`RobotError::Disconnected`]; while the controller
///   stays unreachable later joint reads and moves fail with it too instead of hanging
///   (`clear` is called at the end; drivers that reconnect do so on their next call).
/// * [`MidMoveFault::StalledStream`] → [`RobotError::Timeout`]; joint reads time out
///   too, and after `clear` they recover and a move works.
pub fn robot_fault_mid_move(
    r: &dyn Robot,
    limits: &JointLimits,
    fault: MidMoveFault,
    hooks: &FaultHooks<'_>,
) -> Result<(), String> {
    let q0 = check_limits(r, limits)?;
    let (target, m) = long_move(&q0, limits);
    (hooks.arm)();
    let t0 = Instant::now();
    let res = r.move_joints(&target, &m);
    let took = t0.elapsed();
    let typed = match fault {
        MidMoveFault::ProtectiveStop => matches!(res, Err(RobotError::ProtectiveStop { .. })),
        MidMoveFault::Disconnect => matches!(res, Err(RobotError::Disconnected { .. })),
        MidMoveFault::StalledStream => matches!(res, Err(RobotError::Timeout { .. })),
    };
    if !typed {
        (hooks.clear)();
        return Err(format!("{fault:?} mid-move: got {res:?}"));
    }
    if took > Duration::from_secs_f64(LONG_MOVE_SECONDS * 2.0 + 3.0) {
        (hooks.clear)();
        return Err(format!("{fault:?} mid-move took {took:?} to surface"));
    }
    if !eventually(Duration::from_secs(3), hooks.arm_still) {
        (hooks.clear)();
        return Err(format!(
            "{fault:?} mid-move: the arm is still moving 3 s after the error"
        ));
    }
    match fault {
        MidMoveFault::ProtectiveStop => after_protective_stop(r, &q0, &target, hooks),
        MidMoveFault::Disconnect => {
            let js = r.joint_state();
            let mv = r.move_joints(&q0, &conformance_motion());
            let out = if !matches!(js, Err(RobotError::Disconnected { .. })) {
                Err(format!("joint_state after a disconnect: {js:?}"))
            } else if !matches!(mv, Err(RobotError::Disconnected { .. })) {
                Err(format!("move_joints after a disconnect: {mv:?}"))
            } else {
                Ok(())
            };
            (hooks.clear)();
            out
        }
        MidMoveFault::StalledStream => {
            let js = r.joint_state();
            (hooks.clear)();
            if !matches!(js, Err(RobotError::Timeout { .. })) {
                return Err(format!("joint_state during a stall: {js:?}"));
            }
            if !eventually(Duration::from_secs(2), || r.joint_state().is_ok()) {
                return Err("joint_state did not recover after the stall was cleared".into());
            }
            r.move_joints(&q0, &conformance_motion())
                .map(|_| ())
                .map_err(|e| fmt_err("a move after the stall", e))
        }
    }
}

fn after_protective_stop(
    r: &dyn Robot,
    q0: &[f64],
    target: &[f64],
    hooks: &FaultHooks<'_>,
) -> Result<(), String> {
    let st = r.status().map_err(|e| fmt_err("status", e));
    let js = r.joint_state().map_err(|e| fmt_err("joint_state", e));
    let refused = r.move_joints(q0, &conformance_motion());
    (hooks.clear)();
    let st = st?;
    if st.safety != SafetyState::ProtectiveStop {
        return Err(format!("status after a protective stop: {st:?}"));
    }
    let js = js?;
    if max_abs_diff(&js.positions, target) < 1e-2 {
        return Err(format!(
            "the arm reached the target despite the stop: {js:?}"
        ));
    }
    if !matches!(refused, Err(RobotError::ProtectiveStop { .. })) {
        return Err(format!("a move during a protective stop: {refused:?}"));
    }
    let normal = eventually(Duration::from_secs(2), || {
        r.status()
            .map(|s| s.safety == SafetyState::Normal)
            .unwrap_or(false)
    });
    if !normal {
        return Err("safety did not return to Normal after clearing".into());
    }
    r.move_joints(q0, &conformance_motion())
        .map(|_| ())
        .map_err(|e| fmt_err("a move after unlocking the protective stop", e))
}

/// `n` grabs return fresh, well-formed frames: the size and format of
/// [`Camera::info`], pixel data of the right length, a timestamp not before the call,
/// non-decreasing timestamps, sequence numbers that increase by one, and a depth image
/// of the same size exactly when `info().has_depth`.
pub fn camera_fresh_frames(c: &dyn Camera, n: usize) -> Result<(), String> {
    let info = c.info();
    let mut last: Option<(SystemTime, u64)> = None;
    for k in 0..n {
        let before = SystemTime::now();
        let f = c.grab().map_err(|e| fmt_err(&format!("grab {k}"), e))?;
        if (f.width, f.height, f.format) != (info.width, info.height, info.format) {
            return Err(format!(
                "frame {k} is {}x{} {:?}, info says {}x{} {:?}",
                f.width, f.height, f.format, info.width, info.height, info.format
            ));
        }
        let len_ok = match f.format.bytes_per_pixel() {
            Some(bpp) => f.data.len() == f.width as usize * f.height as usize * bpp,
            None => f.format == PixelFormat::Mjpeg && f.data.starts_with(&[0xFF, 0xD8]),
        };
        if !len_ok {
            return Err(format!(
                "frame {k}: {} data bytes do not fit {}x{} {:?}",
                f.data.len(),
                f.width,
                f.height,
                f.format
            ));
        }
        if f.timestamp < before {
            return Err(format!(
                "frame {k} is stale: taken {:?} before grab() was called",
                before.duration_since(f.timestamp).unwrap_or_default()
            ));
        }
        if let Some((t, seq)) = last {
            if f.timestamp < t {
                return Err(format!("frame {k}: timestamp went backwards"));
            }
            if f.sequence != seq + 1 {
                return Err(format!(
                    "frame {k}: sequence {} after {seq}, expected {}",
                    f.sequence,
                    seq + 1
                ));
            }
        }
        match (&f.depth, info.has_depth) {
            (Some(d), true) => {
                if (d.width, d.height) != (f.width, f.height)
                    || d.data_mm.len() != d.width as usize * d.height as usize
                {
                    return Err(format!(
                        "frame {k}: depth {}x{} ({} values) does not match the colour image",
                        d.width,
                        d.height,
                        d.data_mm.len()
                    ));
                }
            }
            (None, false) => {}
            (d, has) => {
                return Err(format!(
                    "frame {k}: depth present = {}, info().has_depth = {has}",
                    d.is_some()
                ));
            }
        }
        last = Some((f.timestamp, f.sequence));
    }
    Ok(())
}
