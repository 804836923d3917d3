//! The short fuzzing regression run of CI: every committed corpus file, seed and fixed
//! crash reproducer under `fuzz/` goes through the same harness as its cargo-fuzz target
//! (`armcal::fuzzing`), on stable Rust. See RELIABILITY.md, "Fuzzing".
//!
//! `cargo test --test calib -- --ignored write_seeds` regenerates `fuzz/seeds/`
//! from the test images and the library's own encoders.

use std::path::{Path, PathBuf};

/// A harness of `armcal::fuzzing`.
type Harness = fn(&[u8]);

/// Each target's name (a directory under `fuzz/corpus`, `fuzz/seeds` and
/// `fuzz/regressions`) and its harness.
const TARGETS: [(&str, Harness); 5] = [
    ("detect_image", armcal::fuzzing::detect_image),
    ("detect_gray", armcal::fuzzing::detect_gray),
    ("dataset", armcal::fuzzing::dataset),
    ("config", armcal::fuzzing::config),
    ("rtde", armcal::fuzzing::rtde),
];

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("readable directory entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

/// Replays every input of `target`; returns how many there were.
fn replay(target: &str, harness: Harness) -> usize {
    let mut n = 0;
    for kind in ["seeds", "corpus", "regressions"] {
        for file in files_in(&fuzz_dir().join(kind).join(target)) {
            let bytes = std::fs::read(&file).expect("readable corpus file");
            let run = std::panic::catch_unwind(|| harness(&bytes));
            assert!(run.is_ok(), "{target}: {} panics", file.display());
            n += 1;
        }
    }
    n
}

#[test]
fn every_committed_input_replays_without_panic() {
    for (target, harness) in TARGETS {
        let n = replay(target, harness);
        // A missing or emptied corpus would make this test pass vacuously.
        assert!(n >= 5, "{target}: only {n} inputs under fuzz/");
    }
}

#[test]
fn every_target_has_seeds_and_a_minimised_corpus() {
    for (target, _) in TARGETS {
        let seeds = files_in(&fuzz_dir().join("seeds").join(target)).len();
        let corpus = files_in(&fuzz_dir().join("corpus").join(target));
        assert!(seeds >= 2, "{target}: {seeds} seeds");
        assert!(!corpus.is_empty(), "{target}: empty corpus");
        assert!(corpus.len() <= 1000, "{target}: {} files", corpus.len());
        let bytes: u64 = corpus
            .iter()
            .map(|f| f.metadata().expect("stat").len())
            .sum();
        assert!(bytes <= 4 << 20, "{target}: corpus of {bytes} bytes");
    }
}

/// The seeds reach the deep end of the detector: a harness fed only inputs that fail
/// early would fuzz the decoder alone.
#[test]
fn image_seeds_hold_a_detectable_board() {
    use armcal::vision::{BoardSize, DetectOptions, decode_image, detect_chessboard_dynamic};
    let size = BoardSize { cols: 9, rows: 6 };
    for name in ["board_9x6.png", "board_9x6_16bit.png", "left01_320.png"] {
        let bytes = std::fs::read(fuzz_dir().join("seeds/detect_image").join(name)).unwrap();
        let img = decode_image(&bytes, armcal::fuzzing::MAX_PIXELS).unwrap();
        let det = detect_chessboard_dynamic(&img, size, &DetectOptions::default()).unwrap();
        assert!(det.found, "{name}: no board found");
    }
}

/// Seed generator (run by hand): writes `fuzz/seeds/<target>/`.
#[test]
#[ignore = "writes fuzz/seeds; run by hand when the seeds change"]
fn write_seeds() {
    use armcal::hardware::ur::rtde::codec::{
        ClientPacket, ServerPacket, Value, encode_client, encode_server, encode_values, level,
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let write = |target: &str, name: &str, bytes: &[u8]| {
        let dir = fuzz_dir().join("seeds").join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    };
    let encode = |img: &image::DynamicImage, format: image::ImageFormat| {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    };

    // Images: a sample photo at half size, a rendered board, and odd encodings.
    let photo = image::open(root.join("tests/data/opencv_left/left01.jpg")).unwrap();
    let small = photo.resize(320, 240, image::imageops::FilterType::Triangle);
    let board = synthetic_board(10, 7, 12, 10);
    let jpeg = encode(&small, image::ImageFormat::Jpeg);
    write("detect_image", "left01_320.jpg", &jpeg);
    write(
        "detect_image",
        "left01_320_truncated.jpg",
        &jpeg[..jpeg.len() / 2],
    );
    write(
        "detect_image",
        "left01_320.png",
        &encode(&small, image::ImageFormat::Png),
    );
    let board_img = image::DynamicImage::ImageLuma8(board.clone());
    let board_png = encode(&board_img, image::ImageFormat::Png);
    write("detect_image", "board_9x6.png", &board_png);
    write(
        "detect_image",
        "board_9x6_truncated.png",
        &board_png[..board_png.len() * 2 / 3],
    );
    write(
        "detect_image",
        "board_9x6_rgba.png",
        &encode(
            &image::DynamicImage::ImageRgba8(board_img.to_rgba8()),
            image::ImageFormat::Png,
        ),
    );
    write(
        "detect_image",
        "board_9x6_16bit.png",
        &encode(
            &image::DynamicImage::ImageLuma16(board_img.to_luma16()),
            image::ImageFormat::Png,
        ),
    );
    write(
        "detect_image",
        "board_9x6.jpg",
        &encode(&board_img, image::ImageFormat::Jpeg),
    );

    // Raw grey frames: header (w, h as u16 LE, cols, rows, flags) and pixels.
    let raw = |w: u32, h: u32, cols: u8, rows: u8, flags: u8, px: &[u8]| {
        let mut v = Vec::new();
        v.extend_from_slice(&(w as u16).to_le_bytes());
        v.extend_from_slice(&(h as u16).to_le_bytes());
        v.extend_from_slice(&[cols, rows, flags]);
        v.extend_from_slice(px);
        v
    };
    let (bw, bh) = board.dimensions();
    write(
        "detect_gray",
        "board_9x6_refine",
        &raw(bw, bh, 9, 6, 1, board.as_raw()),
    );
    write(
        "detect_gray",
        "board_9x6_gate_small_dim",
        &raw(bw, bh, 9, 6, 1 | 2 | 4, board.as_raw()),
    );
    write(
        "detect_gray",
        "board_9x6_truncated",
        &raw(
            bw,
            bh,
            9,
            6,
            1 | 8,
            &board.as_raw()[..board.as_raw().len() / 2],
        ),
    );
    let small_grey = small.to_luma8();
    write(
        "detect_gray",
        "left01_320",
        &raw(320, 240, 9, 6, 1, small_grey.as_raw()),
    );
    write(
        "detect_gray",
        "board_4x3",
        &raw(60, 48, 4, 3, 0, synthetic_board(5, 4, 10, 5).as_raw()),
    );

    // Datasets: the documented shape (docs/formats.md), with joints, and with flange poses, corners and depth.
    let mut corners = Vec::new();
    for r in 0..3 {
        for c in 0..4 {
            corners.push(format!("[{}.5, {}.25]", 100 + 30 * c, 80 + 30 * r));
        }
    }
    let ds_joints = r#"{"format":"armcal-dataset/1","robot":"panda","board":{"cols":9,"rows":6,"square_mm":25.0},"camera":{"width":1920,"height":1080},"captures":[{"id":"p0-000","placement":0,"split":"train","joints":[0.0,-0.785,0.0,-2.356,0.0,1.571,0.785],"image":"images/p0-000.png","depth":null},{"id":"p1-000","placement":1,"split":"test","joints":[0.1,-0.7,0.0,-2.3,0.0,1.6,0.8],"image":"images/p1-000.png","depth":null}]}"#;
    write("dataset", "joints.json", ds_joints.as_bytes());
    let ds_flange = format!(
        r#"{{"format":"armcal-dataset/1","robot":"ur5e","board":{{"cols":4,"rows":3,"square_mm":30.0}},"camera":{{"width":640,"height":480}},"captures":[{{"id":"a","placement":0,"split":"train","flange_pose":[[1,0,0,0.4],[0,1,0,0.1],[0,0,1,0.5],[0,0,0,1]],"image":"a.png","depth":"a.depth.png","corners":[{}]}}]}}"#,
        corners.join(",")
    );
    write("dataset", "flange_corners.json", ds_flange.as_bytes());

    // Configurations: the example file and a UR cell.
    write(
        "config",
        "armcal.example.toml",
        &std::fs::read(root.join("config/armcal.example.toml")).unwrap(),
    );
    write(
        "config",
        "ur.toml",
        b"[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nmodel = \"ur5e\"\nspeed_fraction = 0.1\n\n[camera]\nkind = \"replay\"\npath = \"frames\"\n\n[server]\nlisten = \"127.0.0.1:8080\"\n\n[schedules]\nwebhook_url = \"http://mes.local:8000/armcal\"\n",
    );

    // RTDE: a controller's session (replies, a recipe, data, text) and a client's.
    let types = ["DOUBLE", "VECTOR6D", "INT32", "UINT32", "BOOL", "UINT64"];
    let values = [
        Value::Double(12.5),
        Value::Vector6d([0.1, -1.5, 1.2, -1.2, -1.57, 0.0]),
        Value::Int32(7),
        Value::Uint32(1),
        Value::Bool(true),
        Value::Uint64(1 << 40),
    ];
    let server = [
        ServerPacket::ProtocolVersionAccepted(true),
        ServerPacket::ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 2,
            build: 1234,
        },
        ServerPacket::SetupOutputsReply {
            recipe_id: 1,
            types: types.iter().map(|t| t.to_string()).collect(),
        },
        ServerPacket::StartAccepted(true),
        ServerPacket::Data {
            recipe_id: 1,
            payload: encode_values(&values),
        },
        ServerPacket::TextMessage {
            message: "protective stop".into(),
            source: "controller".into(),
            level: level::WARNING,
        },
        ServerPacket::SetupInputsReply {
            recipe_id: 2,
            types: vec!["IN_USE".into(), "NOT_FOUND".into()],
        },
        ServerPacket::PauseAccepted(true),
    ];
    let mut stream = vec![63u8];
    for p in &server {
        stream.extend(encode_server(p).unwrap());
    }
    write("rtde", "server_session", &stream);
    stream[0] = 0;
    write("rtde", "server_session_bytewise", &stream);
    let client = [
        ClientPacket::RequestProtocolVersion(2),
        ClientPacket::GetControllerVersion,
        ClientPacket::SetupOutputs {
            frequency: 125.0,
            variables: vec!["timestamp".into(), "actual_q".into()],
        },
        ClientPacket::SetupInputs {
            variables: vec!["input_int_register_0".into()],
        },
        ClientPacket::Start,
        ClientPacket::Data {
            recipe_id: 2,
            payload: encode_values(&[Value::Int32(3)]),
        },
        ClientPacket::TextMessage {
            message: "hello".into(),
            source: "armcal".into(),
            level: level::INFO,
        },
        ClientPacket::Pause,
    ];
    let mut stream = vec![255u8];
    for p in &client {
        stream.extend(encode_client(p).unwrap());
    }
    write("rtde", "client_session", &stream);

    // The primary interface through the same target: a robot message, then a robot
    // state with an unknown sub-package and KinematicsInfo (chunk byte first).
    use armcal::hardware::ur::primary;
    let info = primary::KinematicsInfo {
        checksum: [1, 2, 3, 4, 5, 6],
        dh_theta: [2e-5, -0.32, 0.667, -0.347, 4e-5, -1e-5],
        dh_a: [2e-4, -0.407, -0.390, 4e-5, 1e-4, 0.0],
        dh_d: [0.1626, 27.6, -44.3, 16.85, 0.0997, 0.0998],
        dh_alpha: [1.5711, 7e-4, 4e-3, 1.5706, -1.5705, 0.0],
        calibration_status: 2,
    };
    let mut state = primary::encode_sub_package(0, &[0; 46]);
    state.extend(primary::encode_sub_package(
        primary::KINEMATICS_INFO,
        &primary::encode_kinematics_info(&info),
    ));
    let mut stream = vec![63u8];
    stream.extend(primary::encode_message(primary::ROBOT_MESSAGE, &[0; 16]));
    stream.extend(primary::encode_message(primary::ROBOT_STATE, &state));
    write("rtde", "primary_robot_state", &stream);
}

/// A chessboard of `sq_cols x sq_rows` squares of `px` pixels with a white `margin`.
fn synthetic_board(sq_cols: u32, sq_rows: u32, px: u32, margin: u32) -> image::GrayImage {
    let (w, h) = (sq_cols * px + 2 * margin, sq_rows * px + 2 * margin);
    image::GrayImage::from_fn(w, h, |x, y| {
        let inside = x >= margin && y >= margin && x < w - margin && y < h - margin;
        let dark = inside && ((x - margin) / px + (y - margin) / px).is_multiple_of(2);
        image::Luma([if dark { 30 } else { 220 }])
    })
}
