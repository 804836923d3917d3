//! The solves owner: solves of a session's stored captures, queued and run in the
//! background, their live progress, cancellation, and the calibrations they store.
//!
//! A solve job builds the calibration problem from the session's captures, solves on a
//! blocking thread (progress forwarded as events), and stores the result on the solve
//! and a new calibration version with its provenance (session and solve), in one store
//! transaction. A cancelled solve is marked `cancelled` at once; its result, when the
//! computation ends, is refused by the store and dropped.

use super::ServiceError;
use super::events::{Events, ServiceEvent, SolveProgress};
use super::storage;
use super::tasks::{Tasks, blocking, lock};
use crate::calib::{Calibration, Method, Problem, RobotNoise, SolveOptions, solve};
use crate::config::DataSection;
use crate::dataset::{Capture, DATASET_FORMAT, Dataset};
use crate::kinematics::gravity::Payload;
use crate::store::{
    CalibrationId, CalibrationRecord, CaptureRecord, NewSolve, Session, SessionId, SessionState,
    Solve, SolveId, SolveOutcome, SolveStatus, Store, StoreError,
};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::Instrument;

/// Least time between two progress events of one solve.
const PROGRESS_PERIOD: Duration = Duration::from_millis(100);

/// How long a solve keeps retrying a write while another program holds the database's
/// write lock: a finished solve's result is minutes of work (hours in the paper), not
/// to be thrown away because someone left a `sqlite3` shell open for a while.
const LOCK_PATIENCE: Duration = Duration::from_secs(300);

/// The solves owner (see the module doc).
/// How the daemon's solves treat the data (`[calibration]`, `[robot] payload_kg`).
#[derive(Debug, Clone, Copy)]
pub(super) struct SolveSettings {
    /// `robot_sigma`: how every solve treats the arm's reported poses.
    pub robot_noise: RobotNoise,
    /// `compliance`: whether `ba` estimates joint compliance under gravity.
    pub compliance: bool,
    /// The flange's payload for the gravity torques, where a session has none.
    pub payload: Option<Payload>,
}

pub(super) struct Solves {
    store: Store,
    events: Events,
    tasks: Tasks,
    /// Robot identity new calibrations are stored under.
    robot_name: String,
    /// `[data]`: busy timeout and reserve, for [`persist`].
    data: DataSection,
    /// `[calibration]` and the payload: how every solve treats the data.
    settings: SolveSettings,
    /// Last progress each solve of this process published.
    progress: Mutex<HashMap<SolveId, SolveProgress>>,
}

impl Solves {
    pub(super) fn new(
        store: Store,
        events: Events,
        tasks: Tasks,
        robot_name: String,
        data: DataSection,
        settings: SolveSettings,
    ) -> Self {
        Solves {
            store,
            events,
            tasks,
            robot_name,
            data,
            settings,
            progress: Mutex::new(HashMap::new()),
        }
    }

    /// Records a solve's progress and publishes it.
    fn publish(&self, p: SolveProgress) {
        lock(&self.progress).insert(p.solve, p.clone());
        self.events.send(ServiceEvent::Solve(p));
    }

    /// Runs solve `id` in the background.
    fn spawn(self: &Arc<Self>, id: SolveId) {
        let solves = self.clone();
        // A root span: the solve outlives the request (or restart) that queued it. The
        // session and method are filled in once the solve's row is read.
        let span = tracing::info_span!(
            parent: None,
            "solve",
            solve_id = id.0,
            session_id = tracing::field::Empty,
            method = tracing::field::Empty,
        );
        self.tasks
            .spawn(async move { run(&solves, id).await }.instrument(span));
    }

    /// Queues a solve of a session and runs it in the background.
    pub(super) async fn start(
        self: &Arc<Self>,
        session: SessionId,
        method: &str,
    ) -> Result<Solve, ServiceError> {
        let s = self.store.get_session(session).await?;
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
            .store
            .add_solve(NewSolve {
                session,
                method: method.to_string(),
                options: serde_json::json!({}),
            })
            .await?;
        let solve = self.store.get_solve(id).await?;
        self.spawn(id);
        Ok(solve)
    }

    /// Cancels a queued or running solve: it is marked `cancelled` at once and its
    /// result, when the computation ends, is dropped (no calibration is stored).
    pub(super) async fn cancel(&self, id: SolveId, actor: &str) -> Result<Solve, ServiceError> {
        let s = self.store.finish_solve(id, SolveOutcome::Cancelled).await?;
        self.store
            .audit(
                actor,
                "solve.cancel",
                Some(&format!("solve/{id}")),
                serde_json::json!({}),
            )
            .await?;
        self.publish(SolveProgress {
            solve: id,
            status: SolveStatus::Cancelled,
            iteration: None,
            cost: None,
            calibration: None,
            error: None,
        });
        Ok(s)
    }

