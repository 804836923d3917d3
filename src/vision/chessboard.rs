//! Public chessboard detection API: input checks, image preparation, corner order.
//!
//! Corner order (reproduces OpenCV `findChessboardCorners` on the 13 OpenCV sample photos and
//! on their mirrored and 180-degree-rotated copies, checked with opencv-python 5.1):
//! corners are listed row by row, `cols` corners per row. Of the lattice orders with `cols`
//! corners per row, the one chosen has
//! 1. positive handedness in the image (x right, y down): `cross(P[0][cols-1] - P[0][0],
//!    P[rows-1][0] - P[0][0]) > 0`, i.e. going along the first row and then down the rows is a
//!    clockwise turn on screen (true for a board seen from its printed side), and
//! 2. a dark (black) square diagonally inside the first corner, i.e. the square between
//!    corners 0, 1, cols and cols + 1 is darker than its corners.
//!
//! When `cols` and `rows` have different parity these two rules give one order. When both
//! are odd or both even, the 180-degree rotation of the order satisfies them too
//! (`Detection::symmetric_180`); we then pick the order whose first corner has the smaller
//! `x + y` (visually top-left). Square boards (`cols == rows`) with both even also admit the
//! 90-degree turns; the same tie-break applies.

use super::VisionError;
use super::grid::{Grid, GridParams, cell_sign, find_grid};
use super::saddle::{Candidate, candidates, chess_response};
use super::subpix::{SubpixOptions, refine_one};
use image::{DynamicImage, GrayImage};
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Chessboard size in INNER corners (a board of 10 x 7 squares has 9 x 6 inner corners).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BoardSize {
    /// Inner corners per row (OpenCV `patternSize.width`).
    pub cols: usize,
    /// Number of inner-corner rows (OpenCV `patternSize.height`).
    pub rows: usize,
}

/// Tunables of [`detect_chessboard`]. `Default` is tuned on real and synthetic images.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectOptions {
    /// Images are box-downscaled by an integer factor until the long side is at most this
    /// many pixels before corner search (refinement is always at full resolution). Smaller
    /// is faster but squares must stay at least ~8 px wide at the working scale. Range 64..=16384.
    pub detect_max_dim: usize,
    /// Images with more pixels than this are rejected with [`VisionError::ImageTooLarge`].
    pub max_pixels: u64,
    /// At most this many strongest corner candidates are considered (bounds the search).
    pub max_candidates: usize,
    /// Candidates need a ChESS response above this at the working scale. An ideal X-junction
    /// of contrast C grey levels responds about 8 C, so the default 32 ignores junctions of
    /// less than ~4 grey levels (sensor noise, JPEG blocks).
    pub min_response: f32,
    /// Minimum contrast (grey levels, 0-255) between a square's centre and its corners.
    pub min_cell_contrast: f32,
    /// A corner added while growing must respond at least this fraction of the grid median.
    pub min_relative_response: f32,
    /// Soft wall-clock budget for the grid search in milliseconds; the search gives up (not
    /// found) after it. Total time may exceed it by the fixed per-image cost.
    pub time_budget_ms: f64,
    /// Run sub-pixel refinement on the detected corners.
    pub refine: bool,
    /// Per-corner refinement half window = this fraction of the perpendicular distance
    /// (full-resolution pixels) from the corner to the nearest parallel grid line through a
    /// neighbouring corner, clamped to `subpix_min_half_window..=subpix_max_half_window`.
    /// Small windows avoid the edges of neighbouring squares and lens curvature on small or
    /// foreshortened squares (where OpenCV's fixed 11 px window slides along edges).
    pub subpix_window_fraction: f64,
    /// A second refinement with this (larger) fraction is run where it gives a larger window,
    /// and per corner the result with the lower uncertainty ([`Detection::quality`]) is kept:
    /// large windows average noise and blur better, small ones are safer on real photos.
    /// 0 disables the second pass.
    pub subpix_window_fraction_large: f64,
    /// Smallest refinement half window (pixels).
    pub subpix_min_half_window: usize,
    /// Largest refinement half window (pixels).
    pub subpix_max_half_window: usize,
    /// Passes of a [1 2 1] blur applied before refinement (2 passes ~ Gaussian sigma 1 px);
    /// reduces aliasing/noise bias of the gradients. Range 0..=8.
    pub subpix_presmooth_passes: usize,
    /// Refinement iterations.
    pub subpix_max_iterations: usize,
    /// Refinement stops when a step is smaller than this (pixels).
    pub subpix_epsilon_px: f64,
    /// Minimum-quality gate: when refinement is on and any corner's
    /// [`Detection::quality`] exceeds this (pixels), the board is reported not found.
    /// Default `f64::INFINITY` (off; a failed refinement then keeps the unrefined corner).
    /// The OpenCV sample photos measure 0.15..0.25 px; 0.5 is a safe gate for such images.
    pub max_corner_quality_px: f64,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            detect_max_dim: 1024,
            max_pixels: 100_000_000,
            max_candidates: 4000,
            min_response: 32.0,
            min_cell_contrast: 8.0,
            min_relative_response: 0.1,
            time_budget_ms: 500.0,
            refine: true,
            subpix_window_fraction: 0.35,
            subpix_window_fraction_large: 0.6,
            subpix_min_half_window: 2,
            subpix_max_half_window: 11,
            subpix_presmooth_passes: 2,
            subpix_max_iterations: 30,
            subpix_epsilon_px: 1e-3,
            max_corner_quality_px: f64::INFINITY,
        }
    }
}

