//! V4L2 cameras (UVC webcams, the RealSense D435 colour stream) through the `v4l` crate.
//!
//! Two layers:
//! * pure decisions, testable without a device: [`negotiate`] picks a pixel format,
//!   size and frame interval from what the device enumerates (and writes the refusal
//!   that lists what it offers), [`FreshnessGate`] decides which dequeued buffers are
//!   fresh, [`exposure_units`] converts an exposure time to the V4L2 control's units;
//! * [`V4l2Camera`] (feature `v4l2`): a thin layer of ioctls around them: open, query
//!   capabilities, enumerate, `S_FMT`/`S_PARM`, exposure controls, mmap streaming,
//!   `poll` with a timeout, decoding to RGB8 with [`super::decode`].
//!
//! # Freshness
//!
//! [`super::Camera::grab`] must return a frame exposed after the call started. A
//! streaming V4L2 device fills its queued buffers continuously, so when `grab` is
//! called the done queue can hold frames up to `buffers` frame periods old. `grab`
//! therefore reads `CLOCK_MONOTONIC` at its start and dequeues (and re-queues) buffers
//! until one passes the [`FreshnessGate`]:
//! * buffers stamped on `CLOCK_MONOTONIC` (flag `TIMESTAMP_MONOTONIC`, what uvcvideo
//!   sets) are compared with the call time after moving them back to the earliest
//!   moment the exposure can have begun. A start-of-exposure stamp (`TSTAMP_SRC_SOE`,
//!   what uvcvideo declares) goes back by the exposure time: without hardware
//!   timestamps uvcvideo takes it when the frame's first packet arrives, which is
//!   after the first rows' exposure began. An end-of-frame stamp (`TSTAMP_SRC_EOF`)
//!   goes back by one frame interval (read-out) plus the exposure time. The exposure
//!   time is the configured one, or one frame interval (its upper bound) when
//!   exposure is automatic;
//! * buffers with any other stamp (`COPY`, `UNKNOWN`) cannot be compared: the queue is
//!   drained instead. The first `buffers` dequeued frames may sit in buffers queued
//!   before the call; the next one was captured into a buffer re-queued during the call,
//!   but its exposure may have begun just before its transfer did, so it is dropped too
//!   and the one after is returned ([`fallback_drops`]).
//!
//! Buffers flagged `ERROR` (corrupted in transfer) are dropped as well. The cost is
//! about one to three frame periods with timestamps (≈ 33-100 ms at 30 fps; less with
//! a short manual exposure), `buffers + 2` periods without. Every wait is bounded by the grab timeout ([`CameraError::Timeout`]).

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use super::camera::{CameraError, PixelFormat};

/// Which device node to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSelector {
    /// A device file, e.g. `/dev/video4`.
    Path(PathBuf),
    /// The colour node of an Intel RealSense D435 found through sysfs
    /// ([`super::realsense::find_d435_color`]); with `serial`, only that camera.
    RealSense {
        /// USB serial number of the camera (`serial` in sysfs), if several are plugged in.
        serial: Option<String>,
    },
}

/// Exposure setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exposure {
    /// The device's automatic exposure (aperture-priority or full auto, whichever it
    /// offers); left as it is when the device has no exposure control.
    Auto,
    /// Manual exposure time, microseconds (set through `exposure_absolute`, 100 µs units).
    Manual {
        /// Exposure time, µs.
        us: u32,
    },
}

/// What to ask of a V4L2 camera.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Options {
    /// The device.
    pub device: DeviceSelector,
    /// The mode to negotiate.
    pub mode: ModeRequest,
    /// Exposure control.
    pub exposure: Exposure,
    /// Longest wait for a fresh frame in one [`super::Camera::grab`].
    pub timeout: Duration,
    /// mmap buffers to request (the driver may grant more or fewer); fewer buffers
    /// mean fewer stale frames to drop.
    pub buffers: u32,
}