    /// After a restart: solves left `queued` run now; a solve left `running` was cut
    /// off by the crash (its calibration is stored with it in one transaction, so it has
    /// none) and is marked failed, and the same solve is queued again.
    pub(super) async fn resume_after_restart(self: &Arc<Self>) -> Result<(), ServiceError> {
        for session in self.store.list_sessions().await? {
            for solve in self.store.list_solves(session.id).await? {
                let id = match solve.status {
                    SolveStatus::Queued => solve.id,
                    SolveStatus::Running => {
                        let again = self
                            .store
                            .add_solve(NewSolve {
                                session: solve.session,
                                method: solve.method.clone(),
                                options: solve.options.clone(),
                            })
                            .await?;
                        self.store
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
                tracing::info!(solve_id = id.0, "running solve after a restart");
                self.spawn(id);
            }
        }
        Ok(())
    }

    /// A solve with its live progress and the calibration it produced.
    pub(super) async fn view(
        &self,
        id: SolveId,
    ) -> Result<(Solve, Option<SolveProgress>, Option<CalibrationId>), ServiceError> {
        let solve = self.store.get_solve(id).await?;
        let progress = lock(&self.progress).get(&id).cloned();
        let calibration = match progress.as_ref().and_then(|p| p.calibration) {
            Some(c) => Some(c),
            None => self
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
    pub(super) async fn activate(
        &self,
        id: CalibrationId,
        actor: &str,
    ) -> Result<CalibrationRecord, ServiceError> {
        let c = self.store.activate_calibration(id).await?;
        self.store
            .audit(
                actor,
                "calibration.activate",
                Some(&format!("calibration/{id}")),
                serde_json::json!({"robot": c.robot, "version": c.version}),
            )
            .await?;
        Ok(c)
    }
}

/// Runs one of a solve's store writes, waiting out a database locked by another
/// program (retrying every `data.busy_timeout_ms`, 1-10 s, for up to
/// [`LOCK_PATIENCE`]) and, once, a full disk by giving up the reserve file; any other
/// error, or the same one again, is returned.
async fn persist<T, F, Fut>(solves: &Solves, what: &str, mut write: F) -> Result<T, StoreError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, StoreError>>,
{
    let deadline = Instant::now() + LOCK_PATIENCE;
    let retry = storage::lock_retry(&solves.data);
    let mut released = false;
    loop {
        match write().await {
            Err(e) if e.is_busy() && Instant::now() + retry < deadline => {
                tracing::warn!(
                    step = what,
                    error = %e,
                    retry_s = retry.as_secs_f64(),
                    "the database is locked by another program; retrying: close the program holding armcal.sqlite"
                );
                tokio::time::sleep(retry).await;
            }
            Err(e) if e.is_storage_full() && !released => {
                released = true;
                let store = solves.store.clone();
                match blocking(move || store.release_reserve()).await {
                    Ok(Ok(true)) => tracing::warn!(
                        step = what,
                        "the data disk is full; used its reserve to store the result: free space on the data disk"
                    ),
                    _ => return Err(e),
                }
            }
            r => return r,
        }
    }
}

/// The dataset of a session's stored captures (corners from their detections; images
/// are not read).
pub(super) fn session_dataset(session: &Session, captures: &[CaptureRecord]) -> Dataset {
    Dataset {
        format: DATASET_FORMAT.into(),
        robot: session.robot.clone(),
        board: session.board,
        camera: session.camera,
        nominal: session.nominal.clone(),
        payload: None,
        captures: captures
            .iter()
            .map(|c| Capture {
                id: c.key.clone(),
                placement: c.placement,
                split: c.split,
                joints: c.joints.clone(),
                flange_pose: c.flange_pose,
                image: c.image_path.clone(),
                depth: None,
                corners: c
                    .detection
                    .as_ref()
                    .filter(|d| d.found)
                    .and_then(|d| d.corners.clone()),
            })
            .collect(),
    }
}

async fn run(solves: &Solves, id: SolveId) {
    if let Err(e) = run_inner(solves, id).await {
        let message = e.to_string();
        tracing::warn!(error = %message, "solve failed");
        // A solve cancelled meanwhile stays cancelled (the store refuses the change).
        let failed = persist(solves, "recording the failure", || {
            solves
                .store
                .finish_solve(id, SolveOutcome::Failed(message.clone()))
        })
        .await;
        if failed.is_err() {
            return;
        }
        solves.publish(SolveProgress {
            solve: id,
            status: SolveStatus::Failed,
            iteration: None,
            cost: None,
            calibration: None,
            error: Some(message),
        });
    }
}

/// `robot_sigma` as a solve's log says it.
fn describe_robot_noise(n: &RobotNoise) -> String {
    match n {
        RobotNoise::Exact => "exact".into(),
        RobotNoise::Fixed(s) => format!("with errors of {:.3} mm / {:.4} deg", s.mm(), s.deg()),
        RobotNoise::Estimate { .. } => "with errors of a size the data tells".into(),
    }
}

async fn run_inner(solves: &Solves, id: SolveId) -> Result<(), ServiceError> {
    let store = &solves.store;
    let solve_row = persist(solves, "starting", || store.start_solve(id)).await?;
    let progress = |status, iteration, cost| SolveProgress {
        solve: id,
        status,
        iteration,
        cost,
        calibration: None,
        error: None,
    };
    solves.publish(progress(SolveStatus::Running, None, None));
    let span = tracing::Span::current();
    span.record("session_id", solve_row.session.0);
    span.record("method", solve_row.method.as_str());
    let session = store.get_session(solve_row.session).await?;
    let captures = store.list_captures(session.id).await?;
    let method =
        Method::parse(&solve_row.method, None).map_err(|reason| ServiceError::Invalid {
            what: format!("solve {id}"),
            reason,
        })?;
    let model = session.model().map_err(|e| ServiceError::Invalid {
        what: format!("solve {id}"),
        reason: format!("robot model '{}': {e}", session.robot),
    })?;
    let mut ds = session_dataset(&session, &captures);
    let settings = solves.settings;
    ds.payload = ds.payload.or(settings.payload);
    let robot_noise = settings.robot_noise;
    let compliance = settings.compliance && method == Method::Ba;
    let line = format!(
        "solving {} captures of session {} with {}, robot poses {}{}",
        captures.len(),
        session.id,
        method.name(),
        describe_robot_noise(&robot_noise),
        if compliance {
            match &ds.payload {
                Some(p) => format!(", joint compliance estimated (payload {:.3} kg)", p.mass_kg),
                None => ", joint compliance estimated (no payload declared)".into(),
            }
        } else {
            String::new()
        }
    );
    persist(solves, "logging", || store.append_solve_log(id, &line)).await?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let job = tokio::task::spawn_blocking(move || {
        let corners = ds.captures.iter().map(|c| c.corners.clone()).collect();
        let (problem, mut skipped) = Problem::from_dataset(&ds, model, corners);
        let mut last = Instant::now();
        let mut report = |iteration: usize, cost: f64| {
            if last.elapsed() >= PROGRESS_PERIOD {
                last = Instant::now();
                let _ = tx.send((iteration, cost));
            }
        };
        let opts = SolveOptions {
            robot_noise,
            compliance,
            ..SolveOptions::default()
        };
        let mut sol = solve(problem, method, &opts, &mut report)?;
        skipped.append(&mut sol.skipped);
        sol.skipped = skipped;
        Ok::<_, crate::calib::SolveError>(Calibration::from_solution(&sol))
    });
    while let Some((iteration, cost)) = rx.recv().await {
        solves.publish(progress(SolveStatus::Running, Some(iteration), Some(cost)));
    }
    let mut calibration = job
        .await
        .map_err(|e| ServiceError::Internal(format!("solve {id} panicked: {e}")))?
        .map_err(|e| ServiceError::Invalid {
            what: format!("solve {id}"),
            reason: e.to_string(),
        })?;
    calibration.nominal = session.nominal.clone();
    let rms = calibration.residuals.rms_px;
    let result = serde_json::json!({
        "rms_px": rms,
        "captures": captures.len(),
        "calibration": calibration,
    });
    let stored = persist(solves, "storing the result", || {
        store.complete_solve(id, &solves.robot_name, result.clone(), calibration.clone())
    })
    .await;
    let cal_id = match stored {
        Ok(c) => c,
        Err(StoreError::InvalidTransition { .. })
            if store.get_solve(id).await?.status == SolveStatus::Cancelled =>
        {
            // Cancelled while it ran: the result is dropped, nothing is stored.
            solves.publish(progress(SolveStatus::Cancelled, None, None));
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    tracing::info!(calibration_id = cal_id.0, rms_px = rms, "solve done");
    let line = format!("RMS {rms:.3} px; stored calibration {cal_id}");
    persist(solves, "logging", || store.append_solve_log(id, &line)).await?;
    solves.publish(SolveProgress {
        solve: id,
        status: SolveStatus::Done,
        iteration: None,
        cost: None,
        calibration: Some(cal_id),
        error: None,
    });
    Ok(())
}
