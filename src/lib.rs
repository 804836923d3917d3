//! armcal: joint calibration of a robot arm's kinematics, its wrist camera's hand-eye
//! transform and the camera's intrinsics from chessboard images.
//!
//! The modules form layers, each using only the ones below it (lowest first):
//! [`geometry`] (conventions: read them first); [`camera_model`], [`kinematics`];
//! [`target`]; [`vision`]; [`calib`]; [`dataset`]; [`sim`]; [`export`]; [`hardware`];
//! [`planner`]; [`validation`]; [`config`], [`experiments`], [`store`]; [`jobs`];
//! [`service`]; [`api`]. `ARCHITECTURE.md` describes each layer, and `tests/calib/layers.rs`
//! checks the order. The CLI lives in the binary.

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
pub mod target;
pub mod validation;
pub mod vision;
