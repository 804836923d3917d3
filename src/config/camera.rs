//! `[camera]`: which camera, and the V4L2 mode, exposure and timeout.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::ConfigError;
use crate::hardware::open::CameraSpec;
use crate::hardware::v4l2::{DeviceSelector, Exposure, ModeRequest, V4l2Options};

/// Which camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraKind {
    /// The simulated wrist camera (needs `robot.kind = "sim"`).
    #[default]
    Sim,
    /// Replay a directory of images (`path`).
    Replay,
    /// A V4L2 device (`path`: a device node such as `/dev/video4`, or `"auto"` for the
    /// colour node of a RealSense D435).
    V4l2,
}

/// `camera.format`: the pixel format on the wire of a V4L2 camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraFormat {
    /// Packed YUV 4:2:2 (uncompressed).
    Yuyv,
    /// Motion-JPEG.
    Mjpg,
}

/// `camera.path` value that finds a RealSense D435's colour node through sysfs.
pub const CAMERA_PATH_AUTO: &str = "auto";

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// `kind`: `"sim"`, `"replay"` or `"v4l2"`.
    pub kind: CameraKind,
    /// `path`: image directory (replay), or device node (v4l2) or `"auto"` (v4l2: the
    /// colour node of a RealSense D435, found through sysfs).
    pub path: Option<PathBuf>,
    /// `serial`: with `path = "auto"`, the USB serial number of the RealSense to use.
    pub serial: Option<String>,
    /// `format` (v4l2): `"yuyv"` or `"mjpg"`; unset: YUYV where the size has it.
    pub format: Option<CameraFormat>,
    /// `width` (v4l2), px; set with `height`; unset: the largest size offered.
    pub width: Option<u32>,
    /// `height` (v4l2), px.
    pub height: Option<u32>,
    /// `fps` (v4l2), frames a second; unset: the highest offered at that size.
    pub fps: Option<f64>,
    /// `exposure_us` (v4l2): manual exposure time, microseconds (the device's
    /// resolution is 100 µs); unset: automatic exposure.
    pub exposure_us: Option<u32>,
    /// `timeout_s` (v4l2): longest wait for a fresh frame, seconds.
    pub timeout_s: f64,
}

impl Default for CameraSection {
    fn default() -> Self {
        CameraSection {
            kind: CameraKind::Sim,
            path: None,
            serial: None,
            format: None,
            width: None,
            height: None,
            fps: None,
            exposure_us: None,
            timeout_s: 2.0,
        }
    }
}

impl CameraSection {
    /// Whether `path` is `"auto"` (find a RealSense D435).
    pub fn path_is_auto(&self) -> bool {
        self.path
            .as_deref()
            .is_some_and(|p| p == Path::new(CAMERA_PATH_AUTO))
    }

    /// The V4L2 camera options of this section (`path`, mode, exposure, timeout).
    pub fn v4l2_options(&self) -> V4l2Options {
        use crate::hardware::PixelFormat;
        let device = if self.path_is_auto() {
            DeviceSelector::RealSense {
                serial: self.serial.clone(),
            }
        } else {
            DeviceSelector::Path(self.path.clone().unwrap_or_default())
        };
        let mut o = V4l2Options::new(device);
        o.mode = ModeRequest {
            format: self.format.map(|f| match f {
                CameraFormat::Yuyv => PixelFormat::Yuyv,
                CameraFormat::Mjpg => PixelFormat::Mjpeg,
            }),
            size: self.width.zip(self.height),
            fps: self.fps,
        };
        o.exposure = match self.exposure_us {
            Some(us) => Exposure::Manual { us },
            None => Exposure::Auto,
        };
        o.timeout = std::time::Duration::from_secs_f64(self.timeout_s);
        o
    }

    /// The camera this section describes, in the hardware layer's terms.
    pub fn spec(&self) -> CameraSpec {
        match self.kind {
            CameraKind::Sim => CameraSpec::Sim,
            CameraKind::Replay => CameraSpec::Replay(self.path.clone().unwrap_or_default()),
            CameraKind::V4l2 => CameraSpec::V4l2(self.v4l2_options()),
        }
    }

