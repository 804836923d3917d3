//! `armcal detect`: chessboard corners in images, as a table, JSON lines or overlays.

use super::hint;
use armcal::vision::{
    BoardSize, DetectOptions, Detection, decode_image, detect_chessboard_dynamic,
};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct DetectArgs {
    /// Images to search.
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Board size in inner corners, COLSxROWS (e.g. 7x5).
    #[arg(long)]
    board: String,
    /// Print one JSON object per image.
    #[arg(long)]
    json: bool,
    /// Write PNG overlays with the corners and their order into this directory.
    #[arg(long)]
    overlay: Option<PathBuf>,
}

/// Parses `COLSxROWS`.
pub fn parse_board(s: &str) -> anyhow::Result<BoardSize> {
    let bad = || {
        hint(
            anyhow::anyhow!("board size '{s}' is not COLSxROWS"),
            "give inner corners, e.g. --board 7x5 for a board of 8x6 squares",
        )
    };
    let (c, r) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let cols: usize = c.trim().parse().map_err(|_| bad())?;
    let rows: usize = r.trim().parse().map_err(|_| bad())?;
    if cols < 2 || rows < 2 {
        return Err(hint(
            anyhow::anyhow!("board size {cols}x{rows} is too small"),
            "a board needs at least 2x2 inner corners",
        ));
    }
    Ok(BoardSize { cols, rows })
}

fn detect_path(path: &Path, size: BoardSize) -> anyhow::Result<(Detection, image::DynamicImage)> {
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let opts = DetectOptions::default();
    let img = decode_image(&bytes, opts.max_pixels)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let det = detect_chessboard_dynamic(&img, size, &opts)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok((det, img))
}

/// Detects a board in an image file; `Ok(None)` when no complete board is found.
pub fn detect_file(path: &Path, cols: usize, rows: usize) -> anyhow::Result<Option<Vec<[f64; 2]>>> {
    let (det, _) = detect_path(path, BoardSize { cols, rows })?;
    Ok(det.found.then_some(det.corners))
}

pub fn run(a: DetectArgs) -> anyhow::Result<()> {
    let size = parse_board(&a.board)?;
    if let Some(dir) = &a.overlay {
        std::fs::create_dir_all(dir).map_err(|e| {
            hint(
                anyhow::anyhow!("{}: {e}", dir.display()),
                "--overlay needs a writable directory",
            )
        })?;
    }
    if !a.json {
        println!(
            "{:<40} {:>6} {:>8} {:>9}",
            "image", "found", "corners", "ms"
        );
    }
    let mut failures = 0;
    for path in &a.images {
        match detect_path(path, size) {
            Ok((det, img)) => {
                if a.json {
                    let v = serde_json::json!({"image": path, "found": det.found, "corners": det.corners, "ms": det.elapsed_ms, "symmetric_180": det.symmetric_180});
                    println!("{v}");
                } else {
                    println!(
                        "{:<40} {:>6} {:>8} {:>9.2}",
                        path.display().to_string(),
                        det.found,
                        det.corners.len(),
                        det.elapsed_ms
                    );
                }
                if let Some(dir) = &a.overlay {
                    let name = path
                        .file_stem()
                        .map(|s| s.to_string_lossy().to_string())
                        .unwrap_or_else(|| "image".into());
                    let out = dir.join(format!("{name}.overlay.png"));
                    armcal::vision::draw_corners(&img, &det.corners, size.cols)
                        .save(&out)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
                }
            }
            Err(e) => {
                failures += 1;
                if a.json {
                    println!(
                        "{}",
                        serde_json::json!({"image": path, "found": false, "corners": [], "ms": 0.0, "error": e.to_string()})
                    );
                } else {
                    eprintln!("error: {e}");
                }
            }
        }
    }
    if failures > 0 && failures == a.images.len() {
        return Err(hint(
            anyhow::anyhow!("no image could be read"),
            "pass PNG or JPEG files",
        ));
    }
    Ok(())
}
