//! Chessboard corner detection for camera calibration.
//!
//! Pipeline ([`detect_chessboard`]): grey image -> integer box downscale so the long side is at
//! most [`DetectOptions::detect_max_dim`] -> [1 2 1] blur -> ChESS X-junction response and
//! 5x5 non-maximum suppression ([`saddle`]) -> grid growing on the expected `cols x rows`
//! lattice with alternating-cell checks ([`grid`]) -> OpenCV corner order -> gradient-
//! orthogonality sub-pixel refinement at full resolution ([`subpix`]) with two windows sized
//! from the local grid spacing, keeping per corner the result of lower Förstner uncertainty.
//!
//! Frames and units: all corner coordinates are pixels of the input image, x to the right,
//! y down, pixel centres at integer coordinates (OpenCV's convention; the top-left pixel
//! covers [-0.5, 0.5] x [-0.5, 0.5]).
//!
//! Invariants: only complete boards are reported (`found == true` implies exactly
//! `cols * rows` corners); no input makes these functions panic; work is bounded by
//! [`DetectOptions::max_candidates`] and [`DetectOptions::time_budget_ms`].
//!
//! Partial views: [`refine_predicted_corners`] finds and refines individual corners near
//! predicted positions (e.g. from a calibration) when the whole board is not in view.

mod chessboard;
mod error;
pub mod grid;
mod overlay;
mod predicted;
pub mod saddle;
pub mod subpix;

pub use chessboard::{
    BoardSize, DetectOptions, Detection, decode_image, detect_chessboard,
    detect_chessboard_dynamic, dynamic_to_gray, refine_corners_subpixel,
};
pub use error::VisionError;
pub use overlay::draw_corners;
pub use predicted::{PredictedCornerOptions, refine_predicted_corners};
pub use subpix::SubpixOptions;
