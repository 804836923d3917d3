//! Scripted robot and camera for tests, in the manner of embedded-hal-mock: a test
//! lists the calls it expects, in order, each with the reply to give; the code under
//! test runs against the mocks; [`MockRobot::done`] and [`MockCamera::done`] then
//! assert that every expected call happened.
//!
//! A call that does not match the next expectation (another method, another move
//! target, or none left) is recorded and panics with what was expected and what came.
//! The panic may land on a worker thread (the service calls hardware through
//! `spawn_blocking`) and be turned into an error there, so `done()` reports recorded
//! mismatches again, on the test's thread.
//!
//! [`Robot::model`] and [`Camera::info`] are not scripted: they answer what the mock
//! was built with, however often they are asked.
//!
//! ```
//! use armcal::hardware::mock::{MockCamera, MockRobot, grey_frame};
//! use armcal::hardware::{CameraError, MotionLimits, Robot, Camera, RobotError};
//!
//! let robot = MockRobot::new("panda");
//! robot.expect_move_joints(&[0.0; 7], Ok(()));
//! robot.expect_any_move(Err(RobotError::ProtectiveStop { detail: "bumped".into() }));
//! robot.expect_stop(Ok(()));
//! let camera = MockCamera::new(64, 48);
//! camera.expect_grab(Err(CameraError::Timeout { after: std::time::Duration::from_millis(5) }));
//! camera.expect_grab(Ok(grey_frame(64, 48, 128)));
//!
//! let limits = MotionLimits::default();
//! assert!(robot.move_joints(&[0.0; 7], &limits).is_ok());
//! assert!(robot.move_joints(&[0.1; 7], &limits).is_err());
//! robot.stop().unwrap();
//! assert!(camera.grab().is_err());
//! assert_eq!(camera.grab().unwrap().width, 64);
//! robot.done();
//! camera.done();
//! ```

use super::camera::{Camera, CameraError, CameraInfo, Frame, PixelFormat};
use super::robot::{JointState, MotionLimits, MoveReport, Robot, RobotError, RobotStatus};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime};

/// How close a commanded joint target must be to an expected one, rad. The code under
/// test passes planned targets through unchanged; this only absorbs a test's rounding.
pub const TARGET_TOLERANCE: f64 = 1e-9;

/// What a mock knows about the calls so far.
struct Script<E> {
    expected: VecDeque<E>,
    /// Every call made, in order (for failure messages).
    calls: Vec<String>,
    /// Calls that did not match, in order.
    failures: Vec<String>,
}

impl<E> Default for Script<E> {
    fn default() -> Self {
        Script {
            expected: VecDeque::new(),
            calls: Vec::new(),
            failures: Vec::new(),
        }
    }
}

/// Locks a mock's script, ignoring poisoning (a mismatch panics after releasing it,
/// but a panicking test thread may hold it).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl<E> Script<E> {
    /// Records a mismatch; returns the text to panic with (once the lock is released).
    fn mismatch(&mut self, device: &str, text: String) -> String {
        let message = format!("{device} mock: {text}");
        self.failures.push(message.clone());
        message
    }

    /// Panics unless every expectation was used and no call mismatched; `describe`
    /// names a left-over expectation.
    fn check_done(&self, device: &str, describe: impl Fn(&E) -> String) {
        if !self.failures.is_empty() {
            panic!(
                "{device} mock: {} unexpected call(s): {}; calls made: [{}]",
                self.failures.len(),
                self.failures.join("; "),
                self.calls.join(", ")
            );
        }
        if !self.expected.is_empty() {
            panic!(
                "{device} mock: {} expected call(s) did not happen: [{}]; calls made: [{}]",
                self.expected.len(),
                self.expected
                    .iter()
                    .map(describe)
                    .collect::<Vec<_>>()
                    .join(", "),
                self.calls.join(", ")
            );
        }
    }
}

