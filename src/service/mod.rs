//! The daemon's service layer: runs capture sessions, solves, scheduled re-calibrations
//! and validation moves on a cell and a store it is given, and publishes progress on a
//! broadcast channel. The API calls nothing else.
//!
//! [`Service::new`] takes an open [`Store`], the cell's hardware ([`CellParts`]: robot,
//! camera, optional simulated world) and [`ServiceSettings`]; it opens nothing itself,
//! so a test can hand it a scripted robot ([`crate::hardware::mock`]).
//! [`Service::start_with`] is the convenience that opens both from a configuration.
//!
//! # Parts and who owns what
//! [`Service`] is a facade: each public method delegates to one owner, and each owner
//! keeps its state private to its file, reached by the others only through its methods.
//!
//! | owner | state | file |
//! |---|---|---|
//! | cell | robot, camera, world; the motion lock and the session holding it | `cell.rs` |
//! | sessions | runners of this process, their progress, confirmed placements | `sessions/` |
//! | solves | live progress of solves | `solves.rs` |
//! | schedules | runs in progress, the scheduler loop and its wake-up | `schedules/` |
//! | validations | none (holds the arm for the move) | `validations.rs` |
//! | thumbnails | rendered thumbnails | `thumbnails.rs` |
//! | events, tasks | the broadcast channel; the background tasks | `events.rs`, `tasks.rs` |
//!
//! Reads that the API only formats have no owner and no state: `impl Service` blocks
//! in `calibrations.rs` (the parameter table, exports, comparisons, rollback, a
//! calibration's validations), `kinematics.rs` (FK and IK under the active
//! calibration) and `captures.rs` (a capture's stored image) use the store and the
//! facade's other methods.
//!
//! Owners depend on each other one way only: schedules use sessions and solves;
//! sessions, solves and validations use the cell, events and tasks; nothing uses
//! schedules but the facade.
//!
//! # Locking
//! - The motion lock is a tokio mutex held for as long as a motion owner lives (see
//!   below); it is only ever tried, never waited for, so a busy arm is a conflict.
//! - Every other lock is a std mutex around one map or set of one owner, held for a
//!   lookup or an update and never across an `.await` or a call into another owner.
//!   So no two of them are ever held at once and they cannot deadlock.
//! - Hardware calls block and run on the blocking pool, without any lock held (the
//!   motion lock excepted, which is what it is for).
//!
//! # Who moves the arm
//! One motion owner at a time: a session runner holds the cell's motion lock (an owned
//! tokio mutex guard) for as long as it lives, paused or not, so a second session
//! cannot start until the first is done, aborted or failed; a validation move holds it
//! for the move, and a scheduled run that finds it held is skipped.
//! [`Service::stop_robot`] does not take the lock: it stops the arm first, then pauses
//! the owning session.
//!
//! # The store is the source of truth
//! Session state changes requested through the API are written to the store first
//! (compare-and-set, so an invalid transition is refused with a 409) and then the runner
//! is woken; the runner re-reads the state at every capture boundary. When the runner
//! changes the state itself (a pause for a robot fault or a full disk, a failure), the
//! reason is written with the state in the same store write, and the session view reads
//! both from there, so no reader sees the new state without its reason. A capture that
//! was in flight when the session was paused is refused by the store (only `running`
//! sessions accept captures) and simply taken again on resume, under the same key.
//!
//! # Crash recovery
//! [`Service::new`] runs [`Store::recover`] and then restarts a runner for every
//! session left `running`. Capture keys are `p{placement}-{index}`; each placement's
//! located board pose is stored with the session and its poses are planned from it
//! deterministically, so a resumed runner skips the keys already stored and captures
//! the missing ones at the poses it would have used.

mod calibrations;
mod captures;
mod cell;
pub mod error;
mod events;
mod kinematics;
mod open;
mod schedules;
mod sessions;
mod settings;
mod solves;
mod storage;
mod tasks;
#[cfg(test)]
mod tests;
mod thumbnails;
mod tokens;
mod validations;

