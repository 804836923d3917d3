//! The ioctl layer of [`V4l2Camera`]: everything here talks to a device; every decision
//! is one of the pure functions of the parent module.

use std::io;
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};

use v4l::buffer::{Flags as BufferFlags, Type as BufferType};
use v4l::capability::Flags as CapFlags;
use v4l::control::{Control, Value};
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, FourCC, Fraction};

use super::{
    DeviceSelector, Exposure, FreshnessGate, Interval, Mode, ModeRequest, Offer, RateOffer,
    SizeOffer, StampClock, Steps, V4l2Options, Verdict, exposure_units, negotiate,
};
use crate::hardware::camera::{Camera, CameraError, CameraInfo, Frame, PixelFormat};
use crate::hardware::decode::{mjpg_to_rgb, yuyv_to_rgb};
use crate::hardware::realsense::find_d435_color;

/// `V4L2_CID_EXPOSURE_AUTO` (menu: 0 auto, 1 manual, 2 shutter priority, 3 aperture priority).
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
/// `V4L2_CID_EXPOSURE_ABSOLUTE`, 100 µs units.
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
const EXPOSURE_MANUAL: i64 = 1;
/// Automatic modes to try, in order: aperture priority (what UVC cameras offer), auto.
const EXPOSURE_AUTOMATIC: [i64; 2] = [3, 0];
/// Assumed frame interval when the driver reports none (for the freshness estimate).
const FALLBACK_INTERVAL: Duration = Duration::from_millis(33);

/// A V4L2 capture device streaming YUYV or MJPG, returning RGB8 frames.
///
/// Opened with [`V4l2Camera::open`], which negotiates the mode, sets exposure and
/// starts streaming (the first frame must arrive within the timeout). Frames are
/// dequeued from mmap buffers and decoded; see the parent module for how stale frames
/// are dropped. After a timeout or a stream error the stream is restarted on the next
/// [`Camera::grab`]; after the device went away every grab returns
/// [`CameraError::Disconnected`] until the camera is opened again.
pub struct V4l2Camera {
    path: PathBuf,
    card: String,
    mode: Mode,
    /// Bytes a row of YUYV (`bytesperline`).
    stride: u32,
    frame_interval: Duration,
    exposure: Option<Duration>,
    buffers: u32,
    timeout: Duration,
    state: Mutex<State>,
}

struct State {
    device: Device,
    stream: Option<Stream<'static>>,
    sequence: u64,
    gone: Option<String>,
}

/// Ends the stream so the next grab starts a new one. v4l's `Stream` stops itself when
/// dropped and panics when that fails with anything but ENODEV (an unplugged device),
/// so stop it here first: on such a failure the stream is leaked (its buffers and file
/// handle stay allocated, once per failure) instead of taking the daemon's camera
/// thread down, and the camera answers as gone until it is opened again.
fn discard_stream(state: &mut State) {
    let Some(mut stream) = state.stream.take() else {
        return;
    };
    match stream.stop() {
        Ok(()) => drop(stream),
        Err(e) if e.raw_os_error() == Some(rustix::io::Errno::NODEV.raw_os_error()) => drop(stream),
        Err(e) => {
            std::mem::forget(stream);
            if state.gone.is_none() {
                state.gone = Some(format!(
                    "stopping the stream failed ({e}); close and open the camera again"
                ));
            }
        }
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        let st = self.state.get_mut().unwrap_or_else(|p| p.into_inner());
        discard_stream(st);
    }
}

impl std::fmt::Debug for V4l2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Camera")
            .field("path", &self.path)
            .field("card", &self.card)
            .field("mode", &self.mode)
            .finish()
    }
}

/// `CLOCK_MONOTONIC` now, the clock V4L2 stamps buffers on.
fn monotonic_now() -> Duration {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    Duration::new(
        u64::try_from(ts.tv_sec).unwrap_or(0),
        u32::try_from(ts.tv_nsec).unwrap_or(0).min(999_999_999),
    )
}

fn is_gone(e: &io::Error) -> bool {
    let gone = [rustix::io::Errno::NODEV, rustix::io::Errno::NXIO];
    e.raw_os_error()
        .is_some_and(|code| gone.iter().any(|g| g.raw_os_error() == code))
}

fn gone(path: &Path, e: impl std::fmt::Display) -> CameraError {
    CameraError::Disconnected {
        what: format!(
            "{}: {e}; the camera was unplugged or reset: reconnect it and restart the daemon (or reopen the camera)",
            path.display()
        ),
    }
}

fn io_err(path: &Path, what: &str, e: io::Error) -> CameraError {
    if is_gone(&e) {
        return gone(path, format!("{what}: {e}"));
    }
    CameraError::Io {
        what: format!("{} {what}: {e}", path.display()),
    }
}

