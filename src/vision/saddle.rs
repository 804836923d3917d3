//! Corner candidates: ChESS-style X-junction response and non-maximum suppression.
//!
//! Algorithm: for every pixel at least [`RING_RADIUS`] + 1 pixels from the border, sample 16
//! points on a ring of radius 5 px and compute the ChESS response (Bennett & Lasenby 2014)
//! `R = SR - DR - 16 * MR`, where `SR` rewards the two-fold alternation of an X-junction,
//! `DR` penalises edges (ring points opposite each other differ) and `MR` penalises a centre
//! that differs from the ring mean (blobs, L-corners). Candidates are strict local maxima of
//! `R` in a 5x5 neighbourhood with `R > 0`, capped to the strongest `max_candidates`.
//!
//! Invariants: the response is zero on the border band; candidate positions are in the pixel
//! frame of the image they were computed on (pixel centres at integer coordinates), refined
//! to sub-pixel by a quadratic fit of the response around the maximum (|offset| <= 0.5 px).

use rayon::prelude::*;

/// Radius of the sampling ring in pixels.
pub const RING_RADIUS: usize = 5;

/// Ring offsets (dx, dy), 16 points at 22.5 deg steps, radius about 5 px.
const RING: [(i32, i32); 16] = [
    (5, 0),
    (5, 2),
    (4, 4),
    (2, 5),
    (0, 5),
    (-2, 5),
    (-4, 4),
    (-5, 2),
    (-5, 0),
    (-5, -2),
    (-4, -4),
    (-2, -5),
    (0, -5),
    (2, -5),
    (4, -4),
    (5, -2),
];

/// A corner candidate in working-image pixels.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    /// x in pixels (pixel centres at integers).
    pub x: f32,
    /// y in pixels.
    pub y: f32,
    /// ChESS response (grey levels x 16; larger is a stronger X-junction).
    pub response: f32,
}

/// ChESS response of a row-major f32 image of size `w` x `h`.
pub fn chess_response(img: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    let m = RING_RADIUS + 1;
    if w <= 2 * m || h <= 2 * m {
        return out;
    }
    let len = w - 2 * m;
    out.par_chunks_mut(w)
        .enumerate()
        .skip(m)
        .take(h - 2 * m)
        .for_each(|(y, row)| {
            // Row slices such that ring sample k of pixel (m + i, y) is rs[k][i].
            let rs: [&[f32]; 16] = RING.map(|(dx, dy)| {
                let start =
                    ((y as isize + dy as isize) * w as isize + dx as isize + m as isize) as usize;
                &img[start..start + len]
            });
            let c0 = y * w + m;
            let cen = &img[c0..c0 + len];
            let left = &img[c0 - 1..c0 - 1 + len];
            let right = &img[c0 + 1..c0 + 1 + len];
            let up = &img[c0 - w..c0 - w + len];
            let down = &img[c0 + w..c0 + w + len];
            let orow = &mut row[m..m + len];
            // Element-wise over chunks of pixels so the loops vectorise.
            const C: usize = 64;
            let mut start = 0;
            while start < len {
                let n_px = C.min(len - start);
                let r = start..start + n_px;
                let mut pair = [[0.0f32; C]; 8];
                let mut dr = [0.0f32; C];
                let mut ring = [0.0f32; C];
                for n in 0..8 {
                    let p = &rs[n][r.clone()];
                    let q = &rs[n + 8][r.clone()];
                    let pr = &mut pair[n][..n_px];
                    for i in 0..n_px {
                        let a = p[i] + q[i];
                        pr[i] = a;
                        dr[i] += (p[i] - q[i]).abs();
                        ring[i] += a;
                    }
                }
                let mut sr = [0.0f32; C];
                for n in 0..4 {
                    let (a, b) = (&pair[n][..n_px], &pair[n + 4][..n_px]);
                    for i in 0..n_px {
                        sr[i] += (a[i] - b[i]).abs();
                    }
                }
                let (cen, left, right) = (&cen[r.clone()], &left[r.clone()], &right[r.clone()]);
                let (up, down) = (&up[r.clone()], &down[r.clone()]);
                let o = &mut orow[r];
                for i in 0..n_px {
                    let local = (cen[i] * 4.0 + left[i] + right[i] + up[i] + down[i]) * 0.125;
                    let mr = (ring[i] * (1.0 / 16.0) - local).abs();
                    o[i] = sr[i] - dr[i] - 16.0 * mr;
                }
                start += n_px;
            }
        });
    out
}

