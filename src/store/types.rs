//! Domain types of the store: typed ids, enumerations with their state machines, and
//! the records repository functions return. Row types (what SQLite hands back) live
//! next to the queries in each repository module and convert into these.

use crate::dataset::Split;
use crate::kinematics::{KinematicsError, NominalTable, RobotModel};
use crate::target::{BoardSpec, ImageSize};
use serde::{Deserialize, Serialize};
use std::fmt;

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, utoipa::ToSchema)]
        #[serde(transparent)]
        pub struct $name(pub i64);

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }
    };
}

id_type!(
    /// Id of a session.
    SessionId
);
id_type!(
    /// Id of a capture.
    CaptureId
);
id_type!(
    /// Id of a solve.
    SolveId
);
id_type!(
    /// Id of a calibration.
    CalibrationId
);
id_type!(
    /// Id of a validation.
    ValidationId
);
id_type!(
    /// Id of an audit-log entry.
    AuditId
);
id_type!(
    /// Id of an API token.
    TokenId
);
id_type!(
    /// Id of a schedule.
    ScheduleId
);
id_type!(
    /// Id of a run of a schedule.
    ScheduleRunId
);

/// Text enumerations stored in CHECK-constrained columns: `as_str` is the stored
/// spelling, `parse` its inverse.
macro_rules! text_enum {
    ($(#[$doc:meta])* $name:ident { $($(#[$vdoc:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum $name {
            $($(#[$vdoc])* #[serde(rename = $text)] $variant),+
        }

        // By hand: utoipa's derive does not see a `serde(rename)` whose value comes
        // from a macro argument and would document the Rust variant names.
        impl utoipa::PartialSchema for $name {
            fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::schema::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::schema::Type::String)
                    .enum_values(Some([$($text),+]))
                    .into()
            }
        }

        impl utoipa::ToSchema for $name {}

        impl $name {
            /// Every value.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// Stored spelling.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$variant => $text),+ }
            }

            /// From the stored spelling.
            pub fn parse(s: &str) -> Option<Self> {
                match s { $($text => Some($name::$variant),)+ _ => None }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

text_enum!(
    /// Life cycle of a capture session.
    SessionState {
        /// Made, nothing captured yet.
        Created = "created",
        /// Capturing.
        Running = "running",
        /// Interrupted by the operator; can resume.
        Paused = "paused",
        /// Finished (final).
        Done = "done",
        /// Stopped by the operator (final).
        Aborted = "aborted",
        /// Stopped by an error (final).
        Failed = "failed",
    }
);

impl SessionState {
    /// States reachable in one step.
    pub fn next(self) -> &'static [SessionState] {
        use SessionState::*;
        match self {
            Created => &[Running, Aborted],
            Running => &[Paused, Done, Aborted, Failed],
            Paused => &[Running, Aborted, Failed],
            Done | Aborted | Failed => &[],
        }
    }

    /// Whether captures may be added in this state.
    pub fn accepts_captures(self) -> bool {
        matches!(self, SessionState::Created | SessionState::Running)
    }
}

text_enum!(
    /// Life cycle of a solve (and of a job).
    SolveStatus {
        /// Waiting for a worker.
        Queued = "queued",
        /// Being solved.
        Running = "running",
        /// Finished with a result (final).
        Done = "done",
        /// Finished with an error (final).
        Failed = "failed",
        /// Stopped on request (final).
        Cancelled = "cancelled",
    }
);

impl SolveStatus {
    /// States reachable in one step.
    pub fn next(self) -> &'static [SolveStatus] {
        use SolveStatus::*;
        match self {
            Queued => &[Running, Cancelled],
            Running => &[Done, Failed, Cancelled],
            Done | Failed | Cancelled => &[],
        }
    }
}

text_enum!(
    /// Role of an API token; each role can do what the ones before it can.
    Role {
        /// Read only.
        Viewer = "viewer",
        /// Runs sessions and solves, activates calibrations.
        Operator = "operator",
        /// Everything, including tokens and schedules.
        Admin = "admin",
    }
);

text_enum!(
    /// Outcome of a validation.
    ValidationStatus {
        /// Within tolerance.
        Passed = "passed",
        /// Out of tolerance.
        Failed = "failed",
        /// Could not be evaluated.
        Error = "error",
    }
);

/// Comma-separated list of states for error messages.
pub(crate) fn list_states<T: fmt::Display>(states: &[T]) -> String {
    if states.is_empty() {
        "none (final state)".into()
    } else {
        states
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// What a new session is for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewSession {
    /// Free-form label.
    pub name: String,
    /// Robot model name (as in `dataset.json`).
    pub robot: String,
    /// Board geometry.
    pub board: BoardSpec,
    /// Camera resolution; every image must have this size.
    pub camera: ImageSize,
    /// Session parameters (planner settings and the like), any JSON object.
    pub parameters: serde_json::Value,
    /// The nominal kinematics captures are planned and solved with, when not the
    /// model file's (see [`NominalTable`]).
    pub nominal: Option<NominalTable>,
}

/// A stored session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Session {
    /// Id.
    pub id: SessionId,
    /// Label.
    pub name: String,
    /// Robot model name.
    pub robot: String,
    /// Board geometry.
    pub board: BoardSpec,
    /// Camera resolution.
    pub camera: ImageSize,
    /// Life-cycle state.
    pub state: SessionState,
    /// Why the session is in `state` and what to do, recorded with the state change
    /// (a pause the runner made for a robot fault or a full disk, a failure); None when
    /// no reason was recorded (a change asked for through the API, rows written before
    /// schema version 4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_message: Option<String>,
    /// Session parameters.
    pub parameters: serde_json::Value,
    /// The nominal kinematics this session's captures are planned and solved with
    /// (`source` and absolute MDH rows, joints then flange, metres and radians), when
    /// not the model file's: e.g. a UR controller's factory calibration
    /// (`robot.nominal`). Null: the model's published table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub nominal: Option<NominalTable>,
    /// Created, ms since the epoch.
    pub created_at_ms: i64,
    /// Last changed, ms since the epoch.
    pub updated_at_ms: i64,
}

impl Session {
    /// The session's robot model with its recorded nominal table, if any.
    pub fn model(&self) -> Result<RobotModel, KinematicsError> {
        RobotModel::load_with(&self.robot, self.nominal.as_ref())
    }
}

/// A board placement of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    /// Session.
    pub session: SessionId,
    /// Index (0-based).
    pub index: usize,
    /// Estimated `t_base_board`, row-major, metres, once known.
    pub board_pose: Option<[[f64; 4]; 4]>,
}