pub use calibrations::{
    CalibrationComparison, CalibrationDetail, DiffParameters, DiffSummary, DriftSampling,
    ExportFile, MAX_DRIFT_SAMPLES, ParameterRow, Rollback, parameter_table,
};
pub use captures::CaptureImage;
pub use cell::{CellParts, encode_and_detect};
pub use error::{CellError, ServiceError};
pub use events::{ScheduleRunView, ServiceEvent, SessionProgress, SkippedPose, SolveProgress};
pub use kinematics::{ActiveKinematics, ForwardKinematics, IK_TOLERANCE, InverseKinematics};
pub use open::ServiceOptions;
pub use schedules::{RunPlan, RunSummary, ScheduleChange, ScheduleRequest, ScheduleView};
pub use sessions::{SessionAction, SessionPlan, SessionRequest, SessionView};
pub use settings::ServiceSettings;
pub use thumbnails::{DEFAULT_THUMBNAIL_WIDTH, Png, THUMBNAIL_WIDTHS, render_thumbnail};
pub use tokens::{MAX_TOKEN_NAME, NewToken, TokenRequest};
pub use validations::ValidationRequest;

use crate::calib::{NoiseReport, Verdict};
use crate::hardware::sim::SimCell;
use crate::hardware::{CameraInfo, RobotStatus};
use crate::store::{
    CalibrationId, CalibrationRecord, RunTrigger, ScheduleId, ScheduleRun, Session, SessionId,
    Solve, SolveId, Store, Validation,
};
use serde::Serialize;
use std::sync::Arc;
use tokio::sync::broadcast;

/// `{"Ok": RobotStatus}` or `{"Err": "why"}`, as serde writes the `Result`.
fn robot_status_schema() -> utoipa::openapi::schema::Schema {
    use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, OneOfBuilder, Type};
    let closed = || Some(AdditionalProperties::FreeForm(false));
    let one_of = OneOfBuilder::new()
        .item(
            ObjectBuilder::new()
                .property("Ok", utoipa::openapi::Ref::from_schema_name("RobotStatus"))
                .required("Ok")
                .additional_properties(closed()),
        )
        .item(
            ObjectBuilder::new()
                .property(
                    "Err",
                    ObjectBuilder::new()
                        .schema_type(Type::String)
                        .description(Some("why the status could not be read")),
                )
                .required("Err")
                .additional_properties(closed()),
        )
        .build();
    utoipa::openapi::schema::Schema::OneOf(one_of)
}

/// Robot, camera and active calibration.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CellStatus {
    /// Robot model name (also the robot identity of calibrations).
    pub robot: String,
    /// Whether the cell is simulated.
    pub simulated: bool,
    /// Controller status as `{"Ok": RobotStatus}`, or `{"Err": why it could not be
    /// read}`.
    #[schema(schema_with = robot_status_schema)]
    pub robot_status: Result<RobotStatus, String>,
    /// Current joints, if readable.
    pub joints: Option<Vec<f64>>,
    /// Camera.
    pub camera: CameraInfo,
    /// Board placements the cell offers (simulated cell: its fixed boards).
    pub placements: Option<usize>,
    /// Session holding the arm, if any.
    pub motion_owner: Option<SessionId>,
    /// Active calibration of the robot.
    pub active_calibration: Option<CalibrationSummary>,
}

/// The short form of a stored calibration.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct CalibrationSummary {
    /// Id.
    pub id: CalibrationId,
    /// Robot identity.
    pub robot: String,
    /// Version per robot.
    pub version: i64,
    /// Whether active.
    pub active: bool,
    /// Method.
    pub method: String,
    /// Training RMS, px.
    pub rms_px: f64,
    /// Provenance: session.
    pub session: Option<SessionId>,
    /// Provenance: solve.
    pub solve: Option<SolveId>,
    /// Stored, ms since the epoch.
    pub created_at_ms: i64,
    /// Last activated.
    pub activated_at_ms: Option<i64>,
    /// The model check's verdict (`good`, `check`, `poor`: do the held-out captures
    /// and the robot poses agree with the model and its noise levels?); its reasons are
    /// in the calibration's `model_check`. Null for calibrations stored before the
    /// check existed and for methods without it.
    pub verdict: Option<Verdict>,
    /// The noise levels of the solve: corner noise (px, from the residuals) and the
    /// arm's pose error per capture beyond its kinematic model (mm and degrees, null
    /// when the poses were taken as exact; `estimated` says whether from the data or as
    /// configured). Null for calibrations stored before they were reported and for
    /// methods that do not model them.
    pub noise: Option<NoiseReport>,
}