impl V4l2Options {
    /// Defaults for a device: any mode (largest size, YUYV before MJPG, highest rate),
    /// automatic exposure, 2 s timeout, 3 buffers.
    pub fn new(device: DeviceSelector) -> Self {
        V4l2Options {
            device,
            mode: ModeRequest::default(),
            exposure: Exposure::Auto,
            timeout: Duration::from_secs(2),
            buffers: 3,
        }
    }
}

/// A frame interval, seconds = `num / den` (V4L2 `struct v4l2_fract`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interval {
    /// Numerator, s.
    pub num: u32,
    /// Denominator.
    pub den: u32,
}

impl Interval {
    /// Frames a second (0 for a zero denominator or numerator).
    pub fn fps(self) -> f64 {
        if self.num == 0 || self.den == 0 {
            0.0
        } else {
            self.den as f64 / self.num as f64
        }
    }

    /// The interval as a duration (zero when undefined).
    pub fn duration(self) -> Duration {
        if self.den == 0 {
            Duration::ZERO
        } else {
            Duration::from_secs_f64(self.num as f64 / self.den as f64)
        }
    }

    /// The interval of `fps` frames a second, in milliframes (`1000 / round(1000 fps)`).
    pub fn from_fps(fps: f64) -> Interval {
        Interval {
            num: 1000,
            den: (fps * 1000.0).round().clamp(1.0, u32::MAX as f64) as u32,
        }
    }
}

/// The sizes along one axis of a stepwise size offer: `min`, `min + step`, … up to `max`, px.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Steps {
    /// Smallest, px.
    pub min: u32,
    /// Largest, px (need not be on the grid).
    pub max: u32,
    /// Step, px (0 is read as 1: continuous).
    pub step: u32,
}

impl Steps {
    fn contains(self, v: u32) -> bool {
        v >= self.min && v <= self.max && (v - self.min).is_multiple_of(self.step.max(1))
    }

    fn largest(self) -> u32 {
        self.max - (self.max.saturating_sub(self.min)) % self.step.max(1)
    }
}

impl fmt::Display for Steps {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}..{} (step {})", self.min, self.max, self.step)
    }
}

/// Frame sizes a device offers for one pixel format (`VIDIOC_ENUM_FRAMESIZES`), px.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SizeOffer {
    /// One size.
    Discrete { width: u32, height: u32 },
    /// Every size on a grid (continuous: steps of 1).
    Stepwise { width: Steps, height: Steps },
}

impl SizeOffer {
    /// Whether `width x height` is one of the offered sizes.
    pub fn contains(&self, width: u32, height: u32) -> bool {
        match *self {
            SizeOffer::Discrete {
                width: w,
                height: h,
            } => (w, h) == (width, height),
            SizeOffer::Stepwise {
                width: sw,
                height: sh,
            } => sw.contains(width) && sh.contains(height),
        }
    }

    /// The largest offered size.
    pub fn largest(&self) -> (u32, u32) {
        match *self {
            SizeOffer::Discrete { width, height } => (width, height),
            SizeOffer::Stepwise { width, height } => (width.largest(), height.largest()),
        }
    }
}

impl fmt::Display for SizeOffer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SizeOffer::Discrete { width, height } => write!(f, "{width}x{height}"),
            SizeOffer::Stepwise { width, height } => write!(f, "{width} x {height}"),
        }
    }
}

/// Frame intervals offered at one format and size (`VIDIOC_ENUM_FRAMEINTERVALS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateOffer {
    /// One interval.
    Discrete(Interval),
    /// Every interval from `min` (fastest) to `max` (slowest).
    Stepwise { min: Interval, max: Interval },
}

/// One entry of what a device enumerates: a format, its sizes and, for that size (or,
/// for a stepwise size, at the requested size), the frame intervals.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Offer {
    /// Four-character code, e.g. `*b"YUYV"`.
    pub fourcc: [u8; 4],
    /// Sizes.
    pub size: SizeOffer,
    /// Intervals; empty when the driver does not enumerate them.
    pub rates: Vec<RateOffer>,
}