/// Result of a detection.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// True when the complete board was found; then `corners.len() == cols * rows`.
    pub found: bool,
    /// Corner positions in input-image pixels (x right, y down, pixel centres at integer
    /// coordinates), row by row, `cols` per row, in OpenCV's order (see module docs).
    /// Empty when not found.
    pub corners: Vec<[f64; 2]>,
    /// Per-corner sub-pixel quality: Förstner's standard-deviation estimate of the refined
    /// position in pixels, `sqrt(trace(e / (n - 2) * A^-1))` from the gradient-orthogonality
    /// fit (`A` = weighted gradient structure tensor, `e` = weighted squared residuals, `n` =
    /// sum of weights). Lower is better. It over-estimates the true error (edge blur counts
    /// as residual): 0.15..0.25 px on the OpenCV sample photos whose corners are good to a few
    /// hundredths of a pixel; use it to rank corners or gate outliers, not as an error bar.
    /// `f64::INFINITY` when refinement failed (input position kept) or is disabled.
    pub quality: Vec<f64>,
    /// True when `cols` and `rows` are both odd or both even: then the board looks the same
    /// after a 180-degree turn and the order may start at either end.
    pub symmetric_180: bool,
    /// Wall-clock time spent in the call, milliseconds.
    pub elapsed_ms: f64,
}