/// Result of chessboard detection on a capture's image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Detection {
    /// Whether the board was found.
    pub found: bool,
    /// Corners in OpenCV order, pixels (when found).
    #[serde(default)]
    pub corners: Option<Vec<[f64; 2]>>,
}

/// A capture to add: its pose data and the image bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct NewCapture {
    /// Client-supplied key, unique within the session: retrying with the same key and
    /// the same content returns the first capture's id instead of adding another.
    pub key: String,
    /// Board placement index.
    pub placement: usize,
    /// Train or test.
    pub split: Split,
    /// Joint angles, radians.
    pub joints: Option<Vec<f64>>,
    /// Controller-reported `t_base_ee`, row-major, metres.
    pub flange_pose: Option<[[f64; 4]; 4]>,
    /// Encoded colour image (PNG or JPEG) of the session's camera size.
    pub image_bytes: Vec<u8>,
    /// Encoded 16-bit depth PNG (mm) of the same size, if any.
    pub depth_bytes: Option<Vec<u8>>,
    /// When it was taken, ms since the epoch (now if `None`).
    pub captured_at_ms: Option<i64>,
    /// Detection result, if already detected.
    pub detection: Option<Detection>,
}

/// A stored capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CaptureRecord {
    /// Id.
    pub id: CaptureId,
    /// Session.
    pub session: SessionId,
    /// Client key (the dataset capture id).
    pub key: String,
    /// Order within the session.
    pub seq: usize,
    /// Placement index.
    pub placement: usize,
    /// Train or test.
    pub split: Split,
    /// Joint angles, radians.
    pub joints: Option<Vec<f64>>,
    /// Controller-reported `t_base_ee`.
    pub flange_pose: Option<[[f64; 4]; 4]>,
    /// Image path relative to the data directory.
    pub image_path: String,
    /// SHA-256 of the image file, lowercase hex.
    pub image_sha256: String,
    /// Depth image path relative to the data directory.
    pub depth_path: Option<String>,
    /// SHA-256 of the depth file.
    pub depth_sha256: Option<String>,
    /// When it was taken, ms since the epoch.
    pub captured_at_ms: i64,
    /// Detection result, if detected.
    pub detection: Option<Detection>,
}