/// What the configuration asks for; `None` = the device's best.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModeRequest {
    /// [`PixelFormat::Yuyv`] or [`PixelFormat::Mjpeg`]; None: YUYV where the chosen size
    /// has it (no compression artefacts at the corners), else MJPG.
    pub format: Option<PixelFormat>,
    /// Width and height, px; None: the largest the device offers.
    pub size: Option<(u32, u32)>,
    /// Frames a second; None: the highest offered at the chosen size.
    pub fps: Option<f64>,
}

/// The negotiated mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// YUYV or MJPG.
    pub format: PixelFormat,
    /// px.
    pub width: u32,
    /// px.
    pub height: u32,
    /// None when the driver enumerates no intervals and none was asked for (the
    /// device's current rate is kept).
    pub interval: Option<Interval>,
}

/// The device cannot do what was asked; lists what it offers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the camera cannot deliver {requested}; it offers: {offered}. Change camera.format / camera.width / camera.height / camera.fps to one of these (or remove them for the best mode)"
)]
pub struct NegotiationError {
    /// The request, in words.
    pub requested: String,
    /// Every offered mode, in words.
    pub offered: String,
}

/// The four-character code of a decodable format.
pub fn fourcc_of(format: PixelFormat) -> Option<[u8; 4]> {
    match format {
        PixelFormat::Yuyv => Some(*b"YUYV"),
        PixelFormat::Mjpeg => Some(*b"MJPG"),
        _ => None,
    }
}

/// The decodable format of a four-character code (YUYV, MJPG; JPEG is MJPG's alias).
pub fn format_of(fourcc: [u8; 4]) -> Option<PixelFormat> {
    match &fourcc {
        b"YUYV" => Some(PixelFormat::Yuyv),
        b"MJPG" | b"JPEG" => Some(PixelFormat::Mjpeg),
        _ => None,
    }
}

fn fourcc_str(fourcc: [u8; 4]) -> String {
    fourcc
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect::<String>()
        .trim_end()
        .to_string()
}

fn fmt_fps(fps: f64) -> String {
    let r = (fps * 100.0).round() / 100.0;
    format!("{r}")
}

fn describe_rates(rates: &[RateOffer]) -> String {
    if rates.is_empty() {
        return "rate not enumerated".into();
    }
    let parts: Vec<String> = rates
        .iter()
        .map(|r| match r {
            RateOffer::Discrete(i) => fmt_fps(i.fps()),
            RateOffer::Stepwise { min, max } => {
                format!("{}..{}", fmt_fps(max.fps()), fmt_fps(min.fps()))
            }
        })
        .collect();
    format!("{} fps", parts.join(", "))
}

