//! Sub-pixel corner refinement by gradient orthogonality (Förstner; OpenCV `cornerSubPix`).
//!
//! Algorithm: at an ideal corner `q`, every image gradient `g(p)` in a window around `q` is
//! orthogonal to `p - q` (pixels on an edge through `q` have gradients normal to the edge,
//! flat pixels have no gradient). Each iteration resamples a `(2h + 3)^2` patch centred on
//! the current estimate by bilinear interpolation, takes central-difference gradients and
//! solves the 2x2 normal equations `sum w g g^T q = sum w g g^T p` with Gaussian weights
//! `w = exp(-(dx^2 + dy^2) / h^2)`, until the step is below `epsilon_px` or
//! `max_iterations` is reached. A corner that moves more than `h` px from its start, or whose
//! system is singular (flat window), keeps its input position and gets an infinite residual.
//!
//! Invariants: coordinates are pixels with pixel centres at integers (OpenCV convention);
//! samples outside the image are clamped to the nearest edge pixel; no input panics.

/// Parameters of [`refine_corners_subpixel`](super::refine_corners_subpixel).
#[derive(Clone, Debug, PartialEq)]
pub struct SubpixOptions {
    /// Half size `h` of the square search window in pixels (the window is `2h + 1` wide),
    /// like OpenCV's `winSize`. Keep it below about 0.4 x the distance to the nearest other
    /// corner, or edges of neighbouring squares bias the result. Valid range 1..=64.
    pub half_window: usize,
    /// Maximum number of iterations (OpenCV default in calibration samples: 30).
    pub max_iterations: usize,
    /// Stop when an iteration moves the corner by less than this (pixels).
    pub epsilon_px: f64,
    /// Passes of a [1 2 1] blur applied to a local patch before refinement (2 passes is about
    /// a Gaussian of sigma 1 px); reduces the bias from aliased edges and noise. Range 0..=8.
    pub presmooth_passes: usize,
}

impl Default for SubpixOptions {
    fn default() -> Self {
        Self {
            half_window: 5,
            max_iterations: 30,
            epsilon_px: 1e-3,
            presmooth_passes: 2,
        }
    }
}

/// Bilinear sample of a row-major image with edge clamping.
#[inline]
pub(crate) fn bilinear(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
    let xm = (w - 1) as f64;
    let ym = (h - 1) as f64;
    let x = x.clamp(0.0, xm);
    let y = y.clamp(0.0, ym);
    let x0 = x.floor() as usize;
    let y0 = y.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (x - x0 as f64) as f32;
    let fy = (y - y0 as f64) as f32;
    let a = img[y0 * w + x0];
    let b = img[y0 * w + x1];
    let c = img[y1 * w + x0];
    let d = img[y1 * w + x1];
    let top = a + (b - a) * fx;
    let bot = c + (d - c) * fx;
    top + (bot - top) * fy
}

/// Refine one corner; returns (refined position, Förstner std estimate in px).
pub(crate) fn refine_one(
    img: &[f32],
    w: usize,
    h: usize,
    start: [f64; 2],
    half: usize,
    max_iter: usize,
    eps: f64,
) -> ([f64; 2], f64) {
    if w < 3 || h < 3 || half == 0 || !start[0].is_finite() || !start[1].is_finite() {
        return (start, f64::INFINITY);
    }
    let hw = half as i64;
    let side = (2 * half + 3) as i64;
    let inv_h2 = 1.0 / (half as f64 * half as f64);
    let n = 2 * half + 1;
    // Separable Gaussian weights exp(-(dx^2 + dy^2) / h^2).
    let w1: Vec<f64> = (0..n)
        .map(|i| {
            let d = i as f64 - half as f64;
            (-d * d * inv_h2).exp()
        })
        .collect();
    let mut wts = vec![0.0f64; n * n];
    for (py, row) in wts.chunks_exact_mut(n).enumerate() {
        for (px, v) in row.iter_mut().enumerate() {
            *v = w1[py] * w1[px];
        }
    }
    let mut patch = vec![0.0f32; (side * side) as usize];
    let mut q = start;
    let mut converged_sys = false;
    for _ in 0..max_iter.max(1) {
        sample_patch(img, w, h, q, hw, side, &mut patch);
        let Some((a, b, c, bb1, bb2)) = accumulate(&patch, hw, side, &wts) else {
            return (start, f64::INFINITY);
        };
        let det = a * c - b * b;
        let scale = (a + c).abs().max(1e-30);
        if det.abs() <= 1e-9 * scale * scale {
            return (start, f64::INFINITY);
        }
        // Solution relative to the patch centre (current q).
        let dx = (c * bb1 - b * bb2) / det;
        let dy = (a * bb2 - b * bb1) / det;
        q = [q[0] + dx, q[1] + dy];
        converged_sys = true;
        if (q[0] - start[0]).abs() > half as f64 || (q[1] - start[1]).abs() > half as f64 {
            return (start, f64::INFINITY);
        }
        if dx * dx + dy * dy <= eps * eps {
            break;
        }
    }
    if !converged_sys {
        return (start, f64::INFINITY);
    }
    sample_patch(img, w, h, q, hw, side, &mut patch);
    (q, residual(&patch, hw, side, &wts))
}

