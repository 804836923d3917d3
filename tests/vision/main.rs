//! Chessboard detection: synthetic renders with exact truth (`synthetic`), OpenCV's
//! real photos and negatives (`opencv_photos`), and inputs that must not panic
//! (`robustness`).

#[path = "../common/mod.rs"]
mod common;

mod opencv_photos;
mod robustness;
mod synthetic;
