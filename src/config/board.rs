//! `[board]`: the chessboard of a real cell and boards mounted at fixed places.

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[board]`: the calibration board of a real cell (the simulated cell uses its
/// world's board) and, for cells with boards mounted at fixed places, their poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoardSection {
    /// `cols`: inner corners along the board's x axis.
    pub cols: usize,
    /// `rows`: inner corners along its y axis.
    pub rows: usize,
    /// `square_mm`: square size, millimetres.
    pub square_mm: f64,
    /// `fixed_poses`: `t_base_board` of each placement as 4x4 rows (metres), for boards
    /// mounted at fixed places. When set, sessions use these poses and neither move to
    /// a seed view nor ask the technician; placement n is entry n.
    pub fixed_poses: Vec<[[f64; 4]; 4]>,
}

impl Default for BoardSection {
    fn default() -> Self {
        BoardSection {
            cols: 7,
            rows: 5,
            square_mm: 30.0,
            fixed_poses: Vec::new(),
        }
    }
}

impl BoardSection {
    /// The board geometry.
    pub fn spec(&self) -> crate::target::BoardSpec {
        crate::target::BoardSpec {
            cols: self.cols,
            rows: self.rows,
            square_mm: self.square_mm,
        }
    }
    /// The fixed board poses, checked to be rigid transforms.
    pub fn fixed(&self) -> Result<Vec<crate::geometry::Pose>, ConfigError> {
        self.fixed_poses
            .iter()
            .enumerate()
            .map(|(i, rows)| {
                crate::geometry::pose_from_rows(rows).map_err(|e| ConfigError::Invalid {
                    key: "board.fixed_poses",
                    value: format!("entry {i}: {rows:?}"),
                    reason: format!(
                        "{e}; each entry is t_base_board as four rows [[r00, r01, r02, x], [r10, r11, r12, y], [r20, r21, r22, z], [0, 0, 0, 1]] in metres"
                    ),
                })
            })
            .collect()
    }

    /// Check `cols`, `rows`, `square_mm` and `fixed_poses`; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        if self.cols < 2 || self.rows < 2 || self.cols > 64 || self.rows > 64 {
            return invalid(
                "board.cols",
                &(self.cols, self.rows),
                "board.cols and board.rows count inner corners: 2 to 64 each, e.g. 7 and 5",
            );
        }
        if !(self.square_mm > 0.0 && self.square_mm <= 1000.0) {
            return invalid(
                "board.square_mm",
                &self.square_mm,
                "must be in (0, 1000] millimetres, e.g. 30",
            );
        }
        self.fixed()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArmcalConfig;

    fn parse(text: &str) -> Result<ArmcalConfig, ConfigError> {
        ArmcalConfig::from_toml_str(text, "test.toml")
    }

    #[test]
    fn board_section_checks_geometry_and_fixed_poses() {
        let cfg = parse(
            "[board]\ncols = 9\nrows = 6\nsquare_mm = 25.0\nfixed_poses = [[[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.1], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]]\n",
        )
        .unwrap();
        assert_eq!(cfg.board.spec().cols, 9);
        let fixed = cfg.board.fixed().unwrap();
        assert_eq!(fixed.len(), 1);
        assert!((fixed[0].translation.vector.x - 0.5).abs() < 1e-15);
        for (text, needle) in [
            ("[board]\ncols = 1\n", "board.cols"),
            ("[board]\nsquare_mm = -3.0\n", "board.square_mm"),
            (
                // A scaled rotation is not a rigid transform.
                "[board]\nfixed_poses = [[[2.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.1], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]]\n",
                "board.fixed_poses",
            ),
            ("[board]\nfixed_poses = [[1.0, 2.0]]\n", "board.fixed_poses"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}