/// One expected call of a [`MockRobot`], with its reply.
#[derive(Debug)]
enum RobotCall {
    /// `move_joints` to this target (None: any), then the reply; `Ok` reports the
    /// target as reached.
    Move(Option<Vec<f64>>, Result<(), RobotError>),
    /// `joint_state` with this reply.
    JointState(Result<JointState, RobotError>),
    /// `joint_state` answering the last target moved to successfully.
    JointStateAtTarget,
    /// `flange_pose` with this reply.
    FlangePose(Result<[[f64; 4]; 4], RobotError>),
    /// `stop` with this reply.
    Stop(Result<(), RobotError>),
    /// `status` with this reply.
    Status(Result<RobotStatus, RobotError>),
}

impl RobotCall {
    fn method(&self) -> &'static str {
        match self {
            RobotCall::Move(..) => "move_joints",
            RobotCall::JointState(_) | RobotCall::JointStateAtTarget => "joint_state",
            RobotCall::FlangePose(_) => "flange_pose",
            RobotCall::Stop(_) => "stop",
            RobotCall::Status(_) => "status",
        }
    }
}

#[derive(Default)]
struct RobotScript {
    script: Script<RobotCall>,
    /// Targets of every `move_joints` call, in order, matched or not.
    moves: Vec<Vec<f64>>,
    /// The last target a move reached (what [`RobotCall::JointStateAtTarget`] answers).
    at: Option<Vec<f64>>,
}

/// A scripted [`Robot`]. Clones share one script, so a test keeps a clone to add
/// expectations and call [`MockRobot::done`] while the code under test holds another.
#[derive(Clone)]
pub struct MockRobot {
    model: String,
    state: Arc<Mutex<RobotScript>>,
}

impl MockRobot {
    /// A robot of model `model` (a `config/robots/` name, e.g. `"panda"`) with no
    /// expectations yet.
    pub fn new(model: &str) -> Self {
        MockRobot {
            model: model.to_string(),
            state: Arc::new(Mutex::new(RobotScript::default())),
        }
    }

    fn push(&self, call: RobotCall) {
        lock(&self.state).script.expected.push_back(call);
    }

    /// Expects `move_joints(target)` (within [`TARGET_TOLERANCE`] per joint); replies
    /// with `reply` (`Ok`: the arm reached the target).
    pub fn expect_move_joints(&self, target: &[f64], reply: Result<(), RobotError>) {
        self.push(RobotCall::Move(Some(target.to_vec()), reply));
    }

    /// Expects `move_joints` to any target (a planned pose the test does not compute);
    /// [`MockRobot::moves`] tells the targets afterwards.
    pub fn expect_any_move(&self, reply: Result<(), RobotError>) {
        self.push(RobotCall::Move(None, reply));
    }

    /// Expects `joint_state()`; replies with `reply`.
    pub fn expect_joint_state(&self, reply: Result<JointState, RobotError>) {
        self.push(RobotCall::JointState(reply));
    }

    /// Expects `joint_state()`; replies with the target of the last successful move
    /// (zero velocities), or an error if no move succeeded yet.
    pub fn expect_joint_state_at_target(&self) {
        self.push(RobotCall::JointStateAtTarget);
    }

    /// Expects `flange_pose()`; replies with `reply`.
    pub fn expect_flange_pose(&self, reply: Result<[[f64; 4]; 4], RobotError>) {
        self.push(RobotCall::FlangePose(reply));
    }

    /// Expects `stop()`; replies with `reply`.
    pub fn expect_stop(&self, reply: Result<(), RobotError>) {
        self.push(RobotCall::Stop(reply));
    }

    /// Expects `status()`; replies with `reply`.
    pub fn expect_status(&self, reply: Result<RobotStatus, RobotError>) {
        self.push(RobotCall::Status(reply));
    }

    /// Targets of every `move_joints` call so far, in order.
    pub fn moves(&self) -> Vec<Vec<f64>> {
        lock(&self.state).moves.clone()
    }

    /// Every call so far, in order, as `method(args)` text.
    pub fn calls(&self) -> Vec<String> {
        lock(&self.state).script.calls.clone()
    }

    /// How many expectations are still to come.
    pub fn pending(&self) -> usize {
        lock(&self.state).script.expected.len()
    }

    /// Panics unless every expected call happened and none was unexpected.
    pub fn done(&self) {
        lock(&self.state)
            .script
            .check_done("robot", |c| format!("{}(..)", c.method()));
    }

