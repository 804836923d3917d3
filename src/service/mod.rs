//! The daemon's service layer: owns the store, the cell (robot, camera and, when
//! simulated, the world) and the background work (capture sessions, solves), and
//! publishes progress on a broadcast channel. The API calls nothing else.
//!
//! # Who moves the arm
//! One motion owner at a time: a session runner holds [`Inner::motion`] (an owned
//! tokio mutex guard) for as long as it lives, paused or not, so a second session
//! cannot start until the first is done, aborted or failed. [`Service::stop_robot`] does
//! not take the lock: it stops the arm first, then pauses the owning session.
//!
//! # The store is the source of truth
//! Session state changes requested through the API are written to the store first
//! (compare-and-set, so an invalid transition is refused with a 409) and then the runner
//! is woken; the runner re-reads the state at every capture boundary. A capture that was
//! in flight when the session was paused is refused by the store (only `running`
//! sessions accept captures) and simply taken again on resume, under the same key.
//!
//! # Crash recovery
//! [`Service::start`] runs [`Store::recover`] and then restarts a runner for every
//! session left `running`. Capture keys are `p{placement}-{index}`; each placement's
//! located board pose is stored with the session and its poses are planned from it
//! deterministically, so a resumed runner skips the keys already stored and captures
//! the missing ones at the poses it would have used.

pub mod error;
mod placement;
mod runner;
mod schedules;
mod solver;
mod thumbnails;
mod validation;

pub use error::ServiceError;
pub use runner::{SessionPlan, SkippedPose, encode_and_detect};
pub use schedules::{
    RunPlan, RunSummary, ScheduleChange, ScheduleRequest, ScheduleRunView, ScheduleView,
};
pub use thumbnails::{DEFAULT_THUMBNAIL_WIDTH, Png, THUMBNAIL_WIDTHS, render_thumbnail};
pub use validation::ValidationRequest;

use crate::config::{ArmcalConfig, RobotKind};
use crate::hardware::sim::{SimCell, SimOptions};
use crate::hardware::{Camera, CameraInfo, MotionLimits, Robot, RobotStatus};
use crate::kinematics::NominalTable;
use crate::sim::WorldOptions;
use crate::store::{
    CalibrationId, CalibrationRecord, NewSession, NewSolve, Session, SessionId, SessionState,
    Solve, SolveId, Store,
};
use crate::target::{BoardSpec, ImageSize};
use serde::Serialize;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// How many events a slow SSE client may lag behind before it misses some.
const EVENT_BUFFER: usize = 256;

/// Everything [`Service::start_with`] needs.
#[derive(Debug, Clone)]
pub struct ServiceOptions {
    /// The configuration (robot, camera, sim sections are used).
    pub config: ArmcalConfig,
    /// Data directory of the store.
    pub data_dir: PathBuf,
    /// World of the simulated cell instead of `config.world_options()` (tests use
    /// small images to stay fast).
    pub world: Option<WorldOptions>,
    /// Simulated-cell options instead of `config.sim_options()`.
    pub sim: Option<SimOptions>,
    /// Extra wall-clock wait after a move before grabbing (vibration of a real arm).
    pub settle: Duration,
}

impl ServiceOptions {
    /// Defaults for a configuration and data directory.
    pub fn new(config: ArmcalConfig, data_dir: impl Into<PathBuf>) -> Self {
        ServiceOptions {
            config,
            data_dir: data_dir.into(),
            world: None,
            sim: None,
            settle: Duration::from_millis(20),
        }
    }
}

/// Progress of a capture session, as published and as returned by the API.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SessionProgress {
    /// Session.
    pub session: SessionId,
    /// State as last seen by the runner.
    pub state: SessionState,
    /// Captures stored.
    pub captured: usize,
    /// Poses planned in total (placements × (train + test poses)).
    pub total: usize,
    /// Poses skipped in this run, with the reason.
    pub skipped: Vec<SkippedPose>,
    /// Key being worked on.
    pub current: Option<String>,
    /// Latest stored capture.
    pub last_capture: Option<crate::store::CaptureId>,
    /// Last error or note.
    pub message: Option<String>,
    /// Placement the runner waits for the technician to place and confirm.
    pub awaiting_placement: Option<usize>,
}

