//! Grid growing: from corner candidates to a complete `rows x cols` lattice.
//!
//! Algorithm: seeds are tried strongest first. A seed `s` and two of its six nearest
//! candidates of similar response (0.2x..5x the seed's) `s + u`, `s + v` (non-collinear,
//! lengths within 3x) hypothesise a 3x3 patch whose other six corners must be
//! candidates near their parallelogram predictions; the four cells must alternate dark/light
//! (cell centre minus the mean of its four corners changes sign from cell to cell, by at least
//! `min_contrast`). The patch then grows one full row or column at a time on any of its four
//! sides: each new corner is predicted by projective (cross-ratio) extrapolation of the last
//! three corners of its line (linear with two), and the nearest unused candidate within 0.35 x
//! the last spacing is taken. A new line is accepted only if every one of its corners is
//! found, responds at least `rel_response` x the grid's median response, and the new cells keep
//! the alternation. Growth stops when no side can grow.
//!
//! Invariants: a returned grid is complete (every lattice node is a distinct candidate) and
//! has exactly the requested dimensions in one of the two orientations. A grid that outgrows
//! the requested size is rejected (a larger board is not a match) as is one that stays smaller
//! (partly hidden or cut boards are never reported). Candidates of a failed grid are not used
//! as seeds again, so the search is linear in the number of candidates and bounded in time.

use super::saddle::Candidate;
use super::subpix::bilinear;
use std::time::Instant;

/// Row-major lattice of candidate indices.
#[derive(Clone, Debug)]
pub struct Grid {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// `rows * cols` candidate indices, row-major.
    pub idx: Vec<usize>,
}

impl Grid {
    fn at(&self, r: usize, c: usize) -> usize {
        self.idx[r * self.cols + c]
    }
    pub(crate) fn transposed(&self) -> Grid {
        let mut idx = Vec::with_capacity(self.idx.len());
        for c in 0..self.cols {
            for r in 0..self.rows {
                idx.push(self.at(r, c));
            }
        }
        Grid {
            rows: self.cols,
            cols: self.rows,
            idx,
        }
    }
    pub(crate) fn flipped_rows(&self) -> Grid {
        let mut idx = Vec::with_capacity(self.idx.len());
        for r in (0..self.rows).rev() {
            idx.extend_from_slice(&self.idx[r * self.cols..(r + 1) * self.cols]);
        }
        Grid {
            rows: self.rows,
            cols: self.cols,
            idx,
        }
    }
    pub(crate) fn flipped_cols(&self) -> Grid {
        self.transposed().flipped_rows().transposed()
    }
}

/// Uniform bucket index over candidate positions.
struct Buckets {
    cell: f32,
    nx: usize,
    ny: usize,
    lists: Vec<Vec<usize>>,
}

impl Buckets {
    fn new(c: &[Candidate], w: usize, h: usize, cell: f32) -> Self {
        let nx = (w as f32 / cell).ceil().max(1.0) as usize;
        let ny = (h as f32 / cell).ceil().max(1.0) as usize;
        let mut lists = vec![Vec::new(); nx * ny];
        for (i, p) in c.iter().enumerate() {
            let bx = ((p.x / cell).max(0.0) as usize).min(nx - 1);
            let by = ((p.y / cell).max(0.0) as usize).min(ny - 1);
            lists[by * nx + bx].push(i);
        }
        Self {
            cell,
            nx,
            ny,
            lists,
        }
    }

    /// Calls `f(i, d2)` for every candidate within `r` of `(x, y)`.
    fn within(&self, c: &[Candidate], x: f32, y: f32, r: f32, mut f: impl FnMut(usize, f32)) {
        if !(x.is_finite() && y.is_finite() && r.is_finite()) {
            return;
        }
        let bx0 = ((x - r) / self.cell).floor().max(0.0) as usize;
        let by0 = ((y - r) / self.cell).floor().max(0.0) as usize;
        let bx1 = (((x + r) / self.cell).floor().max(0.0) as usize).min(self.nx - 1);
        let by1 = (((y + r) / self.cell).floor().max(0.0) as usize).min(self.ny - 1);
        let r2 = r * r;
        for by in by0..=by1 {
            for bx in bx0..=bx1 {
                for &i in &self.lists[by * self.nx + bx] {
                    let dx = c[i].x - x;
                    let dy = c[i].y - y;
                    let d2 = dx * dx + dy * dy;
                    if d2 <= r2 {
                        f(i, d2);
                    }
                }
            }
        }
    }

