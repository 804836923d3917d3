//! Identifiability: which parameters the data can separate.
//!
//! On the column-normalised normal matrix `N = D^-½ JᵀJ D^-½` (unit diagonal) an
//! incremental Cholesky factorisation runs through the parameters in layout order;
//! the pivot `d_k = 1 - R²_k` is the part of column k that the columns kept before it
//! cannot explain (`R²_k` is its squared multiple correlation with them). A
//! parameter with `d_k` below the tolerance is redundant with earlier ones and is
//! fixed at its current value. Layout order encodes preference: board poses,
//! hand-eye and intrinsics come first, so a kinematic parameter that only moves the
//! base frame or the flange (joint 1's offsets, joint N's zero and d, the flange
//! row) is the one fixed, as a user would expect. This is equivalent to a QR
//! factorisation of J in that column order, which reveals rank the same way.

use super::state::Layout;
use nalgebra::DMatrix;

/// A parameter found unidentifiable.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Unidentifiable {
    /// Parameter name.
    pub name: String,
    /// Why, naming the parameters it is redundant with.
    pub reason: String,
}

/// Finds free parameters the data cannot separate. `jtj` is over the free columns;
/// returns layout parameter indices.
pub fn find_unidentifiable(
    jtj: &DMatrix<f64>,
    layout: &Layout,
    tolerance: f64,
) -> Vec<(usize, Unidentifiable)> {
    let col_param: Vec<usize> = (0..layout.n_free)
        .map(|c| {
            layout
                .params
                .iter()
                .position(|p| p.column == Some(c))
                .unwrap_or(0)
        })
        .collect();
    let names: Vec<String> = col_param
        .iter()
        .map(|&p| layout.params[p].name.clone())
        .collect();
    find_unidentifiable_named(jtj, &names, tolerance)
        .into_iter()
        .map(|(c, u)| (col_param[c], u))
        .collect()
}

/// Like [`find_unidentifiable`] for columns named directly; returns column indices.
pub fn find_unidentifiable_named(
    jtj: &DMatrix<f64>,
    names: &[String],
    tolerance: f64,
) -> Vec<(usize, Unidentifiable)> {
    let n = names.len();
    let diag: Vec<f64> = (0..n).map(|i| jtj[(i, i)]).collect();
    let max_diag = diag.iter().cloned().fold(0.0, f64::max);
    let mut kept: Vec<usize> = Vec::new();
    // Rows of the Cholesky factor for kept columns, indexed by kept position.
    let mut l: Vec<Vec<f64>> = Vec::new();
    let mut out = Vec::new();
    let norm = |i: usize, j: usize| jtj[(i, j)] / (diag[i] * diag[j]).sqrt();
    for c in 0..n {
        if diag[c] <= 1e-18 * max_diag.max(1e-300) {
            out.push((
                c,
                Unidentifiable {
                    name: names[c].clone(),
                    reason: "no observation depends on it".into(),
                },
            ));
            continue;
        }
        // Solve L y = n_c restricted to kept columns.
        let mut y = Vec::with_capacity(kept.len());
        for (a, &ka) in kept.iter().enumerate() {
            let mut v = norm(ka, c);
            for (b, yb) in y.iter().enumerate() {
                v -= l[a][b] * yb;
            }
            y.push(v / l[a][a]);
        }
        let d = 1.0 - y.iter().map(|v| v * v).sum::<f64>();
        if d < tolerance {
            let mut partners: Vec<(f64, usize)> =
                kept.iter().map(|&k| (norm(k, c).abs(), k)).collect();
            partners.sort_by(|a, b| b.0.total_cmp(&a.0));
            let partner_names: Vec<String> = partners
                .iter()
                .take(3)
                .map(|(r, k)| format!("{} (|ρ| {:.3})", names[*k], r))
                .collect();
            out.push((
                c,
                Unidentifiable {
                    name: names[c].clone(),
                    reason: format!("not identifiable from this data: redundant with {} (unexplained fraction {:.1e})", partner_names.join(", "), d.max(0.0)),
                },
            ));
            continue;
        }
        let mut row = y;
        row.push(d.sqrt());
        l.push(row);
        kept.push(c);
    }
    out
}