fn sample_patch(
    img: &[f32],
    w: usize,
    h: usize,
    q: [f64; 2],
    hw: i64,
    side: i64,
    patch: &mut [f32],
) {
    // All samples share the same sub-pixel phase, so the bilinear weights are constant.
    let r = (hw + 1) as f64;
    let x0 = q[0] - r;
    let y0 = q[1] - r;
    let bx = x0.floor();
    let by = y0.floor();
    let fx = (x0 - bx) as f32;
    let fy = (y0 - by) as f32;
    let (bx, by) = (bx as i64, by as i64);
    let (wi, hi) = (w as i64, h as i64);
    let inside = bx >= 0 && by >= 0 && bx + side < wi && by + side < hi;
    let (w00, w10, w01, w11) = (
        (1.0 - fx) * (1.0 - fy),
        fx * (1.0 - fy),
        (1.0 - fx) * fy,
        fx * fy,
    );
    for iy in 0..side {
        for ix in 0..side {
            let v = if inside {
                let k = ((by + iy) * wi + bx + ix) as usize;
                img[k] * w00 + img[k + 1] * w10 + img[k + w] * w01 + img[k + w + 1] * w11
            } else {
                let xa = (bx + ix).clamp(0, wi - 1) as usize;
                let xb = (bx + ix + 1).clamp(0, wi - 1) as usize;
                let ya = (by + iy).clamp(0, hi - 1) as usize;
                let yb = (by + iy + 1).clamp(0, hi - 1) as usize;
                img[ya * w + xa] * w00
                    + img[ya * w + xb] * w10
                    + img[yb * w + xa] * w01
                    + img[yb * w + xb] * w11
            };
            patch[(iy * side + ix) as usize] = v;
        }
    }
}

type Sums = (f64, f64, f64, f64, f64);

fn accumulate(patch: &[f32], hw: i64, side: i64, wts: &[f64]) -> Option<Sums> {
    let (mut a, mut b, mut c, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for py in -hw..=hw {
        let iy = py + hw + 1;
        for px in -hw..=hw {
            let ix = px + hw + 1;
            let wgt = wts[((py + hw) * (2 * hw + 1) + px + hw) as usize];
            let gx = (patch[(iy * side + ix + 1) as usize] - patch[(iy * side + ix - 1) as usize])
                as f64;
            let gy = (patch[((iy + 1) * side + ix) as usize]
                - patch[((iy - 1) * side + ix) as usize]) as f64;
            let gxx = gx * gx * wgt;
            let gxy = gx * gy * wgt;
            let gyy = gy * gy * wgt;
            a += gxx;
            b += gxy;
            c += gyy;
            bb1 += gxx * px as f64 + gxy * py as f64;
            bb2 += gxy * px as f64 + gyy * py as f64;
        }
    }
    if !(a.is_finite() && c.is_finite()) || a + c <= 0.0 {
        return None;
    }
    Some((a, b, c, bb1, bb2))
}

/// Förstner uncertainty of the corner at the patch centre (px): with the weighted squared
/// residuals `e = sum w (g . (p - q))^2`, `A = sum w g g^T` and `n = sum w`, the covariance
/// is `e / (n - 2) * A^-1`; returns `sqrt(trace)`.
fn residual(patch: &[f32], hw: i64, side: i64, wts: &[f64]) -> f64 {
    let (mut e, mut n) = (0.0, 0.0);
    let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
    for py in -hw..=hw {
        let iy = py + hw + 1;
        for px in -hw..=hw {
            let ix = px + hw + 1;
            let wgt = wts[((py + hw) * (2 * hw + 1) + px + hw) as usize];
            let gx = (patch[(iy * side + ix + 1) as usize] - patch[(iy * side + ix - 1) as usize])
                as f64;
            let gy = (patch[((iy + 1) * side + ix) as usize]
                - patch[((iy - 1) * side + ix) as usize]) as f64;
            let d = gx * px as f64 + gy * py as f64;
            e += wgt * d * d;
            n += wgt;
            a += wgt * gx * gx;
            b += wgt * gx * gy;
            c += wgt * gy * gy;
        }
    }
    let det = a * c - b * b;
    if n <= 2.0 || det <= 0.0 || !det.is_finite() {
        return f64::INFINITY;
    }
    // trace(A^-1) = (a + c) / det
    (e / (n - 2.0) * (a + c) / det).sqrt()
}
