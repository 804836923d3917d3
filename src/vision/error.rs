//! Typed errors of the vision module.
//!
//! Every variant carries the offending values and its message says what to do about it.

/// Errors of chessboard detection and image preparation.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum VisionError {
    /// The image has zero width or height.
    #[error("image is empty ({width}x{height} pixels): pass an image with at least one pixel")]
    EmptyImage {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The image has more pixels than `DetectOptions::max_pixels` allows.
    #[error(
        "image is too large ({width}x{height} = {pixels} pixels, limit {max_pixels}): \
         downscale it or raise DetectOptions::max_pixels"
    )]
    ImageTooLarge {
        /// Width in pixels.
        width: u64,
        /// Height in pixels.
        height: u64,
        /// width x height.
        pixels: u64,
        /// The configured limit.
        max_pixels: u64,
    },
    /// The requested board size cannot be detected.
    #[error(
        "bad board size {cols}x{rows} inner corners: {reason} \
         (give INNER corners, e.g. 9x6 for a board of 10x7 squares)"
    )]
    BadBoardSize {
        /// Requested inner corners per row.
        cols: usize,
        /// Requested inner corner rows.
        rows: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A `DetectOptions` / `SubpixOptions` field is out of range.
    #[error("invalid option {field} = {value}: {reason}")]
    InvalidOption {
        /// Field name.
        field: &'static str,
        /// The value given, formatted.
        value: String,
        /// The valid range.
        reason: &'static str,
    },
    /// The bytes could not be decoded as an image.
    #[error("cannot decode image: {message} (is the file complete and a PNG or JPEG?)")]
    Decode {
        /// The decoder's message.
        message: String,
    },
}
