//! File-replay camera and frame decoding.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use armcal::hardware::camera::{Camera, CameraError, Frame, PixelFormat};
use armcal::hardware::decode::{
    frame_to_rgb, mjpg_to_rgb, with_default_huffman_tables, yuyv_to_rgb,
};
use armcal::hardware::replay::{EndBehaviour, ReplayCamera};

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/hardware/replay_small")
}

struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("armcal-replay-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn replay_plays_in_capture_order_with_depth_and_fresh_timestamps() {
    let cam = ReplayCamera::open(data_dir(), EndBehaviour::Stop).unwrap();
    assert_eq!(cam.len(), 3);
    let info = cam.info();
    assert_eq!(
        (info.width, info.height, info.format, info.has_depth),
        (8, 6, PixelFormat::Rgb8, true)
    );
    let mut last = SystemTime::UNIX_EPOCH;
    for k in 0..3u8 {
        assert!(
            cam.next_path()
                .unwrap()
                .ends_with(format!("{:04}.png", k + 1))
        );
        let before = SystemTime::now();
        let f = cam.grab().unwrap();
        assert!(
            f.timestamp >= before && f.timestamp >= last,
            "timestamp is taken at grab time"
        );
        last = f.timestamp;
        assert_eq!(f.sequence, k as u64);
        assert_eq!(f.data.len(), 8 * 6 * 3);
        // Pixel (x=2, y=1) = (100k, 60, 40).
        let i = (8 + 2) * 3;
        assert_eq!(&f.data[i..i + 3], &[k * 100, 60, 40]);
        let d = f.depth.as_ref().unwrap();
        assert_eq!((d.width, d.height), (8, 6));
        assert_eq!(d.data_mm[8 + 2], 1000 + 100 * k as u16 + 10);
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(matches!(cam.grab(), Err(CameraError::Exhausted { .. })));
}

#[test]
fn replay_loops_when_asked() {
    let cam = ReplayCamera::open(data_dir(), EndBehaviour::Loop).unwrap();
    let seq: Vec<u8> = (0..7).map(|_| cam.grab().unwrap().data[0]).collect();
    assert_eq!(seq, vec![0, 100, 200, 0, 100, 200, 0]);
    assert_eq!(cam.grab().unwrap().sequence, 7);
}

#[test]
fn replay_errors_are_typed() {
    let empty = TempDir::new("empty");
    std::fs::write(empty.0.join("notes.txt"), "no images").unwrap();
    assert!(matches!(
        ReplayCamera::open(&empty.0, EndBehaviour::Stop),
        Err(CameraError::Disconnected { .. })
    ));
    assert!(matches!(
        ReplayCamera::open(empty.0.join("missing"), EndBehaviour::Stop),
        Err(CameraError::Disconnected { .. })
    ));

    let mixed = TempDir::new("mixed");
    image::GrayImage::from_pixel(4, 4, image::Luma([7]))
        .save(mixed.0.join("a.png"))
        .unwrap();
    image::GrayImage::from_pixel(5, 4, image::Luma([7]))
        .save(mixed.0.join("b.png"))
        .unwrap();
    std::fs::write(mixed.0.join("c.jpg"), b"\xFF\xD8 broken").unwrap();
    image::GrayImage::from_pixel(4, 4, image::Luma([9]))
        .save(mixed.0.join("d.PNG"))
        .unwrap();
    let cam = ReplayCamera::open(&mixed.0, EndBehaviour::Stop).unwrap();
    assert_eq!(cam.info().format, PixelFormat::Gray8);
    assert_eq!(cam.grab().unwrap().data, vec![7; 16]);
    let e = cam.grab().unwrap_err();
    assert!(
        matches!(&e, CameraError::BadFrame { reason } if reason.contains("5x4")),
        "{e:?}"
    );
    assert!(matches!(cam.grab(), Err(CameraError::BadFrame { .. })));
    // A bad file does not wedge the replay.
    assert_eq!(cam.grab().unwrap().data, vec![9; 16]);
}

#[test]
fn replay_camera_is_usable_as_a_trait_object_across_threads() {
    let cam: std::sync::Arc<dyn Camera> =
        std::sync::Arc::new(ReplayCamera::open(data_dir(), EndBehaviour::Loop).unwrap());
    let handles: Vec<_> = (0..3)
        .map(|_| {
            let c = cam.clone();
            std::thread::spawn(move || {
                (0..4)
                    .map(|_| c.grab().unwrap().sequence)
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let mut all: Vec<u64> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap())
        .collect();
    all.sort();
    assert_eq!(all, (0..12).collect::<Vec<_>>());
}

/// JPEG of a 16x8 test pattern with its DHT segments removed, as many UVC MJPG streams send it.
fn jpeg_pair() -> (Vec<u8>, Vec<u8>) {
    let img = image::RgbImage::from_fn(16, 8, |x, y| {
        image::Rgb([(x * 16) as u8, (y * 32) as u8, 128])
    });
    let mut full = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut full, 90)
        .encode_image(&img)
        .unwrap();
    let mut stripped = full[..2].to_vec();
    let mut i = 2;
    loop {
        let marker = full[i + 1];
        if marker == 0xDA {
            stripped.extend_from_slice(&full[i..]);
            break;
        }
        let len = u16::from_be_bytes([full[i + 2], full[i + 3]]) as usize;
        if marker != 0xC4 {
            stripped.extend_from_slice(&full[i..i + 2 + len]);
        }
        i += 2 + len;
    }
    assert!(stripped.len() < full.len());
    (full, stripped)
}

#[test]
fn mjpg_without_huffman_tables_decodes_like_the_full_jpeg() {
    let (full, stripped) = jpeg_pair();
    let (w, h, a) = mjpg_to_rgb(&full, u64::MAX).unwrap();
    assert_eq!((w, h), (16, 8));
    // Plain decoding of the stripped frame fails; ours inserts the standard tables.
    assert!(image::load_from_memory_with_format(&stripped, image::ImageFormat::Jpeg).is_err());
    let (w2, h2, b) = mjpg_to_rgb(&stripped, u64::MAX).unwrap();
    assert_eq!((w2, h2), (16, 8));
    assert_eq!(a, b);
    // A frame that has tables is passed through untouched.
    assert!(matches!(
        with_default_huffman_tables(&full).unwrap(),
        std::borrow::Cow::Borrowed(_)
    ));
    // Truncations never panic.
    for cut in [0, 1, 3, 10, 40, stripped.len() / 2] {
        let _ = mjpg_to_rgb(&stripped[..cut], u64::MAX);
    }
}

#[test]
fn frame_to_rgb_handles_every_format() {
    let base = Frame {
        width: 2,
        height: 1,
        format: PixelFormat::Yuyv,
        data: vec![16, 128, 235, 128],
        timestamp: SystemTime::now(),
        sequence: 5,
        depth: None,
    };
    let rgb = frame_to_rgb(&base).unwrap();
    assert_eq!(
        (rgb.format, rgb.sequence, rgb.timestamp),
        (PixelFormat::Rgb8, 5, base.timestamp)
    );
    assert_eq!(rgb.data, vec![0, 0, 0, 255, 255, 255]);
    assert_eq!(yuyv_to_rgb(&base.data, 2, 1, None).unwrap(), rgb.data);
    let grey = Frame {
        format: PixelFormat::Gray8,
        data: vec![3, 4],
        ..base.clone()
    };
    assert_eq!(frame_to_rgb(&grey).unwrap().data, vec![3, 3, 3, 4, 4, 4]);
    let short = Frame {
        format: PixelFormat::Rgb8,
        data: vec![1, 2],
        ..base.clone()
    };
    assert!(matches!(
        frame_to_rgb(&short),
        Err(CameraError::BadFrame { .. })
    ));
    let (_, stripped) = jpeg_pair();
    let mj = Frame {
        width: 16,
        height: 8,
        format: PixelFormat::Mjpeg,
        data: stripped,
        ..base.clone()
    };
    assert_eq!(frame_to_rgb(&mj).unwrap().data.len(), 16 * 8 * 3);
    let wrong = Frame { width: 4, ..mj };
    assert!(matches!(
        frame_to_rgb(&wrong),
        Err(CameraError::BadFrame { .. })
    ));
}