impl From<&CalibrationRecord> for CalibrationSummary {
    fn from(c: &CalibrationRecord) -> Self {
        CalibrationSummary {
            id: c.id,
            robot: c.robot.clone(),
            version: c.version,
            active: c.active,
            method: c.calibration.method.clone(),
            rms_px: c.calibration.residuals.rms_px,
            session: c.session,
            solve: c.solve,
            created_at_ms: c.created_at_ms,
            activated_at_ms: c.activated_at_ms,
            verdict: c.calibration.model_check.as_ref().map(|m| m.verdict),
            noise: c.calibration.noise,
        }
    }
}

/// Handle to the service; cheap to clone.
#[derive(Clone)]
pub struct Service {
    parts: Arc<Parts>,
}

/// The owners (see the module doc).
struct Parts {
    store: Store,
    cell: Arc<cell::Cell>,
    events: events::Events,
    tasks: tasks::Tasks,
    sessions: Arc<sessions::Sessions>,
    solves: Arc<solves::Solves>,
    schedules: Arc<schedules::Schedules>,
    validations: validations::Validations,
    thumbnails: Arc<thumbnails::Thumbnails>,
}

impl Service {
    /// Starts the service on an open store and cell: recovers the store, marks
    /// schedule runs cut off by a stop as failed, resumes solves and sessions left
    /// running, and starts the scheduler loop. Needs a tokio runtime.
    pub async fn new(
        store: Store,
        cell: CellParts,
        settings: ServiceSettings,
    ) -> Result<Service, ServiceError> {
        if let Some(sim) = &cell.sim
            && sim.world().board != settings.board
        {
            return Err(ServiceError::Invalid {
                what: "the service settings".into(),
                reason: "their board is not the simulated world's; take it from the world (ServiceSettings::from_config does)".into(),
            });
        }
        let report = store.recover().await?;
        if !report.is_clean() {
            tracing::warn!(
                removed_images = report.removed_images.len(),
                removed_temp = report.removed_temp.len(),
                missing = report.missing.len(),
                "store recovery removed orphan images and temp files; referenced files are missing"
            );
        }
        let ServiceSettings {
            board,
            fixed_boards,
            motion_limits,
            settle,
            validation,
            schedules,
            data,
            nominal,
            robot_noise,
            compliance,
            payload,
        } = settings;
        let cell = Arc::new(cell::Cell::new(cell, motion_limits, settle));
        let events = events::Events::new();
        let tasks = tasks::Tasks::default();
        let thumbnails = Arc::new(thumbnails::Thumbnails::new(store.clone()));
        let sessions = Arc::new(sessions::Sessions::new(
            store.clone(),
            cell.clone(),
            events.clone(),
            tasks.clone(),
            thumbnails.clone(),
            sessions::CaptureSettings {
                board,
                fixed_boards,
                nominal,
                data: data.clone(),
            },
        ));
        let solves = Arc::new(solves::Solves::new(
            store.clone(),
            events.clone(),
            tasks.clone(),
            cell.robot_name().to_string(),
            data,
            solves::SolveSettings {
                robot_noise,
                compliance,
                payload,
            },
        ));
        let schedules = Arc::new(schedules::Schedules::new(
            store.clone(),
            cell.clone(),
            sessions.clone(),
            solves.clone(),
            events.clone(),
            tasks.clone(),
            schedules,
        ));
        let validations = validations::Validations::new(
            store.clone(),
            cell.clone(),
            events.clone(),
            board,
            validation,
        );
        let service = Service {
            parts: Arc::new(Parts {
                store,
                cell,
                events,
                tasks,
                sessions,
                solves,
                schedules,
                validations,
                thumbnails,
            }),
        };
        let p = &service.parts;
        p.schedules.interrupt_after_restart().await?;
        p.sessions.restore_reserve().await;
        p.solves.resume_after_restart().await?;
        p.sessions.resume_after_restart().await?;
        p.schedules.start_loop();
        Ok(service)
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.parts.store
    }

