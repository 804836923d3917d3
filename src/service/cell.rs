//! The cell as the service drives it: the robot, the camera and, when simulated, the
//! world, behind the one motion lock. Every robot and camera call of the service goes
//! through [`Cell`] (on the blocking pool), so the rules of the arm live here: who may
//! move it ([`Arm`]), how long to settle after a move, how often to retry a grab. The
//! frame helpers shared by sessions and validation moves are here too.

use super::ServiceError;
use super::tasks::{blocking, lock};
use crate::hardware::sim::SimCell;
use crate::hardware::{
    Camera, CameraInfo, Frame, JointState, MotionLimits, MoveReport, PixelFormat, Robot,
    RobotError, RobotStatus,
};
use crate::store::{Detection, SessionId};
use crate::target::BoardSpec;
use crate::vision::{BoardSize, DetectOptions, detect_chessboard_dynamic};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The hardware a service drives, opened by the caller of
/// [`Service::new`](super::Service::new).
#[derive(Clone)]
pub struct CellParts {
    /// The arm.
    pub robot: Arc<dyn Robot>,
    /// The wrist camera.
    pub camera: Arc<dyn Camera>,
    /// The simulated world behind robot and camera, if simulated (its fixed boards,
    /// table height and ground truth are used).
    pub sim: Option<SimCell>,
}

/// The robot, camera and world of the service, and the arm's lock.
pub(super) struct Cell {
    robot: Arc<dyn Robot>,
    camera: Arc<dyn Camera>,
    sim: Option<SimCell>,
    robot_name: String,
    motion_limits: MotionLimits,
    settle: Duration,
    /// Held by whoever moves the arm ([`Arm`]).
    motion: Arc<tokio::sync::Mutex<()>>,
    /// The session holding [`Cell::motion`], if a session holds it.
    owner: Arc<Mutex<Option<SessionId>>>,
}

/// Ownership of the arm: a guard of the motion lock. Released when dropped; a
/// session's also clears the owner first.
pub(super) struct Arm {
    _guard: tokio::sync::OwnedMutexGuard<()>,
    owner: Option<Arc<Mutex<Option<SessionId>>>>,
}

impl Drop for Arm {
    fn drop(&mut self) {
        if let Some(owner) = &self.owner {
            *lock(owner) = None;
        }
    }
}

impl Cell {
    /// The cell of `parts`; moves use `motion_limits` and wait `settle` after each.
    pub(super) fn new(parts: CellParts, motion_limits: MotionLimits, settle: Duration) -> Self {
        Cell {
            robot_name: parts.robot.model().to_string(),
            robot: parts.robot,
            camera: parts.camera,
            sim: parts.sim,
            motion_limits,
            settle,
            motion: Arc::new(tokio::sync::Mutex::new(())),
            owner: Arc::new(Mutex::new(None)),
        }
    }

    /// Robot identity (model name) that calibrations are stored under.
    pub(super) fn robot_name(&self) -> &str {
        &self.robot_name
    }

    /// The simulated world, if the cell is simulated.
    pub(super) fn sim(&self) -> Option<&SimCell> {
        self.sim.as_ref()
    }

    /// What the camera delivers.
    pub(super) fn camera_info(&self) -> CameraInfo {
        self.camera.info()
    }

    /// Height of the table the arm stands on, m (0 on a real cell).
    pub(super) fn table_z(&self) -> f64 {
        self.sim.as_ref().map_or(0.0, |c| c.world().table_z)
    }

    /// The session holding the arm, if one does.
    pub(super) fn owner(&self) -> Option<SessionId> {
        *lock(&self.owner)
    }

    /// Whether someone holds the arm now (tried, not taken).
    pub(super) fn busy(&self) -> bool {
        self.motion.clone().try_lock_owned().is_err()
    }