    /// Check every key of `[camera]` and their combinations; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        match self.kind {
            CameraKind::Replay | CameraKind::V4l2 if self.path.is_none() => {
                return invalid(
                    "camera.path",
                    &self.path,
                    "is required for this camera kind: an image directory (replay), or a device node such as \"/dev/video4\" or \"auto\" for a RealSense D435 (v4l2)",
                );
            }
            _ => {}
        }
        if self.kind != CameraKind::V4l2 {
            for (key, set) in [
                ("camera.serial", self.serial.is_some()),
                ("camera.format", self.format.is_some()),
                ("camera.width", self.width.is_some()),
                ("camera.height", self.height.is_some()),
                ("camera.fps", self.fps.is_some()),
                ("camera.exposure_us", self.exposure_us.is_some()),
            ] {
                if set {
                    return invalid(
                        key,
                        &self.kind,
                        "applies only to camera.kind = \"v4l2\"; remove it",
                    );
                }
            }
        }
        if self.serial.is_some() && !self.path_is_auto() {
            return invalid(
                "camera.serial",
                &self.serial,
                "selects a RealSense with camera.path = \"auto\"; set that path or remove serial",
            );
        }
        if self.width.is_some() != self.height.is_some() {
            return invalid(
                "camera.width",
                &(self.width, self.height),
                "camera.width and camera.height go together: set both or neither",
            );
        }
        for (key, v) in [("camera.width", self.width), ("camera.height", self.height)] {
            if let Some(v) = v
                && !(1..=16384).contains(&v)
            {
                return invalid(key, &v, "must be in 1..=16384 px, e.g. 1920");
            }
        }
        if let Some(fps) = self.fps
            && !(fps.is_finite() && fps > 0.0 && fps <= 1000.0)
        {
            return invalid(
                "camera.fps",
                &fps,
                "must be in (0, 1000] frames a second, e.g. 30",
            );
        }
        if let Some(us) = self.exposure_us
            && !(1..=10_000_000).contains(&us)
        {
            return invalid(
                "camera.exposure_us",
                &us,
                "must be in 1..=10000000 µs, e.g. 10000 (10 ms); remove it for automatic exposure",
            );
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 600.0) {
            return invalid(
                "camera.timeout_s",
                &self.timeout_s,
                "must be in (0, 600] s, e.g. 2.0",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArmcalConfig;

    fn parse(text: &str) -> Result<ArmcalConfig, ConfigError> {
        ArmcalConfig::from_toml_str(text, "test.toml")
    }

    #[test]
    fn v4l2_section_keys_are_checked_and_mapped() {
        let cfg = parse(
            "[camera]\nkind = \"v4l2\"\npath = \"auto\"\nserial = \"012345678901\"\nformat = \"mjpg\"\nwidth = 1280\nheight = 720\nfps = 15.0\nexposure_us = 8000\ntimeout_s = 0.5\n",
        )
        .unwrap();
        let o = cfg.camera.v4l2_options();
        assert_eq!(
            o.device,
            DeviceSelector::RealSense {
                serial: Some("012345678901".into())
            }
        );
        assert_eq!(
            o.mode,
            ModeRequest {
                format: Some(crate::hardware::PixelFormat::Mjpeg),
                size: Some((1280, 720)),
                fps: Some(15.0),
            }
        );
        assert_eq!(o.exposure, Exposure::Manual { us: 8000 });
        assert_eq!(o.timeout, std::time::Duration::from_millis(500));
        let plain = parse("[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\n").unwrap();
        let o = plain.camera.v4l2_options();
        assert_eq!(o.device, DeviceSelector::Path("/dev/video4".into()));
        assert_eq!(
            (o.mode, o.exposure),
            (ModeRequest::default(), Exposure::Auto)
        );
        for (text, key) in [
            ("[camera]\nkind = \"v4l2\"\n", "camera.path"),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nwidth = 640\n",
                "camera.width",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nwidth = 0\nheight = 480\n",
                "camera.width",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nfps = 0.0\n",
                "camera.fps",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nexposure_us = 0\n",
                "camera.exposure_us",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\ntimeout_s = 0.0\n",
                "camera.timeout_s",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nserial = \"1\"\n",
                "camera.serial",
            ),
            (
                "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\nformat = \"rgb\"\n",
                "camera.format",
            ),
            (
                "[camera]\nkind = \"replay\"\npath = \"x\"\nfps = 30.0\n",
                "camera.fps",
            ),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