    /// Takes the next expectation for `method` or panics with the mismatch (the
    /// expectation stays for the next call).
    fn next(&self, method: &str, args: String) -> (MutexGuard<'_, RobotScript>, RobotCall) {
        let mut st = lock(&self.state);
        st.script.calls.push(format!("{method}({args})"));
        let text = match st.script.expected.front() {
            Some(c) if c.method() == method => {
                let call = st.script.expected.pop_front().expect("checked");
                return (st, call);
            }
            Some(c) => format!("expected {}(..), got {method}({args})", c.method()),
            None => format!("no more calls expected, got {method}({args})"),
        };
        let message = st.script.mismatch("robot", text);
        drop(st);
        panic!("{message}");
    }
}

impl Robot for MockRobot {
    fn model(&self) -> &str {
        &self.model
    }

    fn joint_state(&self) -> Result<JointState, RobotError> {
        let (st, call) = self.next("joint_state", String::new());
        match call {
            RobotCall::JointState(reply) => reply,
            RobotCall::JointStateAtTarget => match &st.at {
                Some(q) => Ok(JointState {
                    positions: q.clone(),
                    velocities: vec![0.0; q.len()],
                    timestamp: st.moves.len() as f64,
                }),
                None => Err(RobotError::Protocol {
                    what: "mock: joint state at the target asked before any move reached one"
                        .into(),
                }),
            },
            _ => unreachable!("matched by method"),
        }
    }

    fn flange_pose(&self) -> Result<[[f64; 4]; 4], RobotError> {
        match self.next("flange_pose", String::new()).1 {
            RobotCall::FlangePose(reply) => reply,
            _ => unreachable!("matched by method"),
        }
    }

    fn move_joints(
        &self,
        target: &[f64],
        _limits: &MotionLimits,
    ) -> Result<MoveReport, RobotError> {
        let (mut st, call) = self.next("move_joints", format!("{target:?}"));
        st.moves.push(target.to_vec());
        let RobotCall::Move(expected, reply) = call else {
            unreachable!("matched by method")
        };
        if let Some(q) = &expected {
            let close = q.len() == target.len()
                && q.iter()
                    .zip(target)
                    .all(|(a, b)| (a - b).abs() <= TARGET_TOLERANCE);
            if !close {
                let text = format!("move_joints expected to {q:?}, got {target:?}");
                let message = st.script.mismatch("robot", text);
                drop(st);
                panic!("{message}");
            }
        }
        reply?;
        st.at = Some(target.to_vec());
        Ok(MoveReport {
            final_positions: target.to_vec(),
            max_joint_error: 0.0,
            elapsed: Duration::ZERO,
            controller_timestamp: st.moves.len() as f64,
        })
    }

    fn stop(&self) -> Result<(), RobotError> {
        match self.next("stop", String::new()).1 {
            RobotCall::Stop(reply) => reply,
            _ => unreachable!("matched by method"),
        }
    }

    fn status(&self) -> Result<RobotStatus, RobotError> {
        match self.next("status", String::new()).1 {
            RobotCall::Status(reply) => reply,
            _ => unreachable!("matched by method"),
        }
    }
}

/// A scripted [`Camera`]: every `grab` takes the next expected reply. Clones share one
/// script.
#[derive(Clone)]
pub struct MockCamera {
    info: CameraInfo,
    script: Arc<Mutex<Script<Result<Frame, CameraError>>>>,
}

impl MockCamera {
    /// A grey-frame camera of `width` x `height` px with no expectations yet.
    pub fn new(width: u32, height: u32) -> Self {
        Self::with_info(CameraInfo {
            width,
            height,
            format: PixelFormat::Gray8,
            has_depth: false,
        })
    }

    /// A camera announcing `info`.
    pub fn with_info(info: CameraInfo) -> Self {
        MockCamera {
            info,
            script: Arc::new(Mutex::new(Script::default())),
        }
    }

    /// Expects `grab()`; replies with `reply`.
    pub fn expect_grab(&self, reply: Result<Frame, CameraError>) {
        lock(&self.script).expected.push_back(reply);
    }

