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
}

impl Default for SubpixOptions {
    fn default() -> Self {
        Self {
            half_window: 5,
            max_iterations: 30,
            epsilon_px: 1e-3,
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

/// Refine one corner; returns (refined position, residual in px).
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
    let mut patch = vec![0.0f32; (side * side) as usize];
    let mut q = start;
    let mut converged_sys = false;
    for _ in 0..max_iter.max(1) {
        sample_patch(img, w, h, q, hw, side, &mut patch);
        let Some((a, b, c, bb1, bb2)) = accumulate(&patch, hw, side, inv_h2) else {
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
    (q, residual(&patch, hw, side, inv_h2))
}

fn sample_patch(img: &[f32], w: usize, h: usize, q: [f64; 2], hw: i64, side: i64, patch: &mut [f32]) {
    let r = hw + 1;
    for iy in 0..side {
        let y = q[1] + (iy - r) as f64;
        for ix in 0..side {
            let x = q[0] + (ix - r) as f64;
            patch[(iy * side + ix) as usize] = bilinear(img, w, h, x, y);
        }
    }
}

type Sums = (f64, f64, f64, f64, f64);

fn accumulate(patch: &[f32], hw: i64, side: i64, inv_h2: f64) -> Option<Sums> {
    let (mut a, mut b, mut c, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for py in -hw..=hw {
        let iy = py + hw + 1;
        for px in -hw..=hw {
            let ix = px + hw + 1;
            let wgt = (-((px * px + py * py) as f64) * inv_h2).exp();
            let gx = (patch[(iy * side + ix + 1) as usize] - patch[(iy * side + ix - 1) as usize]) as f64;
            let gy = (patch[((iy + 1) * side + ix) as usize] - patch[((iy - 1) * side + ix) as usize]) as f64;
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

/// Gradient-weighted RMS distance (px) of the window's edge lines from the corner.
fn residual(patch: &[f32], hw: i64, side: i64, inv_h2: f64) -> f64 {
    let mut num = 0.0;
    let mut den = 0.0;
    for py in -hw..=hw {
        let iy = py + hw + 1;
        for px in -hw..=hw {
            let ix = px + hw + 1;
            let wgt = (-((px * px + py * py) as f64) * inv_h2).exp();
            let gx = (patch[(iy * side + ix + 1) as usize] - patch[(iy * side + ix - 1) as usize]) as f64;
            let gy = (patch[((iy + 1) * side + ix) as usize] - patch[((iy - 1) * side + ix) as usize]) as f64;
            let d = gx * px as f64 + gy * py as f64;
            num += wgt * d * d;
            den += wgt * (gx * gx + gy * gy);
        }
    }
    if den <= 0.0 { f64::INFINITY } else { (num / den).sqrt() }
}