/// Resolve the device file; for a RealSense, through sysfs.
fn resolve(selector: &DeviceSelector) -> Result<PathBuf, CameraError> {
    match selector {
        DeviceSelector::Path(p) => Ok(p.clone()),
        DeviceSelector::RealSense { serial } => {
            find_d435_color(Path::new("/sys"), serial.as_deref()).map(|n| n.dev_path())
        }
    }
}

/// Checks that `path` is a character device before anything is opened: a missing file
/// and a regular file get errors that say what to set instead.
fn check_device_file(path: &Path) -> Result<(), CameraError> {
    let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => CameraError::Disconnected {
            what: format!(
                "no device file {}: check that the camera is plugged in and which node it has (`ls /dev/video*`, `v4l2-ctl --list-devices`), or set camera.path = \"auto\" to find a RealSense D435",
                path.display()
            ),
        },
        io::ErrorKind::PermissionDenied => permission_denied(path),
        _ => CameraError::Io {
            what: format!("{}: {e}", path.display()),
        },
    })?;
    if !meta.file_type().is_char_device() {
        return Err(not_v4l2(path, "it is not a character device"));
    }
    Ok(())
}

fn permission_denied(path: &Path) -> CameraError {
    CameraError::Disconnected {
        what: format!(
            "{}: permission denied; add the daemon's user to the `video` group (or run it with access to the device)",
            path.display()
        ),
    }
}

fn not_v4l2(path: &Path, why: impl std::fmt::Display) -> CameraError {
    CameraError::Unsupported {
        what: format!(
            "{} is not a V4L2 capture device ({why}); set camera.path to the camera's /dev/videoN capture node (`v4l2-ctl --list-devices` lists them) or to \"auto\" for a RealSense D435",
            path.display()
        ),
    }
}

/// What the device enumerates, for [`negotiate`]. Stepwise sizes get their intervals at
/// the requested size (or their largest).
fn enumerate(dev: &Device, req: &ModeRequest) -> io::Result<Vec<Offer>> {
    let fract = |f: Fraction| Interval {
        num: f.numerator,
        den: f.denominator,
    };
    let mut offers = Vec::new();
    for desc in dev.enum_formats()? {
        let fourcc = desc.fourcc;
        // Some drivers enumerate no sizes: nothing to negotiate for that format.
        let sizes = dev.enum_framesizes(fourcc).unwrap_or_default();
        for fs in sizes {
            let size = match fs.size {
                FrameSizeEnum::Discrete(d) => SizeOffer::Discrete {
                    width: d.width,
                    height: d.height,
                },
                FrameSizeEnum::Stepwise(s) => SizeOffer::Stepwise {
                    width: Steps {
                        min: s.min_width,
                        max: s.max_width,
                        step: s.step_width,
                    },
                    height: Steps {
                        min: s.min_height,
                        max: s.max_height,
                        step: s.step_height,
                    },
                },
            };
            let (w, h) = match req.size {
                Some((w, h)) if size.contains(w, h) => (w, h),
                _ => size.largest(),
            };
            let rates = dev
                .enum_frameintervals(fourcc, w, h)
                .unwrap_or_default()
                .into_iter()
                .map(|fi| match fi.interval {
                    FrameIntervalEnum::Discrete(f) => RateOffer::Discrete(fract(f)),
                    FrameIntervalEnum::Stepwise(s) => RateOffer::Stepwise {
                        min: fract(s.min),
                        max: fract(s.max),
                    },
                })
                .collect();
            offers.push(Offer {
                fourcc: fourcc.repr,
                size,
                rates,
            });
        }
    }
    Ok(offers)
}

fn set_exposure(dev: &Device, path: &Path, exposure: Exposure) -> Result<(), CameraError> {
    let set = |id: u32, v: i64| {
        dev.set_control(Control {
            id,
            value: Value::Integer(v),
        })
    };
    match exposure {
        Exposure::Auto => {
            // Devices without an exposure control keep whatever they do.
            for mode in EXPOSURE_AUTOMATIC {
                if set(CID_EXPOSURE_AUTO, mode).is_ok() {
                    break;
                }
            }
            Ok(())
        }
        Exposure::Manual { us } => {
            let units = exposure_units(us);
            let refuse = |what: String| CameraError::Unsupported {
                what: format!(
                    "{}: {what}; remove camera.exposure_us for automatic exposure",
                    path.display()
                ),
            };
            set(CID_EXPOSURE_AUTO, EXPOSURE_MANUAL)
                .map_err(|e| refuse(format!("the camera has no manual exposure mode ({e})")))?;
            set(CID_EXPOSURE_ABSOLUTE, units).map_err(|e| {
                refuse(format!(
                    "the camera refused exposure_absolute = {units} (100 µs units): {e}"
                ))
            })?;
            // uvcvideo clamps out-of-range values: read back what was applied.
            match dev.control(CID_EXPOSURE_ABSOLUTE).map(|c| c.value) {
                Ok(Value::Integer(v)) if v != units => Err(refuse(format!(
                    "asked for {us} µs, the camera applied {} µs (its limit); set camera.exposure_us within its range",
                    v * 100
                ))),
                _ => Ok(()),
            }
        }
    }
}