    /// Ownership of the arm for a one-off motion (no session), or a conflict.
    pub(super) fn take_arm_for(&self, what: &str) -> Result<Arm, ServiceError> {
        let guard = self
            .motion
            .clone()
            .try_lock_owned()
            .map_err(|_| ServiceError::Conflict {
                what: what.to_string(),
                reason: match self.owner() {
                    Some(o) => {
                        format!("session {o} holds the arm; pause and wait, or abort it first")
                    }
                    None => "the arm is busy; retry in a moment".into(),
                },
            })?;
        Ok(Arm {
            _guard: guard,
            owner: None,
        })
    }

    /// Takes the arm for session `id` (the one motion owner) until the [`Arm`] drops.
    pub(super) fn take_arm_for_session(&self, id: SessionId) -> Result<Arm, ServiceError> {
        let guard = self
            .motion
            .clone()
            .try_lock_owned()
            .map_err(|_| ServiceError::Conflict {
                what: format!("running session {id}"),
                reason: match self.owner() {
                    Some(o) => {
                        format!(
                            "session {o} holds the arm; wait for it to finish or abort it first"
                        )
                    }
                    None => "the arm is busy; retry in a moment".into(),
                },
            })?;
        *lock(&self.owner) = Some(id);
        Ok(Arm {
            _guard: guard,
            owner: Some(self.owner.clone()),
        })
    }

    /// Moves to `q` with the configured limits; the outer `Err` only when the blocking
    /// task itself failed.
    pub(super) async fn move_joints(
        &self,
        q: Vec<f64>,
    ) -> Result<Result<MoveReport, RobotError>, ServiceError> {
        let robot = self.robot.clone();
        let limits = self.motion_limits.clone();
        blocking(move || robot.move_joints(&q, &limits)).await
    }

    /// Waits the configured settle time (vibration of a real arm after a move).
    pub(super) async fn settle(&self) {
        tokio::time::sleep(self.settle).await;
    }

    /// The joint state.
    pub(super) async fn joint_state(&self) -> Result<Result<JointState, RobotError>, ServiceError> {
        let robot = self.robot.clone();
        blocking(move || robot.joint_state()).await
    }

    /// Joint state and flange pose, read one after the other (the arm at rest).
    pub(super) async fn joints_and_flange(
        &self,
    ) -> Result<
        (
            Result<JointState, RobotError>,
            Result<[[f64; 4]; 4], RobotError>,
        ),
        ServiceError,
    > {
        let robot = self.robot.clone();
        blocking(move || (robot.joint_state(), robot.flange_pose())).await
    }

    /// Controller status (as text on failure) and the joints, if readable.
    pub(super) async fn status(
        &self,
    ) -> Result<(Result<RobotStatus, String>, Option<Vec<f64>>), ServiceError> {
        let robot = self.robot.clone();
        blocking(move || {
            (
                robot.status().map_err(|e| e.to_string()),
                robot.joint_state().ok().map(|j| j.positions),
            )
        })
        .await
    }

    /// Stops any motion of the arm.
    pub(super) async fn stop(&self) -> Result<Result<(), RobotError>, ServiceError> {
        let robot = self.robot.clone();
        blocking(move || robot.stop()).await
    }

    /// Grabs a frame, once more if the first grab fails (a corrupt or late frame);
    /// `Ok(Err(reason))` when both failed.
    pub(super) async fn grab_retrying(&self) -> Result<Result<Frame, String>, ServiceError> {
        let mut first_error: Option<String> = None;
        for _ in 0..2 {
            let camera = self.camera.clone();
            match blocking(move || camera.grab()).await? {
                Ok(f) => return Ok(Ok(f)),
                Err(e) => match &first_error {
                    Some(first) => {
                        return Ok(Err(format!("grab failed twice: {first}; then {e}")));
                    }
                    None => first_error = Some(e.to_string()),
                },
            }
        }
        Ok(Err("no frame".into()))
    }
}