/// A solve to queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewSolve {
    /// Session whose captures are solved.
    pub session: SessionId,
    /// Method name ([`crate::calib::Method::name`]).
    pub method: String,
    /// Solver options as JSON.
    pub options: serde_json::Value,
}

/// A stored solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Solve {
    /// Id.
    pub id: SolveId,
    /// Session.
    pub session: SessionId,
    /// Method name.
    pub method: String,
    /// Solver options.
    pub options: serde_json::Value,
    /// Status.
    pub status: SolveStatus,
    /// Result (e.g. `calibration.json` and report) once done.
    pub result: Option<serde_json::Value>,
    /// Error message once failed.
    pub error: Option<String>,
    /// Log text.
    pub log: String,
    /// armcal version that queued it.
    pub armcal_version: String,
    /// Queued, ms since the epoch.
    pub created_at_ms: i64,
    /// Started.
    pub started_at_ms: Option<i64>,
    /// Finished.
    pub finished_at_ms: Option<i64>,
}

/// How a running solve ended.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveOutcome {
    /// With a result.
    Done(serde_json::Value),
    /// With an error message.
    Failed(String),
    /// Cancelled on request.
    Cancelled,
}

/// A calibration to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewCalibration {
    /// Robot identity the calibration belongs to (versions count per robot).
    pub robot: String,
    /// Session it came from, if any.
    pub session: Option<SessionId>,
    /// Solve it came from, if any (must belong to `session`).
    pub solve: Option<SolveId>,
    /// `calibration.json`.
    pub calibration: crate::calib::Calibration,
}

/// A stored calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRecord {
    /// Id.
    pub id: CalibrationId,
    /// Robot identity.
    pub robot: String,
    /// Version, 1, 2, … per robot.
    pub version: i64,
    /// Whether it is the robot's active calibration.
    pub active: bool,
    /// Provenance: session.
    pub session: Option<SessionId>,
    /// Provenance: solve.
    pub solve: Option<SolveId>,
    /// `calibration.json`.
    pub calibration: crate::calib::Calibration,
    /// Stored, ms since the epoch.
    pub created_at_ms: i64,
    /// Last activated, ms since the epoch.
    pub activated_at_ms: Option<i64>,
}

/// A stored validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Validation {
    /// Id.
    pub id: ValidationId,
    /// Calibration validated.
    pub calibration: CalibrationId,
    /// Session whose data was used, if any.
    pub session: Option<SessionId>,
    /// Outcome.
    pub status: ValidationStatus,
    /// Metrics (the paper's 2D/3D errors and the like).
    pub metrics: serde_json::Value,
    /// When, ms since the epoch.
    pub created_at_ms: i64,
}

/// An audit-log entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEntry {
    /// Id (increasing).
    pub id: AuditId,
    /// When, ms since the epoch.
    pub at_ms: i64,
    /// Who (token name, `cli`, `scheduler`).
    pub actor: String,
    /// What (`calibration.activate`, …).
    pub action: String,
    /// On what (`calibration/3`), if anything.
    pub target: Option<String>,
    /// Details.
    pub detail: serde_json::Value,
}

/// An API token as stored (without the token itself).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ApiToken {
    /// Id.
    pub id: TokenId,
    /// Unique name.
    pub name: String,
    /// Role.
    pub role: Role,
    /// Created, ms since the epoch.
    pub created_at_ms: i64,
    /// Last successful verification.
    pub last_used_at_ms: Option<i64>,
    /// Revoked, if it was.
    pub revoked_at_ms: Option<i64>,
}

text_enum!(
    /// What a schedule runs.
    ScheduleKind {
        /// A full capture and solve.
        Recalibrate = "recalibrate",
        /// A short validation against the active calibration.
        DriftCheck = "drift-check",
    }
);

text_enum!(
    /// Outcome of a schedule's last run.
    RunResult {
        /// Completed.
        Ok = "ok",
        /// Completed with an error.
        Failed = "failed",
        /// Not run (robot busy, disabled meanwhile).
        Skipped = "skipped",
    }
);