/// Every offer in words, e.g. `YUYV 1920x1080 @ 30, 15, 6 fps; MJPG 640x480 @ 60 fps`;
/// undecodable formats are named as such.
pub fn describe_offers(offers: &[Offer]) -> String {
    if offers.is_empty() {
        return "nothing (the device enumerates no capture format)".into();
    }
    offers
        .iter()
        .map(|o| {
            let note = if format_of(o.fourcc).is_none() {
                " (not decodable by armcal)"
            } else {
                ""
            };
            format!(
                "{} {} @ {}{note}",
                fourcc_str(o.fourcc),
                o.size,
                describe_rates(&o.rates)
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

fn describe_request(req: &ModeRequest) -> String {
    let format = req
        .format
        .and_then(fourcc_of)
        .map(fourcc_str)
        .unwrap_or_else(|| "YUYV or MJPG".into());
    let size = req
        .size
        .map(|(w, h)| format!("{w}x{h}"))
        .unwrap_or_else(|| "any size".into());
    let fps = req
        .fps
        .map(|f| format!("{} fps", fmt_fps(f)))
        .unwrap_or_else(|| "any rate".into());
    format!("{format} {size} @ {fps}")
}

/// Relative tolerance when matching a requested rate to a discrete one (29.97 ≈ 30).
const FPS_TOLERANCE: f64 = 0.01;

/// The interval to ask for at `fps` among `rates`, or the fastest when `fps` is None.
/// `Ok(None)`: the driver enumerates none (keep the device's rate); `Err(())`: `fps`
/// is not offered.
fn pick_rate(rates: &[RateOffer], fps: Option<f64>) -> Result<Option<Interval>, ()> {
    if rates.is_empty() {
        return Ok(fps.map(Interval::from_fps));
    }
    match fps {
        Some(want) => rates
            .iter()
            .find_map(|r| match *r {
                RateOffer::Discrete(i) => {
                    ((i.fps() - want).abs() <= FPS_TOLERANCE * want).then_some(i)
                }
                RateOffer::Stepwise { min, max } => (want <= min.fps() * (1.0 + FPS_TOLERANCE)
                    && want >= max.fps() * (1.0 - FPS_TOLERANCE))
                    .then(|| Interval::from_fps(want)),
            })
            .map(Some)
            .ok_or(()),
        None => Ok(rates
            .iter()
            .map(|r| match *r {
                RateOffer::Discrete(i) => i,
                RateOffer::Stepwise { min, .. } => min,
            })
            .max_by(|a, b| a.fps().total_cmp(&b.fps()))),
    }
}

/// Pick a mode from what the device offers.
///
/// Offers in formats armcal cannot decode are skipped. With a size requested, only
/// offers containing it qualify; otherwise the largest size (by area) wins. Ties go to
/// YUYV (when no format is requested), then to the higher frame rate. With a rate
/// requested it must be offered at the chosen size (±1 %).
pub fn negotiate(offers: &[Offer], req: &ModeRequest) -> Result<Mode, NegotiationError> {
    let mut best: Option<(u64, bool, f64, Mode)> = None;
    for o in offers {
        let Some(format) = format_of(o.fourcc) else {
            continue;
        };
        if req.format.is_some_and(|f| f != format) {
            continue;
        }
        let (width, height) = match req.size {
            Some((w, h)) if o.size.contains(w, h) => (w, h),
            Some(_) => continue,
            None => o.size.largest(),
        };
        let Ok(interval) = pick_rate(&o.rates, req.fps) else {
            continue;
        };
        let key = (
            width as u64 * height as u64,
            format == PixelFormat::Yuyv,
            interval.map(Interval::fps).unwrap_or(0.0),
        );
        let better = match &best {
            None => true,
            Some((a, y, f, _)) => (key.0, key.1)
                .cmp(&(*a, *y))
                .then(key.2.total_cmp(f))
                .is_gt(),
        };
        if better {
            best = Some((
                key.0,
                key.1,
                key.2,
                Mode {
                    format,
                    width,
                    height,
                    interval,
                },
            ));
        }
    }
    best.map(|b| b.3).ok_or_else(|| NegotiationError {
        requested: describe_request(req),
        offered: describe_offers(offers),
    })
}

/// The `exposure_absolute` value (100 µs units, at least 1) for an exposure time, µs.
pub fn exposure_units(us: u32) -> i64 {
    ((us as i64 + 50) / 100).max(1)
}

/// How a buffer was stamped (from `struct v4l2_buffer` flags).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampClock {
    /// `CLOCK_MONOTONIC`, taken at the start of exposure (`TSTAMP_SRC_SOE`).
    MonotonicStartOfExposure,
    /// `CLOCK_MONOTONIC`, taken at the end of the frame (`TSTAMP_SRC_EOF`).
    MonotonicEndOfFrame,
    /// Copied from elsewhere or unknown: cannot be compared with the call time.
    Other,
}

/// What the [`FreshnessGate`] decided about one buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Exposure started after the call: return it. `exposure_start` is on
    /// `CLOCK_MONOTONIC` when the stamp allowed an estimate.
    Fresh { exposure_start: Option<Duration> },
    /// Taken (or possibly begun) before the call: re-queue and dequeue the next.
    Stale,
}

/// Decides, buffer by buffer, whether a dequeued frame is fresh (see the module docs).
#[derive(Debug, Clone)]
pub struct FreshnessGate {
    call_start: Duration,
    frame_interval: Duration,
    exposure: Option<Duration>,
    unstamped_seen: u32,
    unstamped_needed: u32,
}

/// Frames to drop before one is certainly fresh when buffers carry no comparable
/// timestamp: every buffer queued before the call, and the one whose transfer may have
/// begun during it.
pub fn fallback_drops(buffers: u32) -> u32 {
    buffers + 1
}

impl FreshnessGate {
    /// A gate for one grab that started at `call_start` (`CLOCK_MONOTONIC`), on a stream
    /// of `frame_interval` with `buffers` mmap buffers; `exposure` when manual.
    pub fn new(
        call_start: Duration,
        frame_interval: Duration,
        exposure: Option<Duration>,
        buffers: u32,
    ) -> Self {
        FreshnessGate {
            call_start,
            frame_interval,
            exposure,
            unstamped_seen: 0,
            unstamped_needed: fallback_drops(buffers),
        }
    }

    /// The verdict on the next dequeued buffer, stamped `stamp` on `clock`, `corrupt`
    /// when the driver flagged it `ERROR`.
    pub fn judge(&mut self, clock: StampClock, stamp: Duration, corrupt: bool) -> Verdict {
        let exposure = self.exposure.unwrap_or(self.frame_interval);
        let start = match clock {
            StampClock::MonotonicStartOfExposure => Some(exposure),
            StampClock::MonotonicEndOfFrame => Some(self.frame_interval + exposure),
            StampClock::Other => None,
        }
        // A stamp too early to move back by that much is stale anyway.
        .map(|back| stamp.checked_sub(back).unwrap_or(Duration::ZERO));
        let fresh = match start {
            Some(s) => s >= self.call_start,
            None => {
                self.unstamped_seen += 1;
                self.unstamped_seen > self.unstamped_needed
            }
        };
        if fresh && !corrupt {
            Verdict::Fresh {
                exposure_start: start,
            }
        } else {
            Verdict::Stale
        }
    }
}

/// Errors of opening a V4L2 camera as [`CameraError`]s (the `Camera` trait's type).
impl From<NegotiationError> for CameraError {
    fn from(e: NegotiationError) -> Self {
        CameraError::Unsupported {
            what: e.to_string(),
        }
    }
}

#[cfg(feature = "v4l2")]
mod device;
#[cfg(feature = "v4l2")]
pub use device::V4l2Camera;

#[cfg(test)]
mod tests {
    use super::*;

    const YUYV: [u8; 4] = *b"YUYV";
    const MJPG: [u8; 4] = *b"MJPG";

    fn ask(format: Option<PixelFormat>, size: Option<(u32, u32)>, fps: Option<f64>) -> ModeRequest {
        ModeRequest { format, size, fps }
    }

    fn d(num: u32, den: u32) -> RateOffer {
        RateOffer::Discrete(Interval { num, den })
    }

    fn offer(fourcc: [u8; 4], w: u32, h: u32, fps: &[u32]) -> Offer {
        Offer {
            fourcc,
            size: SizeOffer::Discrete {
                width: w,
                height: h,
            },
            rates: fps.iter().map(|&f| d(1, f)).collect(),
        }
    }

    /// What a D435's colour node enumerates (a subset), plus a format armcal does not decode.
    fn d435() -> Vec<Offer> {
        vec![
            offer(YUYV, 1920, 1080, &[30, 15, 6]),
            offer(YUYV, 1280, 720, &[30, 15, 6]),
            offer(YUYV, 640, 480, &[60, 30, 15, 6]),
            offer(*b"RGB3", 1920, 1080, &[30]),
        ]
    }

    fn webcam() -> Vec<Offer> {
        vec![
            offer(YUYV, 640, 480, &[30]),
            offer(MJPG, 1920, 1080, &[30]),
            offer(MJPG, 640, 480, &[30]),
        ]
    }

    #[test]
    fn defaults_pick_the_largest_size_then_yuyv_then_the_fastest_rate() {
        let m = negotiate(&d435(), &ModeRequest::default()).unwrap();
        assert_eq!(
            (m.format, m.width, m.height, m.interval),
            (
                PixelFormat::Yuyv,
                1920,
                1080,
                Some(Interval { num: 1, den: 30 })
            )
        );
        // A webcam with 1080p only in MJPG: size wins over format.
        let m = negotiate(&webcam(), &ModeRequest::default()).unwrap();
        assert_eq!((m.format, m.width), (PixelFormat::Mjpeg, 1920));
        // At 640x480 both exist: YUYV wins the tie.
        let req = ask(None, Some((640, 480)), None);
        assert_eq!(
            negotiate(&webcam(), &req).unwrap().format,
            PixelFormat::Yuyv
        );
    }

    #[test]
    fn requested_format_size_and_rate_are_honoured() {
        let req = ask(Some(PixelFormat::Yuyv), Some((640, 480)), Some(15.0));
        let m = negotiate(&d435(), &req).unwrap();
        assert_eq!(m.interval, Some(Interval { num: 1, den: 15 }));
        // 29.97 matches 30 within the tolerance.
        let req = ask(None, None, Some(29.97));
        assert_eq!(negotiate(&d435(), &req).unwrap().interval.unwrap().den, 30);
        // 60 fps is offered only at 640x480: the size follows the rate.
        let req = ask(None, None, Some(60.0));
        let m = negotiate(&d435(), &req).unwrap();
        assert_eq!((m.width, m.height), (640, 480));
    }

    #[test]
    fn refusal_lists_what_the_device_offers() {
        let req = ask(Some(PixelFormat::Mjpeg), Some((1920, 1080)), Some(30.0));
        let e = negotiate(&d435(), &req).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("MJPG 1920x1080 @ 30 fps"), "{text}");
        assert!(
            text.contains("YUYV 1920x1080 @ 30, 15, 6 fps; YUYV 1280x720"),
            "{text}"
        );
        assert!(
            text.contains("RGB3 1920x1080 @ 30 fps (not decodable"),
            "{text}"
        );
        assert!(text.contains("camera.format"), "{text}");
        let req = ask(None, Some((800, 600)), None);
        assert!(negotiate(&d435(), &req).is_err());
        let req = ask(None, None, Some(90.0));
        assert!(negotiate(&d435(), &req).is_err());
        let e = negotiate(&[], &ModeRequest::default()).unwrap_err();
        assert!(e.offered.contains("enumerates no capture format"), "{e}");
        // Converted into the camera's typed error.
        let ce: CameraError = e.into();
        assert!(matches!(ce, CameraError::Unsupported { .. }));
    }

    #[test]
    fn stepwise_sizes_and_rates() {
        let o = Offer {
            fourcc: YUYV,
            size: SizeOffer::Stepwise {
                width: Steps {
                    min: 160,
                    max: 1281,
                    step: 16,
                },
                height: Steps {
                    min: 120,
                    max: 720,
                    step: 8,
                },
            },
            rates: vec![RateOffer::Stepwise {
                min: Interval { num: 1, den: 60 },
                max: Interval { num: 1, den: 1 },
            }],
        };
        assert!(o.size.contains(640, 480));
        assert!(!o.size.contains(641, 480));
        assert!(!o.size.contains(1296, 480));
        assert_eq!(o.size.largest(), (1280, 720));
        let m = negotiate(std::slice::from_ref(&o), &ModeRequest::default()).unwrap();
        assert_eq!((m.width, m.height), (1280, 720));
        assert_eq!(m.interval, Some(Interval { num: 1, den: 60 }));
        let req = ask(None, Some((640, 480)), Some(25.0));
        let m = negotiate(std::slice::from_ref(&o), &req).unwrap();
        assert!((m.interval.unwrap().fps() - 25.0).abs() < 1e-9);
        let req = ask(None, None, Some(120.0));
        let e = negotiate(std::slice::from_ref(&o), &req).unwrap_err();
        assert!(e.offered.contains("160..1281 (step 16)"), "{e}");
        assert!(e.offered.contains("1..60 fps"), "{e}");
    }

    #[test]
    fn rates_not_enumerated_keep_or_request() {
        let o = Offer {
            fourcc: MJPG,
            size: SizeOffer::Discrete {
                width: 320,
                height: 240,
            },
            rates: vec![],
        };
        let m = negotiate(std::slice::from_ref(&o), &ModeRequest::default()).unwrap();
        assert_eq!(m.interval, None);
        let req = ask(None, None, Some(10.0));
        let m = negotiate(std::slice::from_ref(&o), &req).unwrap();
        assert_eq!(
            m.interval,
            Some(Interval {
                num: 1000,
                den: 10000
            })
        );
        assert!(describe_offers(&[o]).contains("rate not enumerated"));
    }

    #[test]
    fn exposure_is_rounded_to_100_us() {
        assert_eq!(exposure_units(10_000), 100);
        assert_eq!(exposure_units(149), 1);
        assert_eq!(exposure_units(150), 2);
        assert_eq!(exposure_units(0), 1);
    }

    const MS: Duration = Duration::from_millis(1);

    /// Whether a buffer stamped `stamp_ms` on `clock` is fresh for a grab called at
    /// 1000 ms on a 33 ms stream, with manual exposure `exposure_ms` (None: auto).
    fn fresh(clock: StampClock, exposure_ms: Option<u64>, stamp_ms: u32) -> bool {
        let exposure = exposure_ms.map(Duration::from_millis);
        let mut g = FreshnessGate::new(1000 * MS, 33 * MS, exposure, 3);
        matches!(g.judge(clock, stamp_ms * MS, false), Verdict::Fresh { .. })
    }

    #[test]
    fn monotonic_stamps_are_moved_back_to_the_earliest_exposure_start() {
        use StampClock::{MonotonicEndOfFrame as Eof, MonotonicStartOfExposure as Soe};
        for (clock, exposure_ms, stamp_ms, want) in [
            // Buffered before the call.
            (Soe, None, 934, false),
            (Soe, None, 999, false),
            // Start of exposure, auto: back by one interval (33 ms).
            (Soe, None, 1020, false),
            (Soe, None, 1033, true),
            // Manual 2 ms exposure: back by 2 ms.
            (Soe, Some(2), 1001, false),
            (Soe, Some(2), 1002, true),
            // End of frame, auto: back by read-out plus exposure (66 ms).
            (Eof, None, 1040, false),
            (Eof, None, 1066, true),
            // Manual 5 ms exposure: back by 38 ms.
            (Eof, Some(5), 1037, false),
            (Eof, Some(5), 1038, true),
            // A stamp near the clock's origin does not underflow.
            (Eof, None, 10, false),
        ] {
            assert_eq!(
                fresh(clock, exposure_ms, stamp_ms),
                want,
                "{clock:?} exposure {exposure_ms:?} ms, stamp {stamp_ms} ms"
            );
        }
        // The exposure start handed back is the moved stamp; corrupt buffers are dropped.
        let mut g = FreshnessGate::new(1000 * MS, 33 * MS, None, 3);
        assert_eq!(
            g.judge(Soe, 1040 * MS, false),
            Verdict::Fresh {
                exposure_start: Some(1007 * MS)
            }
        );
        assert_eq!(g.judge(Soe, 1073 * MS, true), Verdict::Stale);
    }

    #[test]
    fn unstamped_buffers_drain_the_queue() {
        let mut g = FreshnessGate::new(1000 * MS, 33 * MS, None, 3);
        let verdicts: Vec<Verdict> = (0..6)
            .map(|_| g.judge(StampClock::Other, Duration::ZERO, false))
            .collect();
        assert_eq!(fallback_drops(3), 4);
        assert!(verdicts[..4].iter().all(|v| *v == Verdict::Stale));
        assert_eq!(
            verdicts[4],
            Verdict::Fresh {
                exposure_start: None
            }
        );
    }
}