impl V4l2Camera {
    /// Open, negotiate, set exposure and start streaming.
    ///
    /// Errors: [`CameraError::Disconnected`] when the device file is missing or not
    /// accessible (or no RealSense is plugged in), [`CameraError::Unsupported`] when it
    /// is not a V4L2 capture device or cannot do the requested mode or exposure (the
    /// message lists what it offers), [`CameraError::Timeout`] when no frame arrives.
    pub fn open(options: &V4l2Options) -> Result<Self, CameraError> {
        let path = resolve(&options.device)?;
        check_device_file(&path)?;
        let device = Device::with_path(&path).map_err(|e| match e.kind() {
            io::ErrorKind::PermissionDenied => permission_denied(&path),
            _ => io_err(&path, "open", e),
        })?;
        let caps = device
            .query_caps()
            .map_err(|e| not_v4l2(&path, format!("VIDIOC_QUERYCAP: {e}")))?;
        if !caps.capabilities.contains(CapFlags::VIDEO_CAPTURE) {
            return Err(not_v4l2(
                &path,
                format!(
                    "node of {:?} without video capture (a metadata or output node?)",
                    caps.card
                ),
            ));
        }
        if !caps.capabilities.contains(CapFlags::STREAMING) {
            return Err(not_v4l2(
                &path,
                format!("{:?} does not support streaming I/O", caps.card),
            ));
        }
        let offers = enumerate(&device, &options.mode)
            .map_err(|e| io_err(&path, "enumerating formats", e))?;
        let mode = negotiate(&offers, &options.mode)?;
        let fourcc = super::fourcc_of(mode.format).unwrap_or(*b"YUYV");
        let applied = device
            .set_format(&Format::new(mode.width, mode.height, FourCC::new(&fourcc)))
            .map_err(|e| io_err(&path, "VIDIOC_S_FMT", e))?;
        if (applied.width, applied.height, applied.fourcc.repr) != (mode.width, mode.height, fourcc)
        {
            return Err(CameraError::Unsupported {
                what: format!(
                    "{}: asked for {:?} {}x{}, the driver set {} {}x{}; choose another camera.format / width / height",
                    path.display(),
                    mode.format,
                    mode.width,
                    mode.height,
                    applied.fourcc,
                    applied.width,
                    applied.height
                ),
            });
        }
        if let Some(i) = mode.interval {
            let got = device
                .set_params(&Parameters::new(Fraction::new(i.num, i.den)))
                .map_err(|e| io_err(&path, "VIDIOC_S_PARM", e))?;
            let got_fps = Interval {
                num: got.interval.numerator,
                den: got.interval.denominator,
            }
            .fps();
            if (got_fps - i.fps()).abs() > 0.01 * i.fps() {
                return Err(CameraError::Unsupported {
                    what: format!(
                        "{}: asked for {:.2} fps, the driver set {got_fps:.2} fps; choose another camera.fps",
                        path.display(),
                        i.fps()
                    ),
                });
            }
        }
        let interval = device
            .params()
            .map(|p| {
                Interval {
                    num: p.interval.numerator,
                    den: p.interval.denominator,
                }
                .duration()
            })
            .unwrap_or(Duration::ZERO);
        let frame_interval = if interval.is_zero() {
            FALLBACK_INTERVAL
        } else {
            interval
        };
        set_exposure(&device, &path, options.exposure)?;
        let exposure = match options.exposure {
            Exposure::Manual { us } => Some(Duration::from_micros(us as u64)),
            Exposure::Auto => None,
        };
        let cam = V4l2Camera {
            path,
            card: caps.card,
            mode,
            stride: applied.stride.max(2 * mode.width),
            frame_interval,
            exposure,
            buffers: options.buffers.max(1),
            timeout: options.timeout,
            state: Mutex::new(State {
                device,
                stream: None,
                sequence: 0,
                gone: None,
            }),
        };
        // Start streaming now so that a device that delivers nothing fails at open.
        cam.grab()?;
        Ok(cam)
    }

