//! Raw camera frames as a V4L2 device delivers them (YUYV and MJPG byte buffers in
//! `tests/data/hardware/raw_frames/`) decoded to RGB and fed to the chessboard detector.
//!
//! The buffers are converted, not recorded: no recorded YUYV/MJPG frames with a clear
//! license were found (see `tests/data/README.md`). They are made from OpenCV's real
//! photo `left01.jpg`, cropped to the board, by [`make_yuyv`] and [`make_mjpg`] below:
//! `ARMCAL_BLESS=1 cargo test --test hardware raw_frames` writes them again.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use armcal::hardware::camera::{Frame, PixelFormat};
use armcal::hardware::decode::{frame_to_rgb, mjpg_to_rgb, yuyv_to_rgb};
use armcal::vision::{BoardSize, DetectOptions, detect_chessboard_dynamic};

const BOARD: BoardSize = BoardSize { cols: 9, rows: 6 };
/// The crop of the 640x480 photo: origin (even, so YUYV pairs stay aligned) and size, px.
const CROP: (u32, u32, u32, u32) = (192, 48, 384, 256);

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

fn raw_dir() -> PathBuf {
    data().join("hardware/raw_frames")
}

fn source_crop() -> image::RgbImage {
    let img = image::open(data().join("opencv_left/left01.jpg")).expect("left01.jpg");
    let (x, y, w, h) = CROP;
    image::imageops::crop_imm(&img.to_rgb8(), x, y, w, h).to_image()
}

/// RGB8 → YUYV, BT.601 limited range (what UVC cameras send), chroma averaged over
/// each horizontal pixel pair.
fn make_yuyv(rgb: &image::RgbImage) -> Vec<u8> {
    let y_of = |p: &image::Rgb<u8>| {
        let [r, g, b] = p.0.map(i32::from);
        (16 + ((66 * r + 129 * g + 25 * b + 128) >> 8)) as u8
    };
    let mut out = Vec::with_capacity(rgb.len() / 3 * 2);
    for row in rgb.rows() {
        let px: Vec<&image::Rgb<u8>> = row.collect();
        for pair in px.chunks_exact(2) {
            let [r, g, b] = [0, 1, 2].map(|c| (pair[0][c] as i32 + pair[1][c] as i32) / 2);
            let u = 128 + ((-38 * r - 74 * g + 112 * b + 128) >> 8);
            let v = 128 + ((112 * r - 94 * g - 18 * b + 128) >> 8);
            out.extend_from_slice(&[y_of(pair[0]), u as u8, y_of(pair[1]), v as u8]);
        }
    }
    out
}

/// The JPEG segments before the first scan, as (marker, start, end) byte ranges.
fn header_segments(jpeg: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut i = 2;
    while i + 4 <= jpeg.len() && jpeg[i] == 0xFF && jpeg[i + 1] != 0xDA {
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        out.push((jpeg[i + 1], i, i + 2 + len));
        i += 2 + len;
    }
    out
}

/// RGB8 → an MJPG frame the way UVC cameras send it: a baseline JPEG (quality 90)
/// without its Huffman table (DHT) segments, which decoders must supply (the standard
/// tables of ITU-T T.81 Annex K, which the encoder used).
fn make_mjpg(rgb: &image::RgbImage) -> Vec<u8> {
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode_image(rgb)
        .expect("encode");
    let mut out = jpeg.clone();
    for (marker, start, end) in header_segments(&jpeg).into_iter().rev() {
        if marker == 0xC4 {
            out.drain(start..end);
        }
    }
    out
}