/// Progress of a solve.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SolveProgress {
    /// Solve.
    pub solve: SolveId,
    /// Status.
    pub status: crate::store::SolveStatus,
    /// Optimiser iteration, when running.
    pub iteration: Option<usize>,
    /// Cost at that iteration.
    pub cost: Option<f64>,
    /// Calibration stored from it, when done.
    pub calibration: Option<CalibrationId>,
    /// Error, when failed.
    pub error: Option<String>,
}

/// What the event stream carries.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServiceEvent {
    /// A session changed or made progress.
    Session(SessionProgress),
    /// A solve changed or made progress.
    Solve(SolveProgress),
    /// A validation move finished (passed, failed or error).
    Validation(crate::store::Validation),
    /// The arm was stopped through the API.
    RobotStopped {
        /// Session that was paused because of it.
        paused_session: Option<SessionId>,
    },
    /// A scheduled re-calibration run finished (again when its webhook delivery ends).
    ScheduleRun(Box<ScheduleRunView>),
}

impl ServiceEvent {
    /// The SSE event name.
    pub fn kind(&self) -> &'static str {
        match self {
            ServiceEvent::Session(_) => "session",
            ServiceEvent::Solve(_) => "solve",
            ServiceEvent::Validation(_) => "validation",
            ServiceEvent::RobotStopped { .. } => "robot",
            ServiceEvent::ScheduleRun(_) => "schedule",
        }
    }
}

/// A new session as the API asks for it.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionRequest {
    /// Label (default `session`).
    #[serde(default)]
    pub name: Option<String>,
    /// Board placements to use (the first N of the cell).
    pub placements: usize,
    /// Training poses per placement.
    pub poses_per_placement: usize,
    /// Test poses per placement (split `test`).
    #[serde(default)]
    pub test_poses: usize,
    /// Seed of the pose sampler (default 0).
    #[serde(default)]
    pub seed: u64,
    /// Ask the technician to place the board at each position and confirm
    /// (`POST /sessions/{id}/placements/{n}/confirm`) before it is located (default
    /// false: boards mounted at fixed places, like the simulated cell's).
    #[serde(default)]
    pub confirm_placements: bool,
}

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
        }
    }
}

/// A session with its live progress.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct SessionView {
    /// The stored session.
    #[serde(flatten)]
    pub session: Session,
    /// Progress of its runner in this process, if one ran.
    pub progress: Option<SessionProgress>,
}

/// Handle to the service; cheap to clone.
#[derive(Clone)]
pub struct Service {
    inner: Arc<Inner>,
}

pub(crate) struct Inner {
    pub(crate) store: Store,
    pub(crate) robot: Arc<dyn Robot>,
    pub(crate) camera: Arc<dyn Camera>,
    pub(crate) sim: Option<SimCell>,
    pub(crate) robot_name: String,
    /// The nominal kinematics of `robot.nominal` when not the model file's; recorded
    /// in every session this process creates.
    pub(crate) nominal: Option<NominalTable>,
    pub(crate) board: BoardSpec,
    /// `t_base_board` of boards mounted at fixed places (`[board] fixed_poses`).
    pub(crate) fixed_boards: Vec<crate::geometry::Pose>,
    pub(crate) motion_limits: MotionLimits,
    pub(crate) settle: Duration,
    pub(crate) validation: crate::config::ValidationSection,
    /// Held by the session runner that owns the arm.
    pub(crate) motion: Arc<tokio::sync::Mutex<()>>,
    pub(crate) owner: Mutex<Option<SessionId>>,
    /// Wakes runners when their session's state changed (value: a change counter).
    pub(crate) runners: Mutex<HashMap<SessionId, watch::Sender<u64>>>,
    pub(crate) progress: Mutex<HashMap<SessionId, SessionProgress>>,
    pub(crate) solves: Mutex<HashMap<SolveId, SolveProgress>>,
    /// Placements confirmed by the technician: (session, placement index).
    pub(crate) confirmed: Mutex<std::collections::HashSet<(SessionId, usize)>>,
    pub(crate) events: broadcast::Sender<ServiceEvent>,
    pub(crate) tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
    /// `[schedules]` of the configuration.
    pub(crate) schedules: crate::config::SchedulesSection,
    /// Schedules with a run in progress in this process.
    pub(crate) schedule_runs: Mutex<std::collections::HashSet<crate::store::ScheduleId>>,
    /// Wakes the scheduler loop (a schedule changed, a run ended).
    pub(crate) scheduler_wake: Arc<tokio::sync::Notify>,
    /// Rendered capture thumbnails.
    pub(crate) thumbnails: thumbnails::ThumbnailCache,
    /// `[data]`: free-space floor and reserve size.
    pub(crate) data: crate::config::DataSection,
}