    /// The simulated cell, if the cell is simulated.
    pub fn sim(&self) -> Option<&SimCell> {
        self.parts.cell.sim()
    }

    /// Robot identity (model name) that calibrations are stored under.
    pub fn robot_name(&self) -> &str {
        self.parts.cell.robot_name()
    }

    /// Subscribes to progress events.
    pub fn subscribe(&self) -> broadcast::Receiver<ServiceEvent> {
        self.parts.events.subscribe()
    }

    /// Robot, camera and active calibration.
    pub async fn cell(&self) -> Result<CellStatus, ServiceError> {
        let cell = &self.parts.cell;
        let (status, joints) = cell.status().await?;
        let active = self
            .parts
            .store
            .active_calibration(cell.robot_name())
            .await?;
        Ok(CellStatus {
            robot: cell.robot_name().to_string(),
            simulated: cell.sim().is_some(),
            robot_status: status,
            joints,
            camera: cell.camera_info(),
            placements: cell.sim().map(|s| s.world().boards.len()),
            motion_owner: cell.owner(),
            active_calibration: active.as_ref().map(CalibrationSummary::from),
        })
    }

    /// Creates a session (state `created`) after checking the request against the cell.
    pub async fn create_session(&self, r: SessionRequest) -> Result<Session, ServiceError> {
        self.parts.sessions.create(r).await
    }

    /// A session with its progress; the message of a state the runner entered for a
    /// reason (a pause for a fault, a failure) is the one stored with that state.
    pub async fn session(&self, id: SessionId) -> Result<SessionView, ServiceError> {
        self.parts.sessions.view(id).await
    }

