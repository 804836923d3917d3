//! [`ServiceError`]: what the service layer fails with. Structured like the store's
//! errors so the API maps variants to status codes without parsing text.

use crate::store::StoreError;

/// Errors of the service layer.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// From the store (not found, conflicts, invalid transitions, database).
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A request that does not fit the cell or the session.
    #[error("{what}: {reason}")]
    Invalid {
        /// What was checked.
        what: String,
        /// What is wrong and what to do.
        reason: String,
    },
    /// A request that conflicts with what is going on (the arm is busy, …).
    #[error("{what}: {reason}")]
    Conflict {
        /// What was asked.
        what: String,
        /// Why not now.
        reason: String,
    },
    /// The robot has no active calibration (what the kinematics routes need).
    #[error(
        "robot '{robot}' has no active calibration; solve a session and activate the result first"
    )]
    NoActiveCalibration {
        /// Robot identity.
        robot: String,
    },
    /// An export or a comparison of calibrations failed.
    #[error(transparent)]
    Export(#[from] crate::export::ExportError),
    /// A cron expression that does not parse.
    #[error(transparent)]
    Cron(#[from] crate::jobs::cron::CronError),
    /// Opening the cell failed.
    #[error("opening the cell: {0}")]
    Cell(#[source] CellError),
    /// A robot command failed.
    #[error("robot: {0}")]
    Robot(#[from] crate::hardware::RobotError),
    /// Something that should not happen (a task panicked, …).
    #[error("internal error: {0}")]
    Internal(String),
}

/// Why the cell could not be opened: the cause as its own module's error, so a caller
/// can tell a configuration to fix from hardware that did not answer.
#[derive(Debug, thiserror::Error)]
pub enum CellError {
    /// The configuration does not describe a cell that can be opened.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The robot or the camera could not be opened.
    #[error(transparent)]
    Open(#[from] crate::hardware::open::OpenError),
    /// The simulated cell could not be built from the world asked for.
    #[error(transparent)]
    Sim(#[from] crate::hardware::sim::SimCellError),
    /// The nominal kinematics (the controller's table, `calibration.conf`) could not
    /// be read.
    #[error(transparent)]
    Nominal(#[from] crate::hardware::ur::nominal::NominalError),
}

impl ServiceError {
    /// [`ServiceError::Cell`] of any of [`CellError`]'s causes.
    pub(crate) fn cell(e: impl Into<CellError>) -> Self {
        ServiceError::Cell(e.into())
    }
}