/// Strict 5x5 local maxima of `resp` above `min_response`, strongest first, at most `max_n`.
pub fn candidates(
    resp: &[f32],
    w: usize,
    h: usize,
    min_response: f32,
    max_n: usize,
) -> Vec<Candidate> {
    let m = RING_RADIUS + 1;
    if w <= 2 * m + 4 || h <= 2 * m + 4 {
        return Vec::new();
    }
    let rows: Vec<Vec<Candidate>> = (m + 2..h - m - 2)
        .into_par_iter()
        .map(|y| {
            let mut v = Vec::new();
            for x in m + 2..w - m - 2 {
                let r = resp[y * w + x];
                if r <= min_response {
                    continue;
                }
                let mut is_max = true;
                'outer: for dy in -2i32..=2 {
                    for dx in -2i32..=2 {
                        if dx == 0 && dy == 0 {
                            continue;
                        }
                        let q = resp[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize];
                        // Ties: keep the first in raster order.
                        if q > r || (q == r && (dy < 0 || (dy == 0 && dx < 0))) {
                            is_max = false;
                            break 'outer;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                let at = |dx: i32, dy: i32| {
                    resp[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize]
                };
                let ox = quad_peak(at(-1, 0), r, at(1, 0));
                let oy = quad_peak(at(0, -1), r, at(0, 1));
                v.push(Candidate {
                    x: x as f32 + ox,
                    y: y as f32 + oy,
                    response: r,
                });
            }
            v
        })
        .collect();
    let mut all: Vec<Candidate> = rows.into_iter().flatten().collect();
    all.sort_by(|a, b| b.response.total_cmp(&a.response));
    all.truncate(max_n);
    all
}

/// Offset of the vertex of the parabola through (-1, a), (0, b), (1, c), clamped to [-0.5, 0.5].
pub(super) fn quad_peak(a: f32, b: f32, c: f32) -> f32 {
    let d = a - 2.0 * b + c;
    if d.abs() < 1e-12 {
        return 0.0;
    }
    (0.5 * (a - c) / d).clamp(-0.5, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An ideal X-junction gives the strongest response at the junction, an edge none.
    #[test]
    fn x_junction_peaks_at_centre() {
        let (w, h) = (41usize, 41usize);
        // Junction at (20.3, 20.6), edges at 30 and 120 degrees. (Sharp axis-aligned edges
        // through pixel boundaries need the pre-blur the detector applies.)
        let (c30, s30) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
        let img: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 - 20.3, (i / w) as f32 - 20.6);
                let (u, v) = (c30 * x + s30 * y, -s30 * x + c30 * y);
                if (u > 0.0) == (v > 0.0) { 200.0 } else { 20.0 }
            })
            .collect();
        let r = chess_response(&img, w, h);
        let c = candidates(&r, w, h, 0.0, 10);
        assert!(!c.is_empty());
        assert!(
            (c[0].x - 20.3).abs() <= 1.0 && (c[0].y - 20.6).abs() <= 1.0,
            "{:?}",
            c[0]
        );
        // A straight edge has no positive response.
        let edge: Vec<f32> = (0..w * h)
            .map(|i| if i % w > 20 { 200.0 } else { 20.0 })
            .collect();
        let re = chess_response(&edge, w, h);
        assert!(re.iter().all(|&v| v <= 0.0));
    }
}
