//! A ground-truth world for testing calibration: a robot whose true kinematics differ
//! from nominal, a camera on its flange, chessboards on a table, a renderer that
//! draws what the camera sees, a depth camera and a laser tracker.
//!
//! Everything is seeded: the same seed gives the same world, poses and pixels.
//! The true parameters live in [`World`] and are written only to `truth.json`.

mod export;
mod render;
mod world;

pub use export::{SimDatasetOptions, write_dataset};
pub use render::{DepthModel, RenderOptions, render_board, render_depth};
pub use world::{TrackerSimulation, World, WorldError, WorldOptions};
