//! armcal: joint calibration of a robot arm's kinematics, its wrist camera's hand-eye
//! transform and the camera's intrinsics from chessboard images.
//!
//! Map of the crate (dependencies point down the list, never up):
//! - [`geometry`]: conventions (read them first), SE(3), Umeyama, closed-form hand-eye.
//! - [`kinematics`]: robot models, forward kinematics with exact Jacobians, IK.
//! - [`camera_model`]: OpenCV's pinhole + 5-coefficient distortion model.
//! - [`sim`]: a ground-truth world, image renderer, depth and laser-tracker simulators.
//! - [`dataset`]: the `armcal-dataset/1` exchange format and `truth.json` (IO).
//! - [`calib`]: observations, parameter layout, solvers, identifiability, evaluation.
//! - [`export`]: calibration exports (ROS, OpenCV, URDF, UR) with readers, and diffs.
//! - [`hardware`]: `Robot` and `Camera` traits, the UR driver and its fake, replay.
//! - [`planner`]: collision-checked pose planning; [`validation`]: the 5 cm approach move.
//! - `cli` lives in the binary.

// `!(x > 0.0)` is the idiom that also rejects NaN; clippy's suggested rewrite would not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod api;
pub mod calib;
pub mod camera_model;
pub mod config;
pub mod dataset;
pub mod experiments;
pub mod export;
#[doc(hidden)]
pub mod fuzzing;
pub mod geometry;
pub mod hardware;
pub mod jobs;
pub mod kinematics;
pub mod planner;
pub mod service;
pub mod sim;
pub mod store;
pub mod validation;
pub mod vision;
