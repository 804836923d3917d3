//! Fuzz harnesses: one function per cargo-fuzz target in `fuzz/fuzz_targets/`.
//!
//! Each takes arbitrary bytes, runs them through a parser or the detector the way the
//! daemon does, and panics only when an invariant of that code is broken (a panic inside
//! the library is a finding too). `tests/calib/fuzz_regression.rs` replays the committed corpora
//! and crash reproducers through the same functions on stable Rust, so CI needs no
//! nightly toolchain. See RELIABILITY.md, "Fuzzing".

use crate::config::ArmcalConfig;
use crate::dataset::Dataset;
use crate::hardware::camera::{Frame, PixelFormat};
use crate::hardware::decode::{frame_to_rgb, mjpg_to_rgb};
use crate::hardware::ur::rtde::codec;
use crate::vision::{
    BoardSize, DetectOptions, Detection, decode_image, detect_chessboard, detect_chessboard_dynamic,
};

/// Pixel limit of the image targets: large enough for the VGA sample photos, small enough
/// that one input costs milliseconds (the detector's own limit is tested by unit tests).
pub const MAX_PIXELS: u64 = 1 << 20;

/// Largest side of a raw grey image in [`detect_gray`].
pub const MAX_GRAY_SIDE: usize = 1024;

/// Checks the documented invariants of a detection on a `w x h` image.
fn check_detection(det: &Detection, size: BoardSize, w: u32, h: u32) {
    if !det.found {
        assert!(det.corners.is_empty(), "not found but corners reported");
        return;
    }
    assert_eq!(det.corners.len(), size.cols * size.rows, "incomplete board");
    assert_eq!(
        det.quality.len(),
        det.corners.len(),
        "one quality per corner"
    );
    for &[x, y] in &det.corners {
        assert!(
            x.is_finite() && y.is_finite(),
            "non-finite corner ({x}, {y})"
        );
        assert!(
            (-0.5..=w as f64 - 0.5).contains(&x) && (-0.5..=h as f64 - 0.5).contains(&y),
            "corner ({x}, {y}) outside the {w}x{h} image"
        );
    }
}

/// Target `detect_image`: encoded bytes (PNG, JPEG or anything) through the CLI's path
/// (`decode_image` -> `detect_chessboard_dynamic`, a 9x6 board) and the camera's MJPG
/// decoder (`mjpg_to_rgb`).
pub fn detect_image(data: &[u8]) {
    let size = BoardSize { cols: 9, rows: 6 };
    let opts = DetectOptions {
        max_pixels: MAX_PIXELS,
        ..DetectOptions::default()
    };
    if let Ok(img) = decode_image(data, MAX_PIXELS) {
        assert!(img.width() as u64 * img.height() as u64 <= MAX_PIXELS);
        if let Ok(det) = detect_chessboard_dynamic(&img, size, &opts) {
            check_detection(&det, size, img.width(), img.height());
        }
    }
    if let Ok((w, h, rgb)) = mjpg_to_rgb(data, MAX_PIXELS) {
        assert_eq!(rgb.len() as u64, w as u64 * h as u64 * 3, "MJPG: RGB size");
    }
}

/// Target `detect_gray`: a raw grey frame straight into the detector. Layout: width and
/// height (u16 little-endian each, taken modulo `MAX_GRAY_SIDE + 1`, so 0 occurs), board
/// cols and rows (one byte each, modulo 16, so invalid sizes occur), a flag byte (bit 0:
/// refine, bit 1: `detect_max_dim` 64, bit 2: quality gate 0.5 px, bit 3: no large
/// window), then the pixels. Fewer pixel bytes than `w * h` is a truncated frame: the
/// frame decoders must refuse it, and the detector gets it padded with black.
pub fn detect_gray(data: &[u8]) {
    let Some((head, pixels)) = data.split_first_chunk::<7>() else {
        return;
    };
    let side = |lo: u8, hi: u8| u16::from_le_bytes([lo, hi]) as usize % (MAX_GRAY_SIDE + 1);
    let (w, h) = (side(head[0], head[1]), side(head[2], head[3]));
    let size = BoardSize {
        cols: head[4] as usize % 16,
        rows: head[5] as usize % 16,
    };
    let flags = head[6];
    let opts = DetectOptions {
        refine: flags & 1 != 0,
        detect_max_dim: if flags & 2 != 0 { 64 } else { 1024 },
        max_corner_quality_px: if flags & 4 != 0 { 0.5 } else { f64::INFINITY },
        subpix_window_fraction_large: if flags & 8 != 0 { 0.0 } else { 0.6 },
        ..DetectOptions::default()
    };
    let need = w * h;
    let frame = Frame {
        width: w as u32,
        height: h as u32,
        format: PixelFormat::Gray8,
        data: pixels.to_vec(),
        timestamp: std::time::SystemTime::UNIX_EPOCH,
        sequence: 0,
        depth: None,
    };
    let rgb = frame_to_rgb(&frame);
    if pixels.len() != need {
        assert!(rgb.is_err(), "Gray8 frame of the wrong size accepted");
    }
    let mut buf = pixels.get(..need).unwrap_or(pixels).to_vec();
    buf.resize(need, 0);
    let Some(img) = image::GrayImage::from_raw(w as u32, h as u32, buf) else {
        panic!("a {w}x{h} buffer of {need} bytes is a valid grey image");
    };
    match detect_chessboard(&img, size, &opts) {
        Ok(det) => check_detection(&det, size, w as u32, h as u32),
        Err(_) => assert!(
            w == 0 || h == 0 || size.cols < 3 || size.rows < 3,
            "valid input refused"
        ),
    }
}