fn check_options(o: &DetectOptions) -> Result<(), VisionError> {
    let bad = |field: &'static str, value: String, reason: &'static str| {
        Err(VisionError::InvalidOption {
            field,
            value,
            reason,
        })
    };
    if !(64..=16384).contains(&o.detect_max_dim) {
        return bad(
            "detect_max_dim",
            o.detect_max_dim.to_string(),
            "must be in 64..=16384",
        );
    }
    if o.max_candidates < 4 {
        return bad(
            "max_candidates",
            o.max_candidates.to_string(),
            "must be at least 4",
        );
    }
    if !o.time_budget_ms.is_finite() || o.time_budget_ms < 0.0 {
        return bad(
            "time_budget_ms",
            o.time_budget_ms.to_string(),
            "must be finite and >= 0",
        );
    }
    if !o.min_cell_contrast.is_finite()
        || !o.min_response.is_finite()
        || !o.min_relative_response.is_finite()
    {
        return bad("min_*", "non-finite".into(), "thresholds must be finite");
    }
    if !(o.subpix_window_fraction.is_finite() && o.subpix_window_fraction > 0.0) {
        return bad(
            "subpix_window_fraction",
            o.subpix_window_fraction.to_string(),
            "must be finite and > 0",
        );
    }
    if !(o.subpix_window_fraction_large.is_finite() && o.subpix_window_fraction_large >= 0.0) {
        return bad(
            "subpix_window_fraction_large",
            o.subpix_window_fraction_large.to_string(),
            "must be finite and >= 0 (0 disables)",
        );
    }
    if o.subpix_min_half_window == 0
        || o.subpix_max_half_window > 64
        || o.subpix_min_half_window > o.subpix_max_half_window
    {
        return bad(
            "subpix_min_half_window/subpix_max_half_window",
            format!("{}/{}", o.subpix_min_half_window, o.subpix_max_half_window),
            "need 1 <= min <= max <= 64",
        );
    }
    if o.max_corner_quality_px.is_nan() || o.max_corner_quality_px <= 0.0 {
        return bad(
            "max_corner_quality_px",
            o.max_corner_quality_px.to_string(),
            "must be > 0 (f64::INFINITY disables the gate)",
        );
    }
    if o.subpix_presmooth_passes > 8 {
        return bad(
            "subpix_presmooth_passes",
            o.subpix_presmooth_passes.to_string(),
            "must be in 0..=8",
        );
    }
    if !(o.subpix_epsilon_px.is_finite() && o.subpix_epsilon_px >= 0.0) {
        return bad(
            "subpix_epsilon_px",
            o.subpix_epsilon_px.to_string(),
            "must be finite and >= 0",
        );
    }
    Ok(())
}

fn check_size(size: BoardSize) -> Result<(), VisionError> {
    let e = |reason| {
        Err(VisionError::BadBoardSize {
            cols: size.cols,
            rows: size.rows,
            reason,
        })
    };
    if size.cols < 3 || size.rows < 3 {
        return e("both cols and rows must be at least 3");
    }
    if size.cols > 1000 || size.rows > 1000 {
        return e("at most 1000 corners per side are supported");
    }
    Ok(())
}

fn check_dims(w: u64, h: u64, max_pixels: u64) -> Result<(), VisionError> {
    if w == 0 || h == 0 {
        return Err(VisionError::EmptyImage {
            width: w.min(u32::MAX as u64) as u32,
            height: h.min(u32::MAX as u64) as u32,
        });
    }
    let pixels = w.saturating_mul(h);
    if pixels > max_pixels {
        return Err(VisionError::ImageTooLarge {
            width: w,
            height: h,
            pixels,
            max_pixels,
        });
    }
    Ok(())
}

/// Decodes PNG or JPEG bytes; refuses images over `max_pixels` before allocating them.
pub fn decode_image(bytes: &[u8], max_pixels: u64) -> Result<DynamicImage, VisionError> {
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| VisionError::Decode {
                message: e.to_string(),
            })
    };
    let (w, h) = reader()?
        .into_dimensions()
        .map_err(|e| VisionError::Decode {
            message: e.to_string(),
        })?;
    check_dims(w as u64, h as u64, max_pixels)?;
    let mut r = reader()?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels.saturating_mul(16).max(1 << 20));
    r.limits(limits);
    r.decode().map_err(|e| VisionError::Decode {
        message: e.to_string(),
    })
}