/// Ownership of the arm (a guard of [`Inner::motion`]).
struct Arm(#[allow(dead_code)] tokio::sync::OwnedMutexGuard<()>);

/// Locks a std mutex, ignoring poisoning (the data are plain maps).
pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Service {
    /// Opens the store in `data_dir` and the configured cell, recovers, and resumes
    /// sessions left running.
    pub async fn start(
        config: ArmcalConfig,
        data_dir: impl Into<PathBuf>,
    ) -> Result<Service, ServiceError> {
        Self::start_with(ServiceOptions::new(config, data_dir)).await
    }

    /// [`Service::start`] with every option.
    pub async fn start_with(opts: ServiceOptions) -> Result<Service, ServiceError> {
        let store = Store::open_with(
            &opts.data_dir,
            Duration::from_millis(opts.config.data.busy_timeout_ms),
        )
        .await?;
        let report = store.recover().await?;
        if !report.is_clean() {
            eprintln!(
                "armcal: store recovery removed {} orphan image(s) and {} temp file(s); {} referenced file(s) missing",
                report.removed_images.len(),
                report.removed_temp.len(),
                report.missing.len()
            );
        }
        let cfg = opts.config.clone();
        let world = opts.world.clone();
        let sim_opts = opts.sim.clone();
        let cell = tokio::task::spawn_blocking(move || open_cell(&cfg, world, sim_opts))
            .await
            .map_err(|e| ServiceError::Internal(format!("opening the cell: {e}")))??;
        let (robot, camera, sim) = cell;
        let robot_name = robot.model().to_string();
        // Read once at start: every session created by this process records it, so a
        // later solve starts from what the captures were planned with.
        let cfg = opts.config.clone();
        let nominal = tokio::task::spawn_blocking(move || {
            let spec = cfg.nominal_spec().map_err(|e| e.to_string())?;
            crate::hardware::ur::nominal::nominal_table(&spec).map_err(|e| e.to_string())
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("reading the nominal kinematics: {e}")))?
        .map_err(ServiceError::Cell)?;
        if let Some(n) = &nominal {
            eprintln!("armcal: nominal kinematics from {}", n.source);
        }
        let board = sim
            .as_ref()
            .map(|s| s.world().board)
            .unwrap_or_else(|| opts.config.board.spec());
        let fixed_boards = opts
            .config
            .board
            .fixed()
            .map_err(|e| ServiceError::Cell(e.to_string()))?;
        let (events, _) = broadcast::channel(EVENT_BUFFER);
        let service = Service {
            inner: Arc::new(Inner {
                store,
                robot,
                camera,
                sim,
                robot_name,
                nominal,
                board,
                fixed_boards,
                motion_limits: opts.config.robot.motion_limits(),
                settle: opts.settle,
                validation: opts.config.validation.clone(),
                motion: Arc::new(tokio::sync::Mutex::new(())),
                owner: Mutex::new(None),
                runners: Mutex::new(HashMap::new()),
                progress: Mutex::new(HashMap::new()),
                solves: Mutex::new(HashMap::new()),
                confirmed: Mutex::new(std::collections::HashSet::new()),
                events,
                tasks: Mutex::new(Vec::new()),
                schedules: opts.config.schedules.clone(),
                schedule_runs: Mutex::new(std::collections::HashSet::new()),
                scheduler_wake: Arc::new(tokio::sync::Notify::new()),
                thumbnails: thumbnails::ThumbnailCache::new(),
                data: opts.config.data.clone(),
            }),
        };
        let interrupted = service
            .inner
            .store
            .interrupt_schedule_runs(
                "the daemon stopped during this run; its session resumes on its own but is not solved by the schedule",
            )
            .await?;
        if interrupted > 0 {
            eprintln!(
                "armcal: {interrupted} schedule run(s) were interrupted by a stop and are recorded as failed"
            );
        }
        service.restore_reserve().await;
        service.resume_solves().await?;
        for s in service.inner.store.list_sessions().await? {
            if s.state == SessionState::Running {
                eprintln!("armcal: resuming session {} after a restart", s.id);
                let arm = service.take_arm(s.id)?;
                service.spawn_runner(s.id, arm);
            }
        }
        let scheduler = tokio::spawn(crate::jobs::run(service.clone()));
        service.track(scheduler);
        Ok(service)
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.inner.store
    }

    /// The simulated cell, if the cell is simulated.
    pub fn sim(&self) -> Option<&SimCell> {
        self.inner.sim.as_ref()
    }

    /// Robot identity (model name) that calibrations are stored under.
    pub fn robot_name(&self) -> &str {
        &self.inner.robot_name
    }

    /// Subscribes to progress events.
    pub fn subscribe(&self) -> broadcast::Receiver<ServiceEvent> {
        self.inner.events.subscribe()
    }

    pub(crate) fn publish(&self, e: ServiceEvent) {
        match &e {
            ServiceEvent::Session(p) => {
                lock(&self.inner.progress).insert(p.session, p.clone());
            }
            ServiceEvent::Solve(p) => {
                lock(&self.inner.solves).insert(p.solve, p.clone());
            }
            ServiceEvent::RobotStopped { .. }
            | ServiceEvent::Validation(_)
            | ServiceEvent::ScheduleRun(_) => {}
        }
        // No subscriber is fine.
        let _ = self.inner.events.send(e);
    }

    /// Robot, camera and active calibration.
    pub async fn cell(&self) -> Result<CellStatus, ServiceError> {
        let robot = self.inner.robot.clone();
        let (status, joints) = tokio::task::spawn_blocking(move || {
            (
                robot.status().map_err(|e| e.to_string()),
                robot.joint_state().ok().map(|j| j.positions),
            )
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("reading the robot: {e}")))?;
        let active = self
            .inner
            .store
            .active_calibration(&self.inner.robot_name)
            .await?;
        Ok(CellStatus {
            robot: self.inner.robot_name.clone(),
            simulated: self.inner.sim.is_some(),
            robot_status: status,
            joints,
            camera: self.inner.camera.info(),
            placements: self.inner.sim.as_ref().map(|s| s.world().boards.len()),
            motion_owner: *lock(&self.inner.owner),
            active_calibration: active.as_ref().map(CalibrationSummary::from),
        })
    }

    /// Creates a session (state `created`) after checking the request against the cell.
    pub async fn create_session(&self, r: SessionRequest) -> Result<Session, ServiceError> {
        self.check_session_request(&r)?;
        let info = self.inner.camera.info();
        let plan = SessionPlan {
            placements: r.placements,
            poses_per_placement: r.poses_per_placement,
            test_poses: r.test_poses,
            seed: r.seed,
            confirm_placements: r.confirm_placements,
        };
        let parameters = serde_json::to_value(&plan)
            .map_err(|e| ServiceError::Internal(format!("encoding a session plan: {e}")))?;
        let id = self
            .inner
            .store
            .create_session(NewSession {
                name: r
                    .name
                    .filter(|n| !n.trim().is_empty())
                    .unwrap_or_else(|| "session".into()),
                robot: self.inner.robot_name.clone(),
                board: self.inner.board,
                camera: ImageSize {
                    width: info.width,
                    height: info.height,
                },
                parameters,
                nominal: self.inner.nominal.clone(),
            })
            .await?;
        Ok(self.inner.store.get_session(id).await?)
    }

    /// Checks a session request against the cell (also used for schedules' plans).
    pub(crate) fn check_session_request(&self, r: &SessionRequest) -> Result<(), ServiceError> {
        let invalid = |reason: String| ServiceError::Invalid {
            what: "new session".into(),
            reason,
        };
        if r.placements == 0 || r.poses_per_placement == 0 {
            return Err(invalid(
                "placements and poses_per_placement must be at least 1".into(),
            ));
        }
        if r.poses_per_placement < 2 {
            return Err(invalid(
                "poses_per_placement must be at least 2: a placement needs two training captures to be solvable".into(),
            ));
        }
        // Saturating: both counts come from the request, and a wrapped sum of two huge
        // ones would pass the check (or panic in a debug build).
        if r.poses_per_placement.saturating_add(r.test_poses) > runner::MAX_POSES_PER_PLACEMENT {
            return Err(invalid(format!(
                "at most {} poses per placement (train + test)",
                runner::MAX_POSES_PER_PLACEMENT
            )));
        }
        let fixed = self.inner.fixed_boards.len();
        if let Some(sim) = &self.inner.sim {
            let n = sim.world().boards.len();
            if r.placements > n {
                return Err(invalid(format!(
                    "the simulated cell has {n} board placements; ask for at most {n} (or raise sim.placements in the config)"
                )));
            }
        } else if fixed == 0 && !r.confirm_placements {
            return Err(invalid(
                "on a real cell armcal cannot find the boards by itself: create the session with confirm_placements = true (the technician places each board, jogs the arm until the camera sees all of it and confirms), or list mounted boards in the config's [board] fixed_poses".into(),
            ));
        }
        if fixed > 0 && r.placements > fixed && !r.confirm_placements {
            return Err(invalid(format!(
                "the config lists {fixed} fixed board pose(s) ([board] fixed_poses); ask for at most {fixed} placements, or set confirm_placements = true to place the others by hand"
            )));
        }
        Ok(())
    }

    /// A session with its progress.
    pub async fn session(&self, id: SessionId) -> Result<SessionView, ServiceError> {
        let session = self.inner.store.get_session(id).await?;
        let progress = lock(&self.inner.progress).get(&id).cloned();
        Ok(SessionView { session, progress })
    }

    /// Starts a created session: takes the arm and spawns its runner.
    pub async fn start_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self.inner.store.get_session(id).await?;
        if s.state != SessionState::Created {
            let hint = if s.state == SessionState::Paused {
                "start; a paused session is resumed, not started"
            } else {
                "start; only a created session can be started"
            };
            return Err(refuse(&s, hint));
        }
        let arm = self.take_arm(id)?;
        let s = self
            .inner
            .store
            .set_session_state(id, SessionState::Running)
            .await?;
        self.spawn_runner(id, arm);
        Ok(s)
    }

    /// Pauses a running session after its current capture.
    pub async fn pause_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self
            .inner
            .store
            .set_session_state(id, SessionState::Paused)
            .await?;
        self.wake(id);
        Ok(s)
    }

    /// Resumes a paused session (restarting its runner if none is alive).
    pub async fn resume_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self.inner.store.get_session(id).await?;
        if s.state != SessionState::Paused {
            return Err(refuse(
                &s,
                "resume; only a paused session can be resumed (start a created one)",
            ));
        }
        let alive = lock(&self.inner.runners).contains_key(&id);
        let arm = if alive {
            None
        } else {
            Some(self.take_arm(id)?)
        };
        let s = self
            .inner
            .store
            .set_session_state(id, SessionState::Running)
            .await?;
        match arm {
            Some(arm) => self.spawn_runner(id, arm),
            None => self.wake(id),
        }
        Ok(s)
    }

    /// Aborts a session: stored captures stay; the arm is stopped if it was moving for it.
    pub async fn abort_session(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self
            .inner
            .store
            .set_session_state(id, SessionState::Aborted)
            .await?;
        if *lock(&self.inner.owner) == Some(id) {
            let robot = self.inner.robot.clone();
            let _ = tokio::task::spawn_blocking(move || robot.stop()).await;
        }
        self.wake(id);
        Ok(s)
    }

    /// The technician placed the board at position `placement` (0-based) of a session
    /// that asks for confirmations; its runner goes on to locate it.
    pub async fn confirm_placement(
        &self,
        id: SessionId,
        placement: usize,
        actor: &str,
    ) -> Result<(), ServiceError> {
        let s = self.inner.store.get_session(id).await?;
        let plan: SessionPlan =
            serde_json::from_value(s.parameters.clone()).map_err(|e| ServiceError::Invalid {
                what: format!("session {id}"),
                reason: format!("its parameters are not a capture plan ({e})"),
            })?;
        if placement >= plan.placements {
            return Err(ServiceError::Invalid {
                what: format!("confirming placement {placement} of session {id}"),
                reason: format!(
                    "the session has placements 0..{}; confirm one of those",
                    plan.placements
                ),
            });
        }
        if !plan.confirm_placements {
            return Err(ServiceError::Conflict {
                what: format!("confirming placement {placement} of session {id}"),
                reason: "this session uses fixed boards and asks for no confirmation".into(),
            });
        }
        if matches!(
            s.state,
            SessionState::Done | SessionState::Aborted | SessionState::Failed
        ) {
            return Err(ServiceError::Conflict {
                what: format!("confirming placement {placement} of session {id}"),
                reason: format!("the session is '{}'", s.state),
            });
        }
        lock(&self.inner.confirmed).insert((id, placement));
        self.inner
            .store
            .audit(
                actor,
                "placement.confirm",
                Some(&format!("session/{id}")),
                serde_json::json!({"placement": placement}),
            )
            .await?;
        self.wake(id);
        Ok(())
    }

    /// Stops the arm at once, then pauses the session that owned it.
    pub async fn stop_robot(&self) -> Result<Option<SessionId>, ServiceError> {
        let robot = self.inner.robot.clone();
        tokio::task::spawn_blocking(move || robot.stop())
            .await
            .map_err(|e| ServiceError::Internal(format!("stopping the robot: {e}")))??;
        let owner = *lock(&self.inner.owner);
        let mut paused = None;
        if let Some(id) = owner
            && self
                .inner
                .store
                .set_session_state(id, SessionState::Paused)
                .await
                .is_ok()
        {
            paused = Some(id);
            self.wake(id);
        }
        self.publish(ServiceEvent::RobotStopped {
            paused_session: paused,
        });
        Ok(paused)
    }

    /// Queues a solve of a session and runs it in the background.
    pub async fn start_solve(
        &self,
        session: SessionId,
        method: &str,
    ) -> Result<Solve, ServiceError> {
        let s = self.inner.store.get_session(session).await?;
        if matches!(s.state, SessionState::Running | SessionState::Created) {
            return Err(ServiceError::Conflict {
                what: format!("solving session {session}"),
                reason: format!(
                    "the session is '{}'; wait until it is done (or pause or abort it) before solving",
                    s.state
                ),
            });
        }
        let id = self
            .inner
            .store
            .add_solve(NewSolve {
                session,
                method: method.to_string(),
                options: serde_json::json!({}),
            })
            .await?;
        let solve = self.inner.store.get_solve(id).await?;
        let svc = self.clone();
        let handle = tokio::spawn(async move { solver::run(svc, id).await });
        self.track(handle);
        Ok(solve)
    }

    /// Cancels a queued or running solve: it is marked `cancelled` at once and its
    /// result, when the computation ends, is dropped (no calibration is stored).
    pub async fn cancel_solve(&self, id: SolveId, actor: &str) -> Result<Solve, ServiceError> {
        let s = self
            .inner
            .store
            .finish_solve(id, crate::store::SolveOutcome::Cancelled)
            .await?;
        self.inner
            .store
            .audit(
                actor,
                "solve.cancel",
                Some(&format!("solve/{id}")),
                serde_json::json!({}),
            )
            .await?;
        self.publish(ServiceEvent::Solve(SolveProgress {
            solve: id,
            status: crate::store::SolveStatus::Cancelled,
            iteration: None,
            cost: None,
            calibration: None,
            error: None,
        }));
        Ok(s)
    }

    /// After a restart: solves left `queued` run now; a solve left `running` was cut
    /// off by the crash (its calibration is stored with it in one transaction, so it has
    /// none) and is marked failed, and the same solve is queued again.
    async fn resume_solves(&self) -> Result<(), ServiceError> {
        use crate::store::{SolveOutcome, SolveStatus};
        for session in self.inner.store.list_sessions().await? {
            for solve in self.inner.store.list_solves(session.id).await? {
                let id = match solve.status {
                    SolveStatus::Queued => solve.id,
                    SolveStatus::Running => {
                        let again = self
                            .inner
                            .store
                            .add_solve(NewSolve {
                                session: solve.session,
                                method: solve.method.clone(),
                                options: solve.options.clone(),
                            })
                            .await?;
                        self.inner
                            .store
                            .finish_solve(
                                solve.id,
                                SolveOutcome::Failed(format!(
                                    "interrupted: the daemon stopped during this solve; it was queued again as solve {again}"
                                )),
                            )
                            .await?;
                        again
                    }
                    _ => continue,
                };
                eprintln!("armcal: running solve {id} after a restart");
                let svc = self.clone();
                let handle = tokio::spawn(async move { solver::run(svc, id).await });
                self.track(handle);
            }
        }
        Ok(())
    }

    /// A solve with its live progress and the calibration it produced.
    pub async fn solve(
        &self,
        id: SolveId,
    ) -> Result<(Solve, Option<SolveProgress>, Option<CalibrationId>), ServiceError> {
        let solve = self.inner.store.get_solve(id).await?;
        let progress = lock(&self.inner.solves).get(&id).cloned();
        let calibration = match progress.as_ref().and_then(|p| p.calibration) {
            Some(c) => Some(c),
            None => self
                .inner
                .store
                .list_calibrations(None)
                .await?
                .iter()
                .find(|c| c.solve == Some(id))
                .map(|c| c.id),
        };
        Ok((solve, progress, calibration))
    }

    /// Activates a calibration and writes the audit log.
    pub async fn activate_calibration(
        &self,
        id: CalibrationId,
        actor: &str,
    ) -> Result<CalibrationRecord, ServiceError> {
        let c = self.inner.store.activate_calibration(id).await?;
        self.inner
            .store
            .audit(
                actor,
                "calibration.activate",
                Some(&format!("calibration/{id}")),
                serde_json::json!({"robot": c.robot, "version": c.version}),
            )
            .await?;
        Ok(c)
    }

    /// Stops background work (runners and solves) without changing stored states, as
    /// a crash would: used at shutdown, after which sessions resume on the next start.
    pub async fn shutdown(&self) {
        let robot = self.inner.robot.clone();
        let moving = lock(&self.inner.owner).is_some();
        let tasks: Vec<_> = lock(&self.inner.tasks).drain(..).collect();
        for t in &tasks {
            t.abort();
        }
        if moving {
            let _ = tokio::task::spawn_blocking(move || robot.stop()).await;
        }
        for t in tasks {
            let _ = t.await;
        }
    }

    fn wake(&self, id: SessionId) {
        if let Some(tx) = lock(&self.inner.runners).get(&id) {
            tx.send_modify(|n| *n += 1);
        }
    }

    /// Ownership of the arm for a one-off motion (no session), or a conflict.
    fn take_arm_for(&self, what: &str) -> Result<Arm, ServiceError> {
        let guard =
            self.inner
                .motion
                .clone()
                .try_lock_owned()
                .map_err(|_| ServiceError::Conflict {
                    what: what.to_string(),
                    reason: match *lock(&self.inner.owner) {
                        Some(o) => {
                            format!("session {o} holds the arm; pause and wait, or abort it first")
                        }
                        None => "the arm is busy; retry in a moment".into(),
                    },
                })?;
        Ok(Arm(guard))
    }

    /// Takes the arm for session `id` (the one motion owner); released when the
    /// runner it is given to ends.
    fn take_arm(&self, id: SessionId) -> Result<Arm, ServiceError> {
        let guard =
            self.inner
                .motion
                .clone()
                .try_lock_owned()
                .map_err(|_| ServiceError::Conflict {
                    what: format!("running session {id}"),
                    reason: match *lock(&self.inner.owner) {
                        Some(o) => format!(
                            "session {o} holds the arm; wait for it to finish or abort it first"
                        ),
                        None => "the arm is busy; retry in a moment".into(),
                    },
                })?;
        *lock(&self.inner.owner) = Some(id);
        Ok(Arm(guard))
    }

    /// Spawns the runner of `id`, which owns `arm` until it ends.
    fn spawn_runner(&self, id: SessionId, arm: Arm) {
        let (tx, rx) = watch::channel(0u64);
        lock(&self.inner.runners).insert(id, tx);
        let svc = self.clone();
        let handle = tokio::spawn(async move {
            runner::run(svc.clone(), id, rx).await;
            lock(&svc.inner.runners).remove(&id);
            *lock(&svc.inner.owner) = None;
            drop(arm);
        });
        self.track(handle);
    }

    /// Creates the data disk's reserve file (`data.reserve_mb`) if it is missing and the
    /// disk has room for it above `data.min_free_mb`; see [`crate::store::RESERVE_FILE`].
    /// Writing it (up to `reserve_mb` of zeros, then fsync) runs off the async workers.
    pub(crate) async fn restore_reserve(&self) {
        let d = &self.inner.data;
        if d.reserve_mb == 0 {
            return;
        }
        let (store, bytes, keep) = (
            self.store().clone(),
            d.reserve_mb << 20,
            d.min_free_mb << 20,
        );
        match runner::blocking(move || store.ensure_reserve(bytes, keep)).await {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => eprintln!("armcal: could not create the data disk's reserve file: {e}"),
            Err(e) => eprintln!("armcal: creating the data disk's reserve file: {e}"),
        }
    }

    fn track(&self, handle: tokio::task::JoinHandle<()>) {
        let mut tasks = lock(&self.inner.tasks);
        tasks.retain(|t| !t.is_finished());
        tasks.push(handle);
    }
}