    /// The negotiated mode (format on the wire, size, interval).
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The device file in use.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The device's name (`card` of `VIDIOC_QUERYCAP`).
    pub fn card(&self) -> &str {
        &self.card
    }

    fn decode(&self, raw: &[u8]) -> Result<Vec<u8>, CameraError> {
        let (w, h) = (self.mode.width, self.mode.height);
        match self.mode.format {
            PixelFormat::Mjpeg => {
                let (fw, fh, rgb) = mjpg_to_rgb(raw, w as u64 * h as u64)?;
                if (fw, fh) != (w, h) {
                    return Err(CameraError::BadFrame {
                        reason: format!("MJPG frame is {fw}x{fh}, the stream is {w}x{h}"),
                    });
                }
                Ok(rgb)
            }
            _ => yuyv_to_rgb(raw, w, h, Some(self.stride as usize)),
        }
    }
}

fn stamp_clock(flags: BufferFlags) -> StampClock {
    let bits = flags.bits();
    let monotonic =
        bits & BufferFlags::TIMESTAMP_MASK.bits() == BufferFlags::TIMESTAMP_MONOTONIC.bits();
    let soe = bits & BufferFlags::TSTAMP_SRC_MASK.bits() == BufferFlags::TSTAMP_SRC_SOE.bits();
    match (monotonic, soe) {
        (true, true) => StampClock::MonotonicStartOfExposure,
        (true, false) => StampClock::MonotonicEndOfFrame,
        (false, _) => StampClock::Other,
    }
}

impl Camera for V4l2Camera {
    fn info(&self) -> CameraInfo {
        CameraInfo {
            width: self.mode.width,
            height: self.mode.height,
            format: PixelFormat::Rgb8,
            has_depth: false,
        }
    }

    fn grab(&self) -> Result<Frame, CameraError> {
        let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(why) = &st.gone {
            return Err(gone(&self.path, why));
        }
        let wall_call = SystemTime::now();
        let call = monotonic_now();
        let deadline = Instant::now() + self.timeout;
        let mut gate = FreshnessGate::new(call, self.frame_interval, self.exposure, self.buffers);
        let state = &mut *st;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                // The stream restarts on the next grab (a timed-out dequeue leaves v4l's
                // queue bookkeeping one buffer behind).
                discard_stream(state);
                return Err(CameraError::Timeout {
                    after: self.timeout,
                });
            }
            if state.stream.is_none() {
                let s = Stream::with_buffers(&state.device, BufferType::VideoCapture, self.buffers)
                    .map_err(|e| io_err(&self.path, "requesting mmap buffers", e));
                match s {
                    Ok(s) => state.stream = Some(s),
                    Err(e) => {
                        if matches!(e, CameraError::Disconnected { .. }) {
                            state.gone = Some("device went away".into());
                        }
                        return Err(e);
                    }
                }
            }
            let Some(stream) = state.stream.as_mut() else {
                continue;
            };
            // v4l takes whole milliseconds as an i32 (and panics beyond it): 1 ms to 1 h.
            stream
                .set_timeout(remaining.clamp(Duration::from_millis(1), Duration::from_secs(3600)));
            let got = stream.next().map(|(bytes, meta)| {
                let stamp = Duration::new(
                    meta.timestamp.sec.max(0) as u64,
                    (meta.timestamp.usec.clamp(0, 999_999) * 1000) as u32,
                );
                let verdict = gate.judge(
                    stamp_clock(meta.flags),
                    stamp,
                    meta.flags.contains(BufferFlags::ERROR),
                );
                let used = (meta.bytesused as usize).min(bytes.len());
                match verdict {
                    Verdict::Fresh { exposure_start } => {
                        Some((exposure_start, bytes[..used].to_vec()))
                    }
                    Verdict::Stale => None,
                }
            });
            match got {
                Ok(None) => continue,
                Ok(Some((exposure_start, raw))) => {
                    let timestamp = match exposure_start {
                        Some(s) => wall_call + s.saturating_sub(call),
                        None => SystemTime::now(),
                    };
                    let data = self.decode(&raw)?;
                    let sequence = state.sequence;
                    state.sequence += 1;
                    return Ok(Frame {
                        width: self.mode.width,
                        height: self.mode.height,
                        format: PixelFormat::Rgb8,
                        data,
                        timestamp,
                        sequence,
                        depth: None,
                    });
                }
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                    discard_stream(state);
                    return Err(CameraError::Timeout {
                        after: self.timeout,
                    });
                }
                Err(e) => {
                    discard_stream(state);
                    if is_gone(&e) {
                        state.gone = Some(e.to_string());
                        return Err(gone(&self.path, e));
                    }
                    return Err(io_err(&self.path, "dequeueing a frame", e));
                }
            }
        }
    }
}