/// Converts any image to 8-bit grey. 8-bit colour uses the Rec. 709 luma weights of the
/// `image` crate; 16-bit and float images are converted to luma and linearly stretched so
/// that their minimum maps to 0 and maximum to 255 (so 10/12-bit data in 16-bit containers
/// keeps its contrast).
pub fn dynamic_to_gray(img: &DynamicImage) -> GrayImage {
    match img {
        DynamicImage::ImageLuma8(g) => g.clone(),
        DynamicImage::ImageLumaA8(_) | DynamicImage::ImageRgb8(_) | DynamicImage::ImageRgba8(_) => {
            img.to_luma8()
        }
        _ => {
            let f = img.to_luma32f();
            let (w, h) = f.dimensions();
            let mut lo = f32::INFINITY;
            let mut hi = f32::NEG_INFINITY;
            for p in f.pixels() {
                let v = p.0[0];
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            let scale = if hi > lo { 255.0 / (hi - lo) } else { 0.0 };
            let data: Vec<u8> = f
                .pixels()
                .map(|p| {
                    let v = p.0[0];
                    if v.is_finite() {
                        ((v - lo) * scale).round().clamp(0.0, 255.0) as u8
                    } else {
                        0
                    }
                })
                .collect();
            GrayImage::from_raw(w, h, data).unwrap_or_else(|| GrayImage::new(w, h))
        }
    }
}

/// Like [`detect_chessboard`] for any image type (colour, alpha, 16-bit, float); see
/// [`dynamic_to_gray`] for the conversion.
pub fn detect_chessboard_dynamic(
    img: &DynamicImage,
    size: BoardSize,
    opts: &DetectOptions,
) -> Result<Detection, VisionError> {
    check_dims(img.width() as u64, img.height() as u64, opts.max_pixels)?;
    check_size(size)?;
    check_options(opts)?;
    detect_chessboard(&dynamic_to_gray(img), size, opts)
}

/// Finds the complete chessboard of `size` inner corners in `img`.
///
/// Returns `Ok` with `found == false` when no complete board is visible (also for images too
/// small to hold one), and an error only for unusable input (empty or too large image, bad
/// board size, invalid options). Corners are in input pixels, OpenCV order (module docs).
pub fn detect_chessboard(
    img: &GrayImage,
    size: BoardSize,
    opts: &DetectOptions,
) -> Result<Detection, VisionError> {
    let t0 = Instant::now();
    let (w, h) = (img.width() as usize, img.height() as usize);
    check_dims(w as u64, h as u64, opts.max_pixels)?;
    check_size(size)?;
    check_options(opts)?;
    let symmetric_180 = size.cols % 2 == size.rows % 2;
    let not_found = |t0: Instant| Detection {
        found: false,
        corners: Vec::new(),
        quality: Vec::new(),
        symmetric_180,
        elapsed_ms: t0.elapsed().as_secs_f64() * 1e3,
    };
    let Some(raw) = img.as_raw().get(..w * h) else {
        return Ok(not_found(t0));
    };
    let s = w.max(h).div_ceil(opts.detect_max_dim).max(1);
    let (d, ww, wh) = downscale(raw, w, h, s);
    if ww < 24 || wh < 24 {
        return Ok(not_found(t0));
    }
    let work = blur121(&d, ww, wh);
    let resp = chess_response(&work, ww, wh);
    let cands = candidates(&resp, ww, wh, opts.min_response, opts.max_candidates);
    let params = GridParams {
        min_contrast: opts.min_cell_contrast,
        rel_response: opts.min_relative_response,
        deadline: t0 + budget(opts.time_budget_ms),
    };
    let Some(grid) = find_grid(&cands, &work, ww, wh, (size.cols, size.rows), &params) else {
        return Ok(not_found(t0));
    };
    let to_full = |c: &Candidate| {
        [
            (c.x as f64 + 0.5) * s as f64 - 0.5,
            (c.y as f64 + 0.5) * s as f64 - 0.5,
        ]
    };
    let ordered = order_grid(
        &grid,
        size,
        |i| [cands[i].x as f64, cands[i].y as f64],
        &work,
        ww,
        wh,
    );
    let Some(ordered) = ordered else {
        return Ok(not_found(t0));
    };
    let mut corners: Vec<[f64; 2]> = ordered.idx.iter().map(|&i| to_full(&cands[i])).collect();
    let quality = if opts.refine {
        let halves = adaptive_halves(&corners, size, opts.subpix_window_fraction, opts);
        let start = corners.clone();
        let mut quality = refine_many(
            img,
            &mut corners,
            &halves,
            opts.subpix_presmooth_passes,
            opts.subpix_max_iterations,
            opts.subpix_epsilon_px,
        );
        if opts.subpix_window_fraction_large > 0.0 {
            // Second, larger window where it differs; keep the lower uncertainty per corner.
            let large = adaptive_halves(&start, size, opts.subpix_window_fraction_large, opts);
            let idx: Vec<usize> = (0..corners.len())
                .filter(|&i| large[i] > halves[i])
                .collect();
            let mut c2: Vec<[f64; 2]> = idx.iter().map(|&i| start[i]).collect();
            let h2: Vec<usize> = idx.iter().map(|&i| large[i]).collect();
            let q2 = refine_many(
                img,
                &mut c2,
                &h2,
                opts.subpix_presmooth_passes,
                opts.subpix_max_iterations,
                opts.subpix_epsilon_px,
            );
            for (k, &i) in idx.iter().enumerate() {
                if q2[k] < quality[i] {
                    corners[i] = c2[k];
                    quality[i] = q2[k];
                }
            }
        }
        quality
    } else {
        vec![f64::INFINITY; corners.len()]
    };
    if opts.refine
        && quality
            .iter()
            .any(|q| q.is_nan() || *q > opts.max_corner_quality_px)
    {
        return Ok(not_found(t0));
    }
    Ok(Detection {
        found: true,
        corners,
        quality,
        symmetric_180,
        elapsed_ms: t0.elapsed().as_secs_f64() * 1e3,
    })
}

/// The time budget as a duration, capped at one day (no overflow for huge values).
fn budget(ms: f64) -> Duration {
    const DAY: Duration = Duration::from_secs(86_400);
    Duration::try_from_secs_f64(ms / 1e3)
        .unwrap_or(DAY)
        .min(DAY)
}

/// Refines corner positions in place by gradient orthogonality (see [`super::subpix`]);
/// usable on its own, e.g. on corners from another detector. Coordinates are pixels of
/// `img` with pixel centres at integers. Returns the per-corner quality in pixels (see
/// [`Detection::quality`]; `f64::INFINITY` where refinement failed and the input position
/// was kept).
pub fn refine_corners_subpixel(
    img: &GrayImage,
    corners: &mut [[f64; 2]],
    opts: &SubpixOptions,
) -> Result<Vec<f64>, VisionError> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    check_dims(w as u64, h as u64, u64::MAX)?;
    if opts.half_window == 0 || opts.half_window > 64 {
        return Err(VisionError::InvalidOption {
            field: "half_window",
            value: opts.half_window.to_string(),
            reason: "must be in 1..=64",
        });
    }
    if !(opts.epsilon_px.is_finite() && opts.epsilon_px >= 0.0) {
        return Err(VisionError::InvalidOption {
            field: "epsilon_px",
            value: opts.epsilon_px.to_string(),
            reason: "must be finite and >= 0",
        });
    }
    if opts.presmooth_passes > 8 {
        return Err(VisionError::InvalidOption {
            field: "presmooth_passes",
            value: opts.presmooth_passes.to_string(),
            reason: "must be in 0..=8",
        });
    }
    let halves = vec![opts.half_window; corners.len()];
    Ok(refine_many(
        img,
        corners,
        &halves,
        opts.presmooth_passes,
        opts.max_iterations,
        opts.epsilon_px,
    ))
}