/// Whether a move failed because of its target (out of limits, refused by the
/// controller): the pose is skipped. Any other robot error is a fault of the cell.
pub(super) fn refuses_target(e: &RobotError) -> bool {
    matches!(
        e,
        RobotError::LimitViolation { .. }
            | RobotError::InvalidRequest { .. }
            | RobotError::Rejected { .. }
    )
}

/// PNG bytes of a frame and the board detection on it (`Err`: unusable frame): the
/// per-capture work of a session besides motion and the store (benchmarked in
/// `benches/capture.rs`).
pub fn encode_and_detect(frame: Frame, board: BoardSpec) -> Result<(Vec<u8>, Detection), String> {
    let sequence = frame.sequence;
    let img = frame_to_image(frame)?;
    let mut png = std::io::Cursor::new(Vec::new());
    img.write_to(&mut png, image::ImageFormat::Png)
        .map_err(|e| format!("encoding frame {sequence} as PNG: {e}"))?;
    let size = BoardSize {
        cols: board.cols,
        rows: board.rows,
    };
    let detection = match detect_chessboard_dynamic(&img, size, &DetectOptions::default()) {
        Ok(d) => Detection {
            found: d.found,
            corners: d.found.then_some(d.corners),
        },
        Err(_) => Detection {
            found: false,
            corners: None,
        },
    };
    Ok((png.into_inner(), detection))
}

/// Decodes a camera frame (grey, RGB or MJPEG) into an image; `Err` says why not.
pub(super) fn frame_to_image(frame: Frame) -> Result<image::DynamicImage, String> {
    let (w, h) = (frame.width, frame.height);
    match frame.format {
        PixelFormat::Gray8 => {
            image::GrayImage::from_raw(w, h, frame.data).map(image::DynamicImage::ImageLuma8)
        }
        PixelFormat::Rgb8 => {
            image::RgbImage::from_raw(w, h, frame.data).map(image::DynamicImage::ImageRgb8)
        }
        // Bounded by the announced size before decoding (a corrupt header can announce
        // 65535x65535 pixels in a frame of a few kilobytes); any other size is wrong too.
        PixelFormat::Mjpeg => crate::vision::decode_image(&frame.data, w as u64 * h as u64)
            .ok()
            .filter(|img| (img.width(), img.height()) == (w, h)),
        PixelFormat::Yuyv => return Err("YUYV frames are not supported by the runner yet".into()),
    }
    .ok_or_else(|| format!("frame {} has the wrong size for {w}x{h}", frame.sequence))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mjpeg_frame(announced: (u32, u32), header: (u16, u16)) -> Frame {
        let img = image::GrayImage::from_pixel(16, 16, image::Luma([100]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
        let mut data = out.into_inner();
        let sof = data.windows(2).position(|m| m == [0xFF, 0xC0]).unwrap();
        data[sof + 5..sof + 7].copy_from_slice(&header.1.to_be_bytes());
        data[sof + 7..sof + 9].copy_from_slice(&header.0.to_be_bytes());
        Frame {
            width: announced.0,
            height: announced.1,
            format: PixelFormat::Mjpeg,
            data,
            timestamp: std::time::SystemTime::UNIX_EPOCH,
            sequence: 3,
            depth: None,
        }
    }

    /// Found with the `detect_image` fuzz target's reproducer: an MJPEG frame whose
    /// corrupt header announces 20000x20000 pixels was decoded in full before any check.
    #[test]
    fn mjpeg_frames_are_bounded_by_the_announced_size() {
        let img = frame_to_image(mjpeg_frame((16, 16), (16, 16))).unwrap();
        assert_eq!((img.width(), img.height()), (16, 16));
        let t0 = std::time::Instant::now();
        let err = frame_to_image(mjpeg_frame((640, 480), (20000, 20000))).unwrap_err();
        assert!(err.contains("wrong size for 640x480"), "{err}");
        assert!(t0.elapsed() < std::time::Duration::from_secs(1));
        assert!(frame_to_image(mjpeg_frame((32, 16), (16, 16))).is_err());
    }
}
