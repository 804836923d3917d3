//! Release benchmark of the chessboard detector (figures for the docs / issue).
//!
//! Usage: `cargo run --release --example detect_bench -- --bench [out_dir]` (as a
//! `harness = false` bench: `cargo bench --bench detect_bench -- [out_dir]`; cargo passes
//! `--bench`). Renders a 1920x1080 board, a 1920x1080 uniform-noise frame and a 640x480 board
//! (deterministic), takes the photo `left01.jpg` upscaled to 1920x1080, the OpenCV sample
//! photos and the negatives, and prints the median and minimum `detect_chessboard` time of
//! 31 (1080p) or 51 runs each. Without `--bench` (e.g. under `cargo test --all-targets`) every
//! frame runs once, as a smoke test. With `out_dir`, the generated frames are written there
//! as PNG so the same pixels can be timed with OpenCV.
#[path = "../tests/common/vision/render.rs"]
mod render;
use armcal::vision::*;
use std::time::Instant;

/// (median ms, min ms, found) over `n` runs.
fn median_ms(n: usize, mut f: impl FnMut() -> bool) -> (f64, f64, bool) {
    let mut t = Vec::with_capacity(n);
    let mut found = false;
    for _ in 0..n {
        let s = Instant::now();
        found = f();
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    (t[n / 2], t[0], found)
}

fn noise_frame(w: u32, h: u32, seed: u64) -> image::GrayImage {
    let mut s = seed;
    image::GrayImage::from_fn(w, h, |_, _| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        image::Luma([(s >> 56) as u8])
    })
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let out = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let opts = DetectOptions::default();
    let board = BoardSize { cols: 9, rows: 6 };
    let hd = render::Scene {
        width: 1920,
        height: 1080,
        square_px: 95.0,
        focal: 1800.0,
        tilt_y_deg: 30.0,
        tilt_x_deg: 10.0,
        roll_deg: 5.0,
        blur_sigma: 1.0,
        noise_sigma: 2.0,
        ss: 3,
        ..Default::default()
    };
    let vga = render::Scene {
        tilt_y_deg: 25.0,
        blur_sigma: 0.8,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let mut frames: Vec<(String, image::GrayImage)> = Vec::new();
    for (name, s) in [("board_1080p", &hd), ("board_640x480", &vga)] {
        let px = render::render(s);
        let img = image::GrayImage::from_raw(s.width as u32, s.height as u32, px).expect("size");
        frames.push((name.into(), img));
    }
    frames.push(("noise_1080p".into(), noise_frame(1920, 1080, 7)));
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");
    let photo = std::fs::read(format!("{data}/opencv_left/left01.jpg")).expect("read left01");
    let photo = dynamic_to_gray(&decode_image(&photo, 1 << 26).expect("decode left01"));
    let up = image::imageops::resize(&photo, 1920, 1080, image::imageops::FilterType::Triangle);
    frames.push(("left01_upscaled_1080p".into(), up));
    for sub in ["opencv_left", "negatives"] {
        let mut names: Vec<_> = std::fs::read_dir(format!("{data}/{sub}"))
            .expect("data dir")
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "jpg" || x == "png"))
            .collect();
        names.sort();
        for p in names {
            let bytes = std::fs::read(&p).expect("read");
            let img = dynamic_to_gray(&decode_image(&bytes, 1 << 30).expect("decode"));
            frames.push((
                format!(
                    "{sub}/{}",
                    p.file_name().and_then(|n| n.to_str()).unwrap_or("?")
                ),
                img,
            ));
        }
    }
    println!("threads: {}", rayon::current_num_threads());
    for (name, img) in &frames {
        let n = match (full, img.width() > 1000) {
            (false, _) => 1,
            (true, true) => 31,
            (true, false) => 51,
        };
        let (ms, min, found) = median_ms(n, || {
            detect_chessboard(img, board, &opts)
                .map(|d| d.found)
                .unwrap_or(false)
        });
        println!(
            "{name:45} {}x{} found={found} median_ms={ms:.2} min_ms={min:.2}",
            img.width(),
            img.height()
        );
        if let Some(o) = out.as_ref().filter(|_| !name.contains('/')) {
            std::fs::create_dir_all(o).expect("mkdir");
            img.save(format!("{o}/{name}.png")).expect("save");
        }
    }
}
