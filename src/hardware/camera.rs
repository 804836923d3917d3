//! Camera abstraction: the blocking [`Camera`] trait, frame types and errors.

use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

/// A camera the calibration daemon grabs frames from.
pub trait Camera: Send + Sync {
    /// Width, height and pixel format of the frames [`Camera::grab`] returns.
    fn info(&self) -> CameraInfo;
    /// A fresh frame exposed AFTER this call started (never a stale, buffered one).
    fn grab(&self) -> Result<Frame, CameraError>;
}

/// Pixel layout of [`Frame::data`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum PixelFormat {
    /// 8-bit grey, one byte a pixel.
    Gray8,
    /// 8-bit RGB, three bytes a pixel, row-major, no padding.
    Rgb8,
    /// Packed YUV 4:2:2 (Y0 U Y1 V), two bytes a pixel.
    Yuyv,
    /// Motion-JPEG: every frame is one JPEG image.
    Mjpeg,
}

impl PixelFormat {
    /// Bytes a pixel for the uncompressed formats (None for MJPG).
    pub fn bytes_per_pixel(self) -> Option<usize> {
        match self {
            PixelFormat::Gray8 => Some(1),
            PixelFormat::Rgb8 => Some(3),
            PixelFormat::Yuyv => Some(2),
            PixelFormat::Mjpeg => None,
        }
    }
}

/// What a camera delivers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CameraInfo {
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    /// Whether frames carry a depth image.
    pub has_depth: bool,
}

/// Depth image aligned with the colour frame, millimetres (0 = no measurement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data_mm: Vec<u16>,
}

/// One frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    /// Pixel bytes in `format`.
    pub data: Vec<u8>,
    /// When the frame was taken (wall clock).
    pub timestamp: SystemTime,
    /// Increments by one with every frame a camera hands out.
    pub sequence: u64,
    /// Optional depth image (u16, mm).
    pub depth: Option<DepthImage>,
}

impl Frame {
    /// Seconds since the Unix epoch of [`Frame::timestamp`].
    pub fn unix_seconds(&self) -> f64 {
        self.timestamp
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or(Duration::ZERO)
            .as_secs_f64()
    }
}

/// Errors of cameras. Messages say what is wrong and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error(
        "camera disconnected or not found ({what}); check the cable / device path and reopen the camera"
    )]
    Disconnected { what: String },
    #[error("timed out after {after:?} waiting for a frame; check the camera is streaming")]
    Timeout { after: Duration },
    #[error("bad frame: {reason}")]
    BadFrame { reason: String },
    #[error("no more frames: {what}")]
    Exhausted { what: String },
    #[error("camera I/O error: {what}")]
    Io { what: String },
    /// The device cannot do what was asked (a mode, a control) or is not a camera;
    /// `what` says what it offers and what to change.
    #[error("{what}")]
    Unsupported { what: String },
}