/// Refines each corner on a local patch of `img`, smoothed by `passes` [1 2 1] blurs.
pub(super) fn refine_many(
    img: &GrayImage,
    corners: &mut [[f64; 2]],
    halves: &[usize],
    passes: usize,
    iters: usize,
    eps: f64,
) -> Vec<f64> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let raw = img.as_raw();
    let res: Vec<([f64; 2], f64)> = corners
        .par_iter()
        .zip(halves.par_iter())
        .map(|(c, &hw)| {
            if !(c[0].is_finite() && c[1].is_finite()) || w == 0 || h == 0 {
                return (*c, f64::INFINITY);
            }
            let r = (2 * hw + 4 + passes) as i64;
            let cx = (c[0].round() as i64).clamp(0, w - 1);
            let cy = (c[1].round() as i64).clamp(0, h - 1);
            let (x0, y0) = (cx - r, cy - r);
            let n = (2 * r + 1) as usize;
            let mut patch = vec![0.0f32; n * n];
            let inside = x0 >= 0 && y0 >= 0 && x0 + n as i64 <= w && y0 + n as i64 <= h;
            for (py, prow) in patch.chunks_exact_mut(n).enumerate() {
                let yy = (y0 + py as i64).clamp(0, h - 1) as usize;
                if inside {
                    let src = &raw[yy * w as usize + x0 as usize..][..n];
                    for (d, &v) in prow.iter_mut().zip(src) {
                        *d = v as f32;
                    }
                } else {
                    for (px, d) in prow.iter_mut().enumerate() {
                        let xx = (x0 + px as i64).clamp(0, w - 1) as usize;
                        *d = raw[yy * w as usize + xx] as f32;
                    }
                }
            }
            for _ in 0..passes {
                patch = blur121_seq(&patch, n, n);
            }
            let local = [c[0] - x0 as f64, c[1] - y0 as f64];
            let (q, res) = refine_one(&patch, n, n, local, hw, iters, eps);
            ([q[0] + x0 as f64, q[1] + y0 as f64], res)
        })
        .collect();
    for (c, r) in corners.iter_mut().zip(&res) {
        *c = r.0;
    }
    res.into_iter().map(|r| r.1).collect()
}