    fn nearest(
        &self,
        c: &[Candidate],
        x: f32,
        y: f32,
        r: f32,
        skip: &[bool],
        min_resp: f32,
    ) -> Option<usize> {
        let mut best: Option<(usize, f32)> = None;
        self.within(c, x, y, r, |i, d2| {
            if !skip[i] && c[i].response >= min_resp && best.is_none_or(|(_, b)| d2 < b) {
                best = Some((i, d2));
            }
        });
        best.map(|b| b.0)
    }
}

/// Tunables of the grid search.
#[derive(Clone, Debug)]
pub struct GridParams {
    /// Minimum |cell centre - corner mean| in grey levels.
    pub min_contrast: f32,
    /// Minimum response of a new corner relative to the grid's median response.
    pub rel_response: f32,
    /// Stop searching after this instant.
    pub deadline: Instant,
}

struct Ctx<'a> {
    c: &'a [Candidate],
    img: &'a [f32],
    w: usize,
    h: usize,
    b: Buckets,
    p: &'a GridParams,
    /// All-false skip mask for seed look-ups (allocated once).
    none: Vec<bool>,
}

/// Signed darkness measure of the cell with corners a, b, c, d (any cyclic order):
/// centre intensity minus the mean of the four corners' intensities.
pub(crate) fn cell_sign(img: &[f32], w: usize, h: usize, q: [[f32; 2]; 4]) -> f32 {
    let cx = (q[0][0] + q[1][0] + q[2][0] + q[3][0]) / 4.0;
    let cy = (q[0][1] + q[1][1] + q[2][1] + q[3][1]) / 4.0;
    // Average the centre over a small cross at 1/6 of the way to each corner.
    let mut centre = bilinear(img, w, h, cx as f64, cy as f64);
    for k in &q {
        let x = cx + (k[0] - cx) / 3.0;
        let y = cy + (k[1] - cy) / 3.0;
        centre += bilinear(img, w, h, x as f64, y as f64);
    }
    centre /= 5.0;
    let mut cm = 0.0;
    for k in &q {
        cm += bilinear(img, w, h, k[0] as f64, k[1] as f64);
    }
    centre - cm / 4.0
}

