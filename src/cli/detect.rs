//! `armcal detect`: chessboard corners in images.

/// Detects a board in an image file; `Ok(None)` when no complete board is found.
pub fn detect_file(
    path: &std::path::Path,
    _cols: usize,
    _rows: usize,
) -> anyhow::Result<Option<Vec<[f64; 2]>>> {
    anyhow::bail!(
        "no corners in the dataset for {} and this build has no chessboard detector yet",
        path.display()
    )
}
