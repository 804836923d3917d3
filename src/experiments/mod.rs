//! Simulation experiments: the paper's tables (and sensitivity sweeps) reproduced on a
//! simulated cell, with the paper's numbers beside ours (`armcal experiments`).
//!
//! The parts, in the order data flows through them:
//!
//! - [`paper`]: the paper's figures, typed once.
//! - [`cell`]: the simulated cell at the corner level (sessions, depth images, tracker
//!   measurements, the validation move) and comparisons with the ground truth.
//! - [`options`]: what to run; [`run`]: the runner, which simulates, solves and
//!   measures; [`results`]: what it measured, as plain data.
//! - [`figures`] (drawn by [`plots`]), [`report`] with its prose ([`reading`]): read
//!   the results and build one [`document::Document`], rendered to Markdown and HTML.

pub mod cell;
pub mod document;
pub mod figures;
mod fmt;
pub mod options;
pub mod paper;
pub mod plots;
pub mod reading;
pub mod report;
pub mod results;
pub mod run;

pub use cell::{
    CellOptions, SIM_TOOL_IN_EE, ValidationSample, corner_problem, honesty,
    imperfect_corner_problem, solved_model, true_model, validation_moves,
};
pub use options::{ExperimentOptions, MethodConfig, Methods};
pub use report::write_report;
pub use results::ExperimentResults;
pub use run::run_experiments;