impl Ctx<'_> {
    fn pos(&self, i: usize) -> [f32; 2] {
        [self.c[i].x, self.c[i].y]
    }

    fn cell(&self, g: &Grid, r: usize, c: usize) -> f32 {
        let q = [
            self.pos(g.at(r, c)),
            self.pos(g.at(r, c + 1)),
            self.pos(g.at(r + 1, c + 1)),
            self.pos(g.at(r + 1, c)),
        ];
        cell_sign(self.img, self.w, self.h, q)
    }

    /// Cells alternate in sign with parity; returns the sign of cell (0, 0) and median |d|.
    fn check_cells(&self, g: &Grid) -> Option<(f32, f32)> {
        let mut s0 = 0.0f32;
        let mut mags = Vec::new();
        for r in 0..g.rows - 1 {
            for c in 0..g.cols - 1 {
                let d = self.cell(g, r, c);
                let d = if (r + c).is_multiple_of(2) { d } else { -d };
                if d.abs() < self.p.min_contrast {
                    return None;
                }
                if s0 == 0.0 {
                    s0 = d.signum();
                } else if d.signum() != s0 {
                    return None;
                }
                mags.push(d.abs());
            }
        }
        mags.sort_by(f32::total_cmp);
        Some((s0, mags[mags.len() / 2]))
    }

    fn seed(&self, s: usize) -> Option<Grid> {
        let sp = self.pos(s);
        let mut r = 24.0f32;
        let maxr = (self.w.min(self.h) as f32) * 0.5;
        let mut nb: Vec<(usize, f32)> = Vec::new();
        loop {
            nb.clear();
            self.b.within(self.c, sp[0], sp[1], r, |i, d2| {
                let ratio = self.c[i].response / self.c[s].response.max(1e-6);
                if i != s && d2 > 4.0 && (0.2..=5.0).contains(&ratio) {
                    nb.push((i, d2));
                }
            });
            if nb.len() >= 6 || r >= maxr {
                break;
            }
            r *= 2.0;
        }
        nb.sort_by(|a, b| a.1.total_cmp(&b.1));
        nb.truncate(6);
        for i in 0..nb.len() {
            for j in i + 1..nb.len() {
                let a = self.pos(nb[i].0);
                let b = self.pos(nb[j].0);
                let u = [a[0] - sp[0], a[1] - sp[1]];
                let v = [b[0] - sp[0], b[1] - sp[1]];
                let lu = (u[0] * u[0] + u[1] * u[1]).sqrt();
                let lv = (v[0] * v[0] + v[1] * v[1]).sqrt();
                let sin = (u[0] * v[1] - u[1] * v[0]).abs() / (lu * lv);
                if sin < 0.42 || lu > 3.0 * lv || lv > 3.0 * lu {
                    continue;
                }
                let rad = 0.3 * lu.min(lv);
                let mut idx = [usize::MAX; 9];
                idx[4] = s;
                idx[5] = nb[i].0;
                idx[7] = nb[j].0;
                let mut ok = true;
                for (k, (cu, cv)) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (-1, 1), (1, 1)]
                    .into_iter()
                    .map(|(x, y)| (x as f32, y as f32))
                    .enumerate()
                {
                    let slot = [0usize, 1, 2, 3, 6, 8][k];
                    let px = sp[0] + cu * u[0] + cv * v[0];
                    let py = sp[1] + cu * u[1] + cv * v[1];
                    match self
                        .b
                        .nearest(self.c, px, py, rad, &self.none, 0.2 * self.c[s].response)
                    {
                        Some(n) if !idx.contains(&n) => idx[slot] = n,
                        _ => {
                            ok = false;
                            break;
                        }
                    }
                }
                if !ok {
                    continue;
                }
                let g = Grid {
                    rows: 3,
                    cols: 3,
                    idx: idx.to_vec(),
                };
                if self.check_cells(&g).is_some() {
                    return Some(g);
                }
            }
        }
        None
    }

    /// Tries to add one row below the grid.
    fn extend_bottom(
        &self,
        g: &Grid,
        in_grid: &mut [bool],
        sign: f32,
        med_d: f32,
        med_r: f32,
    ) -> Option<Grid> {
        let rows = g.rows;
        let mut new_row = Vec::with_capacity(g.cols);
        for c in 0..g.cols {
            let a = self.pos(g.at(rows - 1, c));
            let b = self.pos(g.at(rows - 2, c));
            let pred = if rows >= 3 {
                let z = self.pos(g.at(rows - 3, c));
                predict_projective(z, b, a)
            } else {
                [2.0 * a[0] - b[0], 2.0 * a[1] - b[1]]
            };
            let sp = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            let n = self.b.nearest(
                self.c,
                pred[0],
                pred[1],
                0.35 * sp,
                in_grid,
                self.p.rel_response * med_r,
            )?;
            if new_row.contains(&n) {
                return None;
            }
            new_row.push(n);
        }
        let mut idx = g.idx.clone();
        idx.extend_from_slice(&new_row);
        let ng = Grid {
            rows: rows + 1,
            cols: g.cols,
            idx,
        };
        let min_d = self.p.min_contrast.max(0.2 * med_d);
        for c in 0..g.cols - 1 {
            let d = self.cell(&ng, rows - 1, c);
            let d = if (rows - 1 + c).is_multiple_of(2) {
                d
            } else {
                -d
            };
            if d.signum() != sign || d.abs() < min_d {
                return None;
            }
        }
        for &n in &new_row {
            in_grid[n] = true;
        }
        Some(ng)
    }

    /// Grows `g` as far as it goes. Returns the grid and whether it is consistent and within
    /// the target size (false: it outgrew the target or its cells stopped alternating).
    fn grow(&self, mut g: Grid, target: (usize, usize)) -> (Grid, bool) {
        let (tc, tr) = target;
        let mut in_grid = vec![false; self.c.len()];
        for &i in &g.idx {
            in_grid[i] = true;
        }
        if self.check_cells(&g).is_none() {
            return (g, false);
        }
        loop {
            let mut progress = false;
            for side in 0..4 {
                let mut resp: Vec<f32> = g.idx.iter().map(|&i| self.c[i].response).collect();
                resp.sort_by(f32::total_cmp);
                let med_r = resp[resp.len() / 2];
                // Bring the side to the bottom, extend, bring it back.
                let t = match side {
                    0 => g.clone(),
                    1 => g.flipped_rows(),
                    2 => g.transposed(),
                    _ => g.transposed().flipped_rows(),
                };
                let Some((s_t, md_t)) = self.check_cells(&t) else {
                    return (g, false);
                };
                if let Some(e) = self.extend_bottom(&t, &mut in_grid, s_t, md_t, med_r) {
                    g = match side {
                        0 => e,
                        1 => e.flipped_rows(),
                        2 => e.transposed(),
                        _ => e.flipped_rows().transposed(),
                    };
                    progress = true;
                    let fits = (g.rows <= tr && g.cols <= tc) || (g.rows <= tc && g.cols <= tr);
                    if !fits {
                        return (g, false);
                    }
                }
            }
            if !progress || Instant::now() > self.p.deadline {
                break;
            }
        }
        (g, true)
    }
}