/// Target `dataset`: `dataset.json` text through `Dataset::from_json_str` (parse and
/// validate), then what every consumer calls on a loaded dataset.
pub fn dataset(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(ds) = Dataset::from_json_str(text, "fuzz/dataset.json") else {
        return;
    };
    let _ = ds.placements();
    assert_eq!(ds.board.object_points().len(), ds.board.corner_count());
    // What `armcal sim dataset` writes reads back the same.
    let json = serde_json::to_string(&ds).expect("a parsed dataset serialises");
    let back = Dataset::from_json_str(&json, "round trip").expect("round trip parses");
    assert_eq!(back, ds, "dataset JSON round trip");
}

/// Target `config`: TOML text through `ArmcalConfig::from_toml_str` (parse and
/// validate), the accessors the daemon calls on a loaded configuration and the
/// environment-override path.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = ArmcalConfig::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    let _ = (
        cfg.robot.ur_config(),
        cfg.sim_options(),
        cfg.world_options(),
    );
    let _ = cfg.robot.motion_limits();
    // A configuration that loaded describes hardware the daemon can try to open.
    assert!(cfg.robot_spec().is_ok(), "robot spec of a valid config");
    assert!(cfg.camera_spec().is_ok(), "camera spec of a valid config");
    assert!(cfg.nominal_spec().is_ok(), "nominal spec of a valid config");
    let again = cfg
        .clone()
        .with_env_overrides([("ARMCAL__SIM__SEED".to_string(), "7".to_string())]);
    assert!(again.is_ok(), "override of a valid config: {again:?}");
}

/// Target `rtde`: a byte stream from (or to) the controller, read both as RTDE and as
/// the primary interface (see `primary_stream`). The first byte sets the
/// chunk size the bytes are pushed into the framer with; every packet is decoded in
/// both directions, recipe types from a setup reply are parsed and used to decode later
/// data packages, and every decoded server packet must encode and decode back.
pub fn rtde(data: &[u8]) {
    let Some((&chunk, stream)) = data.split_first() else {
        return;
    };
    let chunk = chunk as usize + 1;
    let mut framer = codec::Framer::new();
    let mut types: Vec<codec::DataType> = Vec::new();
    'stream: for part in stream.chunks(chunk) {
        framer.push(part);
        loop {
            let (kind, payload) = match framer.next_packet() {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(_) => break 'stream,
            };
            assert!(payload.len() + codec::HEADER_LEN <= u16::MAX as usize);
            let _ = codec::decode_client(kind, &payload);
            let Ok(packet) = codec::decode_server(kind, &payload) else {
                continue;
            };
            match &packet {
                codec::ServerPacket::SetupOutputsReply { types: names, .. } => {
                    if let Ok(t) = codec::parse_types(names) {
                        assert_eq!(t.len(), names.len());
                        types = t;
                    }
                }
                codec::ServerPacket::Data { payload, .. } => {
                    if let Ok(values) = codec::decode_values(payload, &types) {
                        assert_eq!(values.len(), types.len());
                        assert_eq!(codec::encode_values(&values).len(), payload.len());
                    }
                }
                _ => {}
            }
            let bytes = codec::encode_server(&packet).expect("a decoded packet encodes");
            let again = codec::decode_server(bytes[2], &bytes[codec::HEADER_LEN..])
                .expect("an encoded packet decodes");
            // Text is cut to 255 bytes on encoding; lossy UTF-8 decoding can make it longer.
            let long_text = matches!(&packet, codec::ServerPacket::TextMessage { message, source, .. }
                if message.len() > 255 || source.len() > 255);
            if !long_text {
                assert_eq!(again, packet, "server packet round trip");
            }
        }
        assert!(
            framer.pending() < u16::MAX as usize,
            "framer holds a whole packet"
        );
    }
    primary_stream(chunk, stream);
}

/// The same bytes as a primary-interface stream (4-byte lengths): every message is
/// split into sub-packages, and a decoded KinematicsInfo must encode and decode back.
fn primary_stream(chunk: usize, stream: &[u8]) {
    use crate::hardware::ur::primary;
    let mut framer = primary::Framer::new();
    'stream: for part in stream.chunks(chunk) {
        framer.push(part);
        loop {
            let (kind, payload) = match framer.next_message() {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(_) => break 'stream,
            };
            if let Ok(Some(info)) = primary::kinematics_in_message(kind, &payload) {
                let body = primary::encode_kinematics_info(&info);
                assert_eq!(primary::parse_kinematics_info(&body), Ok(info));
            }
        }
        assert!(
            framer.pending() <= primary::MAX_MESSAGE_LEN,
            "framer holds a whole message"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn harnesses_accept_empty_and_tiny_inputs() {
        for data in [&b""[..], b"\0", b"\xff\xd8\xff", b"[robot]\n", b"{}"] {
            detect_image(data);
            detect_gray(data);
            dataset(data);
            config(data);
            rtde(data);
        }
    }

    #[test]
    fn rtde_harness_decodes_a_recipe_and_its_data() {
        use codec::{ServerPacket, Value, encode_server, encode_values};
        let mut stream = vec![7u8];
        stream.extend(
            encode_server(&ServerPacket::SetupOutputsReply {
                recipe_id: 1,
                types: vec!["DOUBLE".into(), "VECTOR6D".into()],
            })
            .unwrap(),
        );
        let payload = encode_values(&[Value::Double(1.5), Value::Vector6d([0.5; 6])]);
        stream.extend(
            encode_server(&ServerPacket::Data {
                recipe_id: 1,
                payload,
            })
            .unwrap(),
        );
        rtde(&stream);
    }
}