/// Write the buffers again (`ARMCAL_BLESS=1`); otherwise check the stored YUYV is what
/// the conversion makes, so the file and its recipe cannot drift apart.
#[test]
fn stored_buffers_match_their_recipe() {
    let crop = source_crop();
    let yuyv = make_yuyv(&crop);
    let dir = raw_dir();
    if std::env::var_os("ARMCAL_BLESS").is_some() {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("left01_384x256.yuyv"), &yuyv).unwrap();
        std::fs::write(dir.join("left01_384x256.mjpg"), make_mjpg(&crop)).unwrap();
    }
    let stored = std::fs::read(dir.join("left01_384x256.yuyv")).expect("stored YUYV");
    assert_eq!(stored.len(), 384 * 256 * 2);
    assert!(stored == yuyv, "stored YUYV differs from its recipe");
    let mjpg = std::fs::read(dir.join("left01_384x256.mjpg")).expect("stored MJPG");
    assert!(
        header_segments(&mjpg).iter().all(|s| s.0 != 0xC4),
        "the MJPG frame carries no Huffman tables, as UVC frames do"
    );
}

/// OpenCV's corners of left01 (5x5 sub-pixel window), in crop coordinates.
fn opencv_corners() -> Vec<[f64; 2]> {
    let text =
        std::fs::read_to_string(data().join("opencv_left/opencv_corners_win5.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["images"]["left01.jpg"]["corners"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            [
                p[0].as_f64().unwrap() - CROP.0 as f64,
                p[1].as_f64().unwrap() - CROP.1 as f64,
            ]
        })
        .collect()
}

/// Detects the board in decoded RGB and returns the median and largest distance to
/// OpenCV's corners, px.
fn detect(rgb: Vec<u8>) -> (f64, f64) {
    let img = image::RgbImage::from_raw(CROP.2, CROP.3, rgb).expect("size");
    let d = detect_chessboard_dynamic(
        &image::DynamicImage::ImageRgb8(img),
        BOARD,
        &DetectOptions::default(),
    )
    .expect("detect");
    assert!(d.found, "board not found");
    let truth = opencv_corners();
    let mut ds: Vec<f64> = d
        .corners
        .iter()
        .zip(&truth)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .collect();
    ds.sort_by(f64::total_cmp);
    (ds[ds.len() / 2], ds[ds.len() - 1])
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn yuyv_buffer_decodes_to_the_photo_and_its_board() {
    let raw = std::fs::read(raw_dir().join("left01_384x256.yuyv")).unwrap();
    let rgb = yuyv_to_rgb(&raw, CROP.2, CROP.3, None).unwrap();
    // Limited-range round trip of a grey photo: 0.13 levels measured.
    let diff = mean_abs_diff(&rgb, source_crop().as_raw());
    assert!(diff < 0.5, "mean |decoded - photo| = {diff}");
    // The same through a Frame, as V4l2Camera hands it over.
    let frame = Frame {
        width: CROP.2,
        height: CROP.3,
        format: PixelFormat::Yuyv,
        data: raw,
        timestamp: SystemTime::now(),
        sequence: 0,
        depth: None,
    };
    assert_eq!(frame_to_rgb(&frame).unwrap().data, rgb);
    let (median, max) = detect(rgb);
    // Measured: median 0.07 px, max 0.19 px from OpenCV's corners of the photo itself.
    assert!(median < 0.15 && max < 0.4, "median {median}, max {max} px");
}

#[test]
fn mjpg_buffer_without_huffman_tables_decodes_to_the_photo_and_its_board() {
    let raw = std::fs::read(raw_dir().join("left01_384x256.mjpg")).unwrap();
    let (w, h, rgb) = mjpg_to_rgb(&raw, CROP.2 as u64 * CROP.3 as u64).unwrap();
    assert_eq!((w, h), (CROP.2, CROP.3));
    // Quality-90 compression of a grey photo: 0.19 levels measured.
    let diff = mean_abs_diff(&rgb, source_crop().as_raw());
    assert!(diff < 1.0, "mean |decoded - photo| = {diff}");
    let (median, max) = detect(rgb);
    // Measured: median 0.07 px, max 0.19 px.
    assert!(median < 0.15 && max < 0.4, "median {median}, max {max} px");
}
