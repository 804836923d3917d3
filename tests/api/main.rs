//! The daemon's REST API over real HTTP on random loopback ports, in process on a small
//! simulated cell (the `tests/common` harness), one module per area:
//!
//! - `api`: a whole session → solve → activate flow, error shapes, the auth matrix,
//!   abort, resuming after a crash, placements, and the OpenAPI document;
//! - `calibrations`: exports read back, diff and rollback, the summaries' verdict and
//!   noise levels;
//! - `nominal`: the nominal kinematics a config selects, through sessions and solves;
//! - `properties`: generated request bodies never get a 5xx;
//! - `schedules`: scheduled re-calibration and its webhook;
//! - `tokens`: creating, listing and revoking bearer tokens;
//! - `validation`: the approach validation move and the kinematics routes.
//!
//! One binary for all of them: each test binary links the whole crate, so CI links
//! once per area instead of once per file.

#[path = "../common/mod.rs"]
mod common;

mod api;
mod calibrations;
mod nominal;
mod properties;
mod schedules;
mod tokens;
mod validation;