/// The store's invalid-transition error for an API action that does not apply.
fn refuse(s: &Session, action: &str) -> ServiceError {
    let allowed: Vec<&str> = s.state.next().iter().map(|t| t.as_str()).collect();
    ServiceError::Store(crate::store::StoreError::InvalidTransition {
        what: "session",
        id: s.id.0,
        from: s.state.to_string(),
        to: format!("{} ({action})", SessionState::Running),
        allowed: if allowed.is_empty() {
            "none (final state)".into()
        } else {
            allowed.join(", ")
        },
    })
}

type OpenedCell = (Arc<dyn Robot>, Arc<dyn Camera>, Option<SimCell>);

fn open_cell(
    cfg: &ArmcalConfig,
    world: Option<WorldOptions>,
    sim: Option<SimOptions>,
) -> Result<OpenedCell, ServiceError> {
    if cfg.robot.kind == RobotKind::Sim && (world.is_some() || sim.is_some()) {
        cfg.validate()
            .map_err(|e| ServiceError::Cell(e.to_string()))?;
        let cell = SimCell::from_world_options(
            &world.unwrap_or_else(|| cfg.world_options()),
            cfg.sim.seed,
            sim.unwrap_or_else(|| cfg.sim_options()),
        )
        .map_err(|e| ServiceError::Cell(e.to_string()))?;
        let robot: Arc<dyn Robot> = Arc::new(cell.robot());
        let camera: Arc<dyn Camera> = Arc::new(cell.camera());
        return Ok((robot, camera, Some(cell)));
    }
    let spec = cfg
        .cell_spec()
        .map_err(|e| ServiceError::Cell(e.to_string()))?;
    let c =
        crate::hardware::open::open_cell(spec).map_err(|e| ServiceError::Cell(e.to_string()))?;
    Ok((Arc::from(c.robot), Arc::from(c.camera), c.sim))
}