/// A schedule to add.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewSchedule {
    /// Unique name.
    pub name: String,
    /// What it runs.
    pub kind: ScheduleKind,
    /// Cron expression (parsed by the jobs module; stored as text).
    pub cron: String,
    /// Parameters of the run.
    pub parameters: serde_json::Value,
    /// Whether it runs.
    pub enabled: bool,
}

/// A stored schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Id.
    pub id: ScheduleId,
    /// Unique name.
    pub name: String,
    /// What it runs.
    pub kind: ScheduleKind,
    /// Cron expression.
    pub cron: String,
    /// Parameters of the run.
    pub parameters: serde_json::Value,
    /// Whether it runs.
    pub enabled: bool,
    /// Last run, ms since the epoch.
    pub last_run_at_ms: Option<i64>,
    /// Created, ms since the epoch.
    pub created_at_ms: i64,
    /// Last changed through the API (not by runs), ms since the epoch.
    pub updated_at_ms: i64,
}

/// Changes to a schedule; `None` keeps a field.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScheduleUpdate {
    /// New unique name.
    pub name: Option<String>,
    /// New cron expression (checked by the caller).
    pub cron: Option<String>,
    /// New parameters (replace the old ones).
    pub parameters: Option<serde_json::Value>,
    /// Enable or disable.
    pub enabled: Option<bool>,
}

text_enum!(
    /// Outcome of a scheduled re-calibration run.
    Verdict {
        /// The new calibration agrees with the active one within the thresholds.
        Ok = "ok",
        /// It differs by more than a threshold: the cell has drifted.
        Drift = "drift",
        /// The run could not complete or its result is not trustworthy.
        Failed = "failed",
        /// Not run (the arm was busy).
        Skipped = "skipped",
    }
);

text_enum!(
    /// What started a schedule run.
    RunTrigger {
        /// The scheduler, at (or, after downtime, once after) a cron slot.
        Cron = "cron",
        /// `POST /api/v1/schedules/{id}/run`.
        Manual = "manual",
    }
);

text_enum!(
    /// Delivery of a run's result to the webhook.
    WebhookStatus {
        /// No webhook configured.
        None = "none",
        /// Being delivered (or the daemon stopped meanwhile).
        Pending = "pending",
        /// A 2xx answer was received.
        Delivered = "delivered",
        /// Every attempt failed.
        Failed = "failed",
    }
);

/// A stored run of a schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ScheduleRun {
    /// Id.
    pub id: ScheduleRunId,
    /// Schedule.
    #[serde(rename = "schedule_id")]
    pub schedule: ScheduleId,
    /// What started it.
    pub trigger: RunTrigger,
    /// The cron slot it is for, ms since the epoch (None for manual runs).
    pub due_at_ms: Option<i64>,
    /// Outcome; None while running.
    pub verdict: Option<Verdict>,
    /// Why this verdict.
    pub reason: Option<String>,
    /// Session captured.
    #[serde(rename = "session_id")]
    pub session: Option<SessionId>,
    /// Solve of that session.
    #[serde(rename = "solve_id")]
    pub solve: Option<SolveId>,
    /// Calibration produced.
    #[serde(rename = "calibration_id")]
    pub calibration: Option<CalibrationId>,
    /// Active calibration compared with.
    #[serde(rename = "compared_with_id")]
    pub compared_with: Option<CalibrationId>,
    /// Whether the new calibration was activated.
    pub activated: bool,
    /// Drift and error numbers.
    pub metrics: serde_json::Value,
    /// Webhook delivery.
    pub webhook_status: WebhookStatus,
    /// Webhook attempts made.
    pub webhook_attempts: u32,
    /// Last webhook error.
    pub webhook_error: Option<String>,
    /// When the webhook delivery ended, ms since the epoch.
    pub webhook_at_ms: Option<i64>,
    /// Started, ms since the epoch.
    pub started_at_ms: i64,
    /// Finished, ms since the epoch.
    pub finished_at_ms: Option<i64>,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// Verdict.
    pub verdict: Verdict,
    /// Why.
    pub reason: String,
    /// Session captured.
    pub session: Option<SessionId>,
    /// Solve.
    pub solve: Option<SolveId>,
    /// Calibration produced.
    pub calibration: Option<CalibrationId>,
    /// Active calibration compared with.
    pub compared_with: Option<CalibrationId>,
    /// Whether the new calibration was activated.
    pub activated: bool,
    /// Numbers.
    pub metrics: serde_json::Value,
}