    /// How many grabs are still expected.
    pub fn pending(&self) -> usize {
        lock(&self.script).expected.len()
    }

    /// Panics unless every expected grab happened and none was unexpected.
    pub fn done(&self) {
        lock(&self.script).check_done("camera", |reply| match reply {
            Ok(f) => format!("grab() -> {}x{} frame", f.width, f.height),
            Err(e) => format!("grab() -> {e}"),
        });
    }
}

impl Camera for MockCamera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    fn grab(&self) -> Result<Frame, CameraError> {
        let mut s = lock(&self.script);
        s.calls.push("grab()".into());
        if let Some(reply) = s.expected.pop_front() {
            return reply;
        }
        let message = s.mismatch("camera", "no more grabs expected, got grab()".into());
        drop(s);
        panic!("{message}");
    }
}

/// A uniform 8-bit grey frame (no board in it), taken now.
pub fn grey_frame(width: u32, height: u32, value: u8) -> Frame {
    Frame {
        width,
        height,
        format: PixelFormat::Gray8,
        data: vec![value; width as usize * height as usize],
        timestamp: SystemTime::now(),
        sequence: 0,
        depth: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop_error() -> RobotError {
        RobotError::ProtectiveStop {
            detail: "test".into(),
        }
    }

    #[test]
    fn replies_in_order_and_done_passes() {
        let robot = MockRobot::new("panda");
        robot.expect_any_move(Ok(()));
        robot.expect_joint_state_at_target();
        robot.expect_move_joints(&[1.0, 2.0], Err(stop_error()));
        robot.expect_stop(Ok(()));
        let limits = MotionLimits::default();
        let r = robot.move_joints(&[0.5, 0.25], &limits).unwrap();
        assert_eq!(r.final_positions, [0.5, 0.25]);
        assert_eq!(robot.joint_state().unwrap().positions, [0.5, 0.25]);
        assert_eq!(robot.move_joints(&[1.0, 2.0], &limits), Err(stop_error()));
        robot.stop().unwrap();
        assert_eq!(robot.moves(), [vec![0.5, 0.25], vec![1.0, 2.0]]);
        robot.done();
    }

    #[test]
    fn done_fails_on_a_missing_call() {
        let camera = MockCamera::new(4, 4);
        camera.expect_grab(Ok(grey_frame(4, 4, 0)));
        camera.expect_grab(Ok(grey_frame(4, 4, 0)));
        camera.grab().unwrap();
        let e = std::panic::catch_unwind(|| camera.done()).unwrap_err();
        let text = e.downcast_ref::<String>().unwrap();
        assert!(text.contains("1 expected call(s) did not happen"), "{text}");
    }

    #[test]
    fn an_unexpected_call_panics_and_done_reports_it_again() {
        let robot = MockRobot::new("panda");
        robot.expect_move_joints(&[1.0], Ok(()));
        let r = robot.clone();
        let e = std::thread::spawn(move || r.stop()).join().unwrap_err();
        let text = e.downcast_ref::<String>().unwrap();
        assert!(
            text.contains("expected move_joints(..), got stop()"),
            "{text}"
        );
        // The expectation is still there and the mismatch is remembered.
        robot.move_joints(&[1.0], &MotionLimits::default()).unwrap();
        let e = std::panic::catch_unwind(|| robot.done()).unwrap_err();
        let text = e.downcast_ref::<String>().unwrap();
        assert!(text.contains("1 unexpected call(s)"), "{text}");

        let wrong = MockRobot::new("panda");
        wrong.expect_move_joints(&[1.0], Ok(()));
        let w = wrong.clone();
        let e = std::thread::spawn(move || w.move_joints(&[1.1], &MotionLimits::default()))
            .join()
            .unwrap_err();
        let text = e.downcast_ref::<String>().unwrap();
        assert!(text.contains("expected to [1.0], got [1.1]"), "{text}");
        assert!(std::panic::catch_unwind(|| wrong.done()).is_err());

        let camera = MockCamera::new(4, 4);
        let c = camera.clone();
        assert!(std::thread::spawn(move || c.grab()).join().is_err());
        assert!(std::panic::catch_unwind(|| camera.done()).is_err());
    }
}