/// Half window per corner: `fraction` x the perpendicular distance to the nearest parallel
/// grid line through a neighbouring corner, clamped to the option range.
fn adaptive_halves(
    corners: &[[f64; 2]],
    size: BoardSize,
    fraction: f64,
    o: &DetectOptions,
) -> Vec<usize> {
    let at = |r: usize, c: usize| corners[r * size.cols + c];
    let sub = |a: [f64; 2], b: [f64; 2]| [a[0] - b[0], a[1] - b[1]];
    let norm = |v: [f64; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
    let mut out = Vec::with_capacity(corners.len());
    for r in 0..size.rows {
        for c in 0..size.cols {
            let p = at(r, c);
            let mut dcs = Vec::with_capacity(2);
            let mut drs = Vec::with_capacity(2);
            if c > 0 {
                dcs.push(sub(at(r, c - 1), p));
            }
            if c + 1 < size.cols {
                dcs.push(sub(at(r, c + 1), p));
            }
            if r > 0 {
                drs.push(sub(at(r - 1, c), p));
            }
            if r + 1 < size.rows {
                drs.push(sub(at(r + 1, c), p));
            }
            // Perpendicular distance from the corner to the neighbouring parallel grid lines.
            let mut m = f64::INFINITY;
            for dc in &dcs {
                for dr in &drs {
                    let cr = (dc[0] * dr[1] - dc[1] * dr[0]).abs();
                    m = m.min(cr / norm(*dc)).min(cr / norm(*dr));
                }
            }
            let hw = (fraction * m).floor();
            let hw = if hw.is_finite() {
                hw as usize
            } else {
                o.subpix_max_half_window
            };
            out.push(hw.clamp(o.subpix_min_half_window, o.subpix_max_half_window));
        }
    }
    out
}

/// Picks OpenCV's order among the lattice symmetries (module docs).
fn order_grid(
    g: &Grid,
    size: BoardSize,
    pos: impl Fn(usize) -> [f64; 2],
    work: &[f32],
    w: usize,
    h: usize,
) -> Option<Grid> {
    let mut bases = Vec::new();
    if g.cols == size.cols && g.rows == size.rows {
        bases.push(g.clone());
    }
    if g.rows == size.cols && g.cols == size.rows {
        bases.push(g.transposed());
    }
    let mut options = Vec::new();
    for b in bases {
        let fr = b.flipped_rows();
        let fc = b.flipped_cols();
        let both = fr.flipped_cols();
        options.extend([b, fr, fc, both]);
    }
    let mut best: Option<(bool, f64, Grid)> = None;
    for o in options {
        let p00 = pos(o.idx[0]);
        let p0c = pos(o.idx[o.cols - 1]);
        let pr0 = pos(o.idx[(o.rows - 1) * o.cols]);
        let a = [p0c[0] - p00[0], p0c[1] - p00[1]];
        let b = [pr0[0] - p00[0], pr0[1] - p00[1]];
        if a[0] * b[1] - a[1] * b[0] <= 0.0 {
            continue;
        }
        let q = [
            pos(o.idx[0]),
            pos(o.idx[1]),
            pos(o.idx[o.cols + 1]),
            pos(o.idx[o.cols]),
        ];
        let qf = q.map(|p| [p[0] as f32, p[1] as f32]);
        let dark = cell_sign(work, w, h, qf) < 0.0;
        let key = p00[0] + p00[1];
        let better = match &best {
            None => true,
            Some((bd, bk, _)) => (dark && !bd) || (dark == *bd && key < *bk),
        };
        if better {
            best = Some((dark, key, o));
        }
    }
    best.map(|b| b.2)
}

/// Horizontal [1 2 1] / 4 pass over one row with edge replication.
#[inline]
fn blur_row(s: &[f32], out: &mut [f32]) {
    let w = s.len();
    if w == 1 {
        out[0] = s[0];
        return;
    }
    out[0] = 0.75 * s[0] + 0.25 * s[1];
    out[w - 1] = 0.75 * s[w - 1] + 0.25 * s[w - 2];
    for (o, t) in out[1..w - 1].iter_mut().zip(s.windows(3)) {
        *o = 0.25 * (t[0] + t[2]) + 0.5 * t[1];
    }
}

/// Vertical [1 2 1] / 4 pass for output row `y` with edge replication.
#[inline]
fn blur_col(tmp: &[f32], w: usize, h: usize, y: usize, out: &mut [f32]) {
    let u = &tmp[y.saturating_sub(1) * w..][..w];
    let c = &tmp[y * w..][..w];
    let d = &tmp[(y + 1).min(h - 1) * w..][..w];
    for (((o, a), b), e) in out.iter_mut().zip(u).zip(c).zip(d) {
        *o = 0.25 * (a + e) + 0.5 * b;
    }
}

/// Separable [1 2 1] / 4 blur with edge replication (rows in parallel).
pub(super) fn blur121(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    if w == 0 || h == 0 || src.len() != w * h {
        return src.to_vec();
    }
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w)
        .zip(src.par_chunks(w))
        .for_each(|(row, s)| blur_row(s, row));
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w)
        .enumerate()
        .for_each(|(y, row)| blur_col(&tmp, w, h, y, row));
    out
}