    /// Starts a created session: takes the arm and spawns its runner.
    pub async fn start_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        self.parts.sessions.start(id).await
    }

    /// Pauses a running session after its current capture.
    pub async fn pause_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        self.parts.sessions.pause(id).await
    }

    /// Resumes a paused session (restarting its runner if none is alive).
    pub async fn resume_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        self.parts.sessions.resume(id).await
    }

    /// Aborts a session: stored captures stay; the arm is stopped if it was moving for it.
    pub async fn abort_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        self.parts.sessions.abort(id).await
    }

    /// Applies `action` to session `id` (one of the four methods above).
    pub async fn session_action(
        &self,
        id: SessionId,
        action: SessionAction,
    ) -> Result<Session, ServiceError> {
        match action {
            SessionAction::Start => self.start_session(id).await,
            SessionAction::Pause => self.pause_session(id).await,
            SessionAction::Resume => self.resume_session(id).await,
            SessionAction::Abort => self.abort_session(id).await,
        }
    }

    /// The technician placed the board at position `placement` (0-based) of a session
    /// that asks for confirmations; its runner goes on to locate it.
    pub async fn confirm_placement(
        &self,
        id: SessionId,
        placement: usize,
        actor: &str,
    ) -> Result<(), ServiceError> {
        self.parts.sessions.confirm(id, placement, actor).await
    }

    /// Stops the arm at once, then pauses the session that owned it.
    pub async fn stop_robot(&self) -> Result<Option<SessionId>, ServiceError> {
        self.parts.sessions.stop_robot().await
    }

    /// Queues a solve of a session and runs it in the background.
    pub async fn start_solve(
        &self,
        session: SessionId,
        method: &str,
    ) -> Result<Solve, ServiceError> {
        self.parts.solves.start(session, method).await
    }

    /// Cancels a queued or running solve: it is marked `cancelled` at once and its
    /// result, when the computation ends, is dropped (no calibration is stored).
    pub async fn cancel_solve(&self, id: SolveId, actor: &str) -> Result<Solve, ServiceError> {
        self.parts.solves.cancel(id, actor).await
    }

    /// A solve with its live progress and the calibration it produced.
    pub async fn solve(
        &self,
        id: SolveId,
    ) -> Result<(Solve, Option<SolveProgress>, Option<CalibrationId>), ServiceError> {
        self.parts.solves.view(id).await
    }

    /// Activates a calibration and writes the audit log.
    pub async fn activate_calibration(
        &self,
        id: CalibrationId,
        actor: &str,
    ) -> Result<CalibrationRecord, ServiceError> {
        self.parts.solves.activate(id, actor).await
    }

    /// The `[schedules]` configuration.
    pub fn schedules_config(&self) -> &crate::config::SchedulesSection {
        self.parts.schedules.config()
    }

    /// Wakes the scheduler loop when notified.
    pub fn scheduler_wake(&self) -> Arc<tokio::sync::Notify> {
        self.parts.schedules.wake_handle()
    }

    /// Whether a run of schedule `id` is in progress in this process.
    pub fn schedule_running(&self, id: ScheduleId) -> bool {
        self.parts.schedules.is_running(id)
    }

    /// Creates a schedule after checking its cron expression and plan.
    pub async fn create_schedule(&self, r: ScheduleRequest) -> Result<ScheduleView, ServiceError> {
        self.parts.schedules.create(r).await
    }

    /// Changes a schedule.
    pub async fn update_schedule(
        &self,
        id: ScheduleId,
        c: ScheduleChange,
    ) -> Result<ScheduleView, ServiceError> {
        self.parts.schedules.update(id, c).await
    }

    /// Deletes a schedule and its runs. A run in progress finishes its session and
    /// solve but its result is not stored.
    pub async fn delete_schedule(&self, id: ScheduleId) -> Result<(), ServiceError> {
        self.parts.schedules.delete(id).await
    }

    /// One schedule with its last run.
    pub async fn schedule_view(&self, id: ScheduleId) -> Result<ScheduleView, ServiceError> {
        self.parts.schedules.view(id).await
    }

    /// Every schedule with its last run, by id.
    pub async fn schedule_views(&self) -> Result<Vec<ScheduleView>, ServiceError> {
        self.parts.schedules.views().await
    }

    /// The API / webhook form of a run.
    pub fn run_view(&self, schedule_name: &str, run: ScheduleRun) -> ScheduleRunView {
        self.parts.schedules.run_view(schedule_name, run)
    }

    /// Runs of a schedule, newest first.
    pub async fn schedule_runs(
        &self,
        id: ScheduleId,
        limit: u32,
    ) -> Result<Vec<ScheduleRunView>, ServiceError> {
        self.parts.schedules.runs(id, limit).await
    }

    /// Starts a run of schedule `id` in the background and returns its row (verdict
    /// pending). A run of the same schedule already in progress is a conflict. Cron
    /// runs mark the schedule fired (see [`crate::jobs::cron`]); manual runs do not
    /// move its cadence.
    pub async fn start_schedule_run(
        &self,
        id: ScheduleId,
        trigger: RunTrigger,
        due_at_ms: Option<i64>,
    ) -> Result<ScheduleRun, ServiceError> {
        self.parts.schedules.start_run(id, trigger, due_at_ms).await
    }

    /// The thumbnail of capture `id` at `width` px (see [`THUMBNAIL_WIDTHS`]), from the
    /// cache or rendered from the stored image.
    pub async fn thumbnail(
        &self,
        id: crate::store::CaptureId,
        width: u32,
    ) -> Result<Png, ServiceError> {
        self.parts.thumbnails.get(id, width).await
    }

    /// Runs the approach validation move with the robot's active calibration and stores
    /// the result. Requests that cannot start (no active calibration, arm busy, bad
    /// values) are errors and store nothing; a move that starts and then cannot be
    /// completed (board not found, unreachable, collision) is stored with status
    /// `error` and the reason.
    pub async fn run_validation(
        &self,
        req: ValidationRequest,
        actor: &str,
    ) -> Result<Validation, ServiceError> {
        self.parts.validations.run(req, actor).await
    }

    /// Stops background work (runners, solves, schedule runs, the scheduler) without
    /// changing stored states, as a crash would: used at shutdown, after which sessions
    /// resume on the next start.
    pub async fn shutdown(&self) {
        let moving = self.parts.cell.owner().is_some();
        let tasks = self.parts.tasks.abort_all();
        if moving {
            let _ = self.parts.cell.stop().await;
        }
        for t in tasks {
            let _ = t.await;
        }
    }
}