/// Fourth point of a projectively equally spaced sequence a, b, c (by the cross ratio).
fn predict_projective(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> [f32; 2] {
    let lin = [2.0 * c[0] - b[0], 2.0 * c[1] - b[1]];
    let dx = c[0] - a[0];
    let dy = c[1] - a[1];
    let t2 = (dx * dx + dy * dy).sqrt();
    if t2 < 1e-3 {
        return lin;
    }
    let (ux, uy) = (dx / t2, dy / t2);
    let t1 = (b[0] - a[0]) * ux + (b[1] - a[1]) * uy;
    if (t1 - t2).abs() < 1e-3 {
        return lin;
    }
    let r = (t2 - 2.0 * t1) / (2.0 * (t1 - t2));
    let den = 3.0 * r + 1.0;
    if den.abs() < 1e-3 {
        return lin;
    }
    let p = t1 * (r + 1.0);
    let t3 = 3.0 * p / den;
    if !(t3 > t2 && t3 < 3.0 * t2) {
        return lin;
    }
    // Keep the perpendicular drift of the linear prediction (curvature from distortion).
    let perp = (lin[0] - a[0]) * -uy + (lin[1] - a[1]) * ux;
    [a[0] + ux * t3 - uy * perp, a[1] + uy * t3 + ux * perp]
}

/// Searches the candidates for a complete `target = (cols, rows)` lattice.
pub fn find_grid(
    c: &[Candidate],
    img: &[f32],
    w: usize,
    h: usize,
    target: (usize, usize),
    p: &GridParams,
) -> Option<Grid> {
    if c.len() < target.0 * target.1 {
        return None;
    }
    let ctx = Ctx {
        c,
        img,
        w,
        h,
        b: Buckets::new(c, w, h, 16.0),
        p,
        none: vec![false; c.len()],
    };
    let mut used = vec![false; c.len()];
    for s in 0..c.len() {
        if used[s] {
            continue;
        }
        if Instant::now() > p.deadline {
            return None;
        }
        let Some(seed) = ctx.seed(s) else {
            continue;
        };
        for &i in &seed.idx {
            used[i] = true;
        }
        let (g, complete) = ctx.grow(seed, target);
        for &i in &g.idx {
            used[i] = true;
        }
        let (tc, tr) = target;
        if complete && ((g.rows == tr && g.cols == tc) || (g.rows == tc && g.cols == tr)) {
            return Some(g);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cross-ratio prediction is exact for projectively equally spaced points.
    #[test]
    fn projective_prediction_is_exact() {
        // 1D homography k -> (2k + 1) / (0.15k + 1) along a slanted line.
        let f = |k: f32| {
            let t = (40.0 * k) / (0.15 * k + 1.0);
            [10.0 + 0.8 * t, 20.0 + 0.6 * t]
        };
        let p = predict_projective(f(0.0), f(1.0), f(2.0));
        let e = f(3.0);
        assert!(
            (p[0] - e[0]).abs() < 1e-3 && (p[1] - e[1]).abs() < 1e-3,
            "{p:?} vs {e:?}"
        );
        // Degenerate input falls back to linear extrapolation.
        let q = predict_projective([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]);
        assert_eq!(q, [0.0, 0.0]);
    }

    #[test]
    fn grid_symmetries() {
        let g = Grid {
            rows: 2,
            cols: 3,
            idx: vec![0, 1, 2, 3, 4, 5],
        };
        assert_eq!(g.transposed().idx, vec![0, 3, 1, 4, 2, 5]);
        assert_eq!(g.flipped_rows().idx, vec![3, 4, 5, 0, 1, 2]);
        assert_eq!(g.flipped_cols().idx, vec![2, 1, 0, 5, 4, 3]);
    }
}
