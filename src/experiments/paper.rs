//! The paper's figures (Lee & You, KIST 2025), typed once: Tables 1-4 (2D and 3D
//! error mean ± std, RMSE, solve times) and the settings and findings the report
//! quotes. Everything that shows one of them (the report's tables and prose, the
//! tests) reads it from here.

use serde::Serialize;

/// One row of the paper's results.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperRow {
    /// The paper's table number.
    pub table: u8,
    /// The case as the paper names it.
    pub case: &'static str,
    /// 2D error, px: mean and standard deviation.
    pub err2d_px: (f64, f64),
    /// 3D error, mm: mean and standard deviation.
    pub err3d_mm: (f64, f64),
    /// 2D RMSE, px.
    pub rmse2d_px: f64,
    /// 3D RMSE, mm.
    pub rmse3d_mm: f64,
    /// Solve time as the paper reports it, where it does.
    pub time: Option<&'static str>,
}

// Figures that also stand inside the paper's case names. Macros expanding to a
// literal, because `concat!` builds `&'static str` constants from literals only; this
// way each figure is typed once.
macro_rules! small_params {
    () => {
        29
    };
}
macro_rules! medium_params {
    () => {
        38
    };
}
macro_rules! tracker_poses {
    () => {
        60
    };
}

/// Free parameters of the paper's Small preset (hand-eye 6 + 23 DH offsets).
pub const SMALL_PARAMS: usize = small_params!();
/// Free parameters of the paper's Medium preset (Small + 9 intrinsics).
pub const MEDIUM_PARAMS: usize = medium_params!();
/// Laser-tracker measurements of the paper's Table 3.
pub const TRACKER_POSES: usize = tracker_poses!();
/// The paper's Full preset as its Table 4 describes it: Medium plus a board pose per
/// image.
pub const FULL_CASE: &str = concat!("Full (", medium_params!(), " + 6 per image)");

/// Hand-eye only on nominal kinematics (Table 1).
pub const HAND_EYE: PaperRow = PaperRow {
    table: 1,
    case: "hand-eye only (nominal kinematics)",
    err2d_px: (9.15, 4.51),
    err3d_mm: (7.39, 3.18),
    rmse2d_px: 10.20,
    rmse3d_mm: 8.05,
    time: None,
};
/// The paper's proposed method, Full preset (Tables 1 and 4).
pub const FULL: PaperRow = PaperRow {
    table: 1,
    case: "hand-eye + arm (proposed, Full)",
    err2d_px: (0.76, 0.46),
    err3d_mm: (0.64, 0.38),
    rmse2d_px: 0.89,
    rmse3d_mm: 0.73,
    time: Some("~10 h"),
};
/// RGB-D: depth for the 3D corners, intrinsics fixed (Table 2).
pub const RGBD: PaperRow = PaperRow {
    table: 2,
    case: "RGB-D (depth for 3D corners, intrinsics fixed)",
    err2d_px: (1.10, 0.76),
    err3d_mm: (1.37, 1.03),
    rmse2d_px: 1.34,
    rmse3d_mm: 1.71,
    time: None,
};
/// Laser tracker for the kinematics, then hand-eye (Table 3).
pub const TRACKER: PaperRow = PaperRow {
    table: 3,
    case: concat!("laser tracker (", tracker_poses!(), " poses) then hand-eye"),
    err2d_px: (1.81, 1.02),
    err3d_mm: (1.81, 1.05),
    rmse2d_px: 2.08,
    rmse3d_mm: 2.09,
    time: None,
};
/// The Small preset (Table 4).
pub const SMALL: PaperRow = PaperRow {
    table: 4,
    case: concat!("Small (", small_params!(), " params)"),
    err2d_px: (1.30, 0.81),
    err3d_mm: (1.35, 0.73),
    rmse2d_px: 1.54,
    rmse3d_mm: 1.65,
    time: Some("~3 min"),
};
/// The Medium preset (Table 4).
pub const MEDIUM: PaperRow = PaperRow {
    table: 4,
    case: concat!("Medium (", medium_params!(), " params)"),
    err2d_px: (1.07, 0.79),
    err3d_mm: (1.32, 0.73),
    rmse2d_px: 1.40,
    rmse3d_mm: 1.51,
    time: Some("~30 min"),
};

/// Every row of the paper's Tables 1-4, each once.
pub const ROWS: [PaperRow; 6] = [HAND_EYE, FULL, RGBD, TRACKER, SMALL, MEDIUM];

/// The standoff of the paper's approach validation move (section V.5), metres; defined
/// beside the move itself, whose config default it also is.
pub const STANDOFF_M: f64 = crate::validation::PAPER_STANDOFF_M;
/// What the paper's Fig. 7 shows after hand-eye calibration only.
pub const FIG7_HAND_EYE: &str = "hand-eye only: the gripper centre lands off to one side";
/// What the paper's Fig. 7 shows after the whole calibration.
pub const FIG7_FULL: &str = "whole calibration: on the line, front and side views";

#[cfg(test)]
mod tests {
    use super::*;

    /// The case names carry the figures they quote.
    #[test]
    fn case_names_quote_the_constants() {
        assert_eq!(SMALL.case, format!("Small ({SMALL_PARAMS} params)"));
        assert_eq!(MEDIUM.case, format!("Medium ({MEDIUM_PARAMS} params)"));
        assert_eq!(FULL_CASE, format!("Full ({MEDIUM_PARAMS} + 6 per image)"));
        assert!(TRACKER.case.contains(&format!("({TRACKER_POSES} poses)")));
        // One row per case, the tables in order.
        assert!(ROWS.windows(2).all(|w| w[0].table <= w[1].table));
        for (i, a) in ROWS.iter().enumerate() {
            assert!(ROWS[i + 1..].iter().all(|b| b.case != a.case), "{}", a.case);
        }
    }
}