/// Sequential [1 2 1] / 4 blur for small patches (edge replication).
fn blur121_seq(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    if w == 0 || h == 0 || src.len() != w * h {
        return src.to_vec();
    }
    let mut tmp = vec![0.0f32; w * h];
    for (row, s) in tmp.chunks_exact_mut(w).zip(src.chunks_exact(w)) {
        blur_row(s, row);
    }
    let mut out = vec![0.0f32; w * h];
    for (y, row) in out.chunks_exact_mut(w).enumerate() {
        blur_col(&tmp, w, h, y, row);
    }
    out
}

/// Box downscale by integer factor `s` to f32 (partial blocks at the right/bottom are dropped).
pub(super) fn downscale(src: &[u8], w: usize, h: usize, s: usize) -> (Vec<f32>, usize, usize) {
    if s <= 1 {
        return (src.iter().map(|&v| v as f32).collect(), w, h);
    }
    let dw = w / s;
    let dh = h / s;
    let mut out = vec![0.0f32; dw * dh];
    if dw == 0 || dh == 0 {
        return (out, dw, dh);
    }
    let inv = 1.0 / (s * s) as f32;
    out.par_chunks_mut(dw).enumerate().for_each(|(y, row)| {
        let mut acc = vec![0u32; dw];
        for yy in y * s..(y + 1) * s {
            let r = &src[yy * w..yy * w + dw * s];
            if s == 2 {
                for (a, c) in acc.iter_mut().zip(r.chunks_exact(2)) {
                    *a += c[0] as u32 + c[1] as u32;
                }
            } else {
                for (a, c) in acc.iter_mut().zip(r.chunks_exact(s)) {
                    *a += c.iter().map(|&v| v as u32).sum::<u32>();
                }
            }
        }
        for (o, a) in row.iter_mut().zip(&acc) {
            *o = *a as f32 * inv;
        }
    });
    (out, dw, dh)
}
