//! Scheduled re-calibration: the schedules' CRUD as the API asks for it, and what one
//! run does. When a run happens is decided by [`crate::jobs`].
//!
//! # A run
//! 1. The robot's active calibration is what the run compares with; without one the
//!    run ends `failed` before moving anything.
//! 2. If the arm is busy (a session or a validation move holds the motion lock) the
//!    run ends `skipped`, with the reason.
//! 3. A short session is captured (the schedule's placements and poses; the sampler
//!    seed is the run id, so each run sees fresh poses) and solved with the schedule's
//!    method (default `ba`).
//! 4. The new calibration is compared with the active one:
//!    [`crate::export::prediction_drift`] between them (mm, mean and max over 500
//!    sampled poses), and the paper's metric ([`crate::calib::paper_metric`]) of the
//!    active and of the new calibration on the new session's test captures. The
//!    verdict follows [`crate::jobs::verdict`].
//! 5. With verdict `drift` and the schedule's `auto_activate`, the new calibration is
//!    activated (audit actor `scheduler`).
//! 6. The run row is finished, a [`ServiceEvent::ScheduleRun`] published and, if
//!    `[schedules] webhook_url` is set, the run's JSON ([`ScheduleRunView`]) POSTed
//!    with retries ([`crate::jobs::webhook`]); the delivery is recorded on the row and
//!    published again. Nothing in a run can stop the daemon: every failure becomes the
//!    run's verdict or its webhook status.
//!
//! A session or solve that has not ended after `[schedules] run_timeout_s` is aborted
//! and the run fails. A run interrupted by a stop of the daemon is recorded `failed`
//! at the next start (its session resumes like any other but is not solved for it).

use super::{Service, ServiceError, ServiceEvent, SessionRequest, lock, runner};
use crate::calib::{Method, Problem, paper_metric};
use crate::export::{DriftOptions, prediction_drift};
use crate::jobs::{cron, verdict, webhook};
use crate::store::{
    CalibrationId, NewSchedule, RunOutcome, RunTrigger, Schedule, ScheduleId, ScheduleKind,
    ScheduleRun, ScheduleUpdate, SessionId, SessionState, SolveStatus, Verdict, WebhookStatus,
    now_ms,
};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::time::{Duration, Instant};

/// Version tag of the run JSON (API, events and webhook).
pub const RUN_FORMAT: &str = "armcal-schedule-run/1";

/// Default placements of a schedule's session (fewer if the cell has fewer).
const DEFAULT_PLACEMENTS: usize = 3;
/// Default training poses per placement.
const DEFAULT_POSES: usize = 8;
/// Default test poses per placement (two make a pair for the paper's metric).
const DEFAULT_TEST_POSES: usize = 2;
/// How often a run looks at its session and solve.
const POLL: Duration = Duration::from_millis(200);
/// Longest schedule name.
const MAX_NAME: usize = 200;

/// What a run captures and solves; stored as the schedule's `parameters`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RunPlan {
    /// Solve method ([`Method::parse`] names).
    pub method: String,
    /// Board placements (the first N of the cell).
    pub placements: usize,
    /// Training poses per placement.
    pub poses_per_placement: usize,
    /// Test poses per placement.
    pub test_poses: usize,
    /// Activate the new calibration when the verdict is `drift`.
    pub auto_activate: bool,
}

/// `POST /api/v1/schedules`.
#[derive(Debug, Clone, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ScheduleRequest {
    /// Unique name.
    pub name: String,
    /// Cron expression, UTC (5 fields, or 6 with seconds first).
    pub cron: String,
    /// Solve method (default `ba`).
    #[serde(default)]
    pub method: Option<String>,
    /// Placements (default 3, or the cell's count if smaller).
    #[serde(default)]
    pub placements: Option<usize>,
    /// Training poses per placement (default 8).
    #[serde(default)]
    pub poses_per_placement: Option<usize>,
    /// Test poses per placement (default 2).
    #[serde(default)]
    pub test_poses: Option<usize>,
    /// Whether it runs (default true).
    #[serde(default)]
    pub enabled: Option<bool>,
    /// Activate the new calibration on verdict `drift` (default false).
    #[serde(default)]
    pub auto_activate: Option<bool>,
}

/// `PUT /api/v1/schedules/{id}`: the fields given are changed.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ScheduleChange {
    /// New unique name.
    #[serde(default)]
    pub name: Option<String>,
    /// New cron expression.
    #[serde(default)]
    pub cron: Option<String>,
    /// Solve method.
    #[serde(default)]
    pub method: Option<String>,
    /// Placements.
    #[serde(default)]
    pub placements: Option<usize>,
    /// Training poses per placement.
    #[serde(default)]
    pub poses_per_placement: Option<usize>,
    /// Test poses per placement.
    #[serde(default)]
    pub test_poses: Option<usize>,
    /// Whether it runs.
    #[serde(default)]
    pub enabled: Option<bool>,
    /// Activate on verdict `drift`.
    #[serde(default)]
    pub auto_activate: Option<bool>,
}

/// The last run of a schedule, short (what the dashboard's table shows).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RunSummary {
    /// Run id.
    pub id: crate::store::ScheduleRunId,
    /// Started, ms since the epoch.
    pub at_ms: i64,
    /// Finished, ms since the epoch (None while running).
    pub finished_at_ms: Option<i64>,
    /// Verdict (None while running).
    pub verdict: Option<Verdict>,
    /// Mean prediction drift, mm.
    pub drift_mm: Option<f64>,
    /// Largest sampled drift, mm.
    pub drift_max_mm: Option<f64>,
    /// The verdict's reason.
    pub message: Option<String>,
    /// Webhook delivery.
    pub webhook_status: WebhookStatus,
}

impl From<&ScheduleRun> for RunSummary {
    fn from(r: &ScheduleRun) -> Self {
        let drift = |k: &str| r.metrics["drift"][k].as_f64();
        RunSummary {
            id: r.id,
            at_ms: r.started_at_ms,
            finished_at_ms: r.finished_at_ms,
            verdict: r.verdict,
            drift_mm: drift("mean_mm"),
            drift_max_mm: drift("max_mm"),
            message: r.reason.clone(),
            webhook_status: r.webhook_status,
        }
    }
}

/// A schedule as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ScheduleView {
    /// Id.
    pub id: ScheduleId,
    /// Unique name.
    pub name: String,
    /// Cron expression, UTC.
    pub cron: String,
    /// Whether it runs.
    pub enabled: bool,
    /// The run parameters (method, placements, poses, auto_activate).
    #[serde(flatten)]
    pub plan: RunPlan,
    /// Next due time, ms since the epoch (None: disabled; in the past: due now).
    pub next_run_at_ms: Option<i64>,
    /// Whether a run is in progress.
    pub running: bool,
    /// The latest run.
    pub last_run: Option<RunSummary>,
    /// Created, ms since the epoch.
    pub created_at_ms: i64,
    /// Last changed, ms since the epoch.
    pub updated_at_ms: i64,
}

/// A run as the API, the event stream and the webhook carry it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ScheduleRunView {
    /// [`RUN_FORMAT`].
    pub format: &'static str,
    /// Robot identity.
    pub robot: String,
    /// Name of the schedule.
    pub schedule_name: String,
    /// The stored run.
    #[serde(flatten)]
    pub run: ScheduleRun,
}

impl RunPlan {
    fn from_parameters(s: &Schedule) -> Result<RunPlan, ServiceError> {
        serde_json::from_value(s.parameters.clone()).map_err(|e| ServiceError::Invalid {
            what: format!("schedule {}", s.id),
            reason: format!("its stored parameters are not a run plan ({e})"),
        })
    }
}

/// Removes a schedule from the running set and wakes the scheduler when dropped (also
/// when the run's task is aborted).
struct Running {
    svc: Service,
    id: ScheduleId,
}

impl Drop for Running {
    fn drop(&mut self) {
        lock(&self.svc.inner.schedule_runs).remove(&self.id);
        self.svc.inner.scheduler_wake.notify_one();
    }
}

impl Service {
    /// The `[schedules]` configuration.
    pub fn schedules_config(&self) -> &crate::config::SchedulesSection {
        &self.inner.schedules
    }

    /// Wakes the scheduler loop when notified.
    pub fn scheduler_wake(&self) -> std::sync::Arc<tokio::sync::Notify> {
        self.inner.scheduler_wake.clone()
    }

    /// Whether a run of schedule `id` is in progress in this process.
    pub fn schedule_running(&self, id: ScheduleId) -> bool {
        lock(&self.inner.schedule_runs).contains(&id)
    }

    fn check_plan(&self, plan: &RunPlan) -> Result<(), ServiceError> {
        Method::parse(&plan.method, None).map_err(|reason| ServiceError::Invalid {
            what: "schedule method".into(),
            reason,
        })?;
        self.check_session_request(&SessionRequest {
            name: None,
            placements: plan.placements,
            poses_per_placement: plan.poses_per_placement,
            test_poses: plan.test_poses,
            seed: 0,
            confirm_placements: false,
        })
    }

    fn check_name(name: &str) -> Result<String, ServiceError> {
        let name = name.trim();
        if name.is_empty() || name.chars().count() > MAX_NAME {
            return Err(ServiceError::Invalid {
                what: "schedule name".into(),
                reason: format!("give 1 to {MAX_NAME} characters"),
            });
        }
        Ok(name.to_string())
    }

    /// Creates a schedule after checking its cron expression and plan.
    pub async fn create_schedule(&self, r: ScheduleRequest) -> Result<ScheduleView, ServiceError> {
        let name = Self::check_name(&r.name)?;
        cron::parse(&r.cron)?;
        let cell_placements = self
            .inner
            .sim
            .as_ref()
            .map(|s| s.world().boards.len())
            .unwrap_or(DEFAULT_PLACEMENTS);
        let plan = RunPlan {
            method: r.method.unwrap_or_else(|| "ba".into()),
            placements: r
                .placements
                .unwrap_or(DEFAULT_PLACEMENTS.min(cell_placements)),
            poses_per_placement: r.poses_per_placement.unwrap_or(DEFAULT_POSES),
            test_poses: r.test_poses.unwrap_or(DEFAULT_TEST_POSES),
            auto_activate: r.auto_activate.unwrap_or(false),
        };
        self.check_plan(&plan)?;
        let id = self
            .inner
            .store
            .add_schedule(NewSchedule {
                name,
                kind: ScheduleKind::Recalibrate,
                cron: r.cron.trim().to_string(),
                parameters: json!(plan),
                enabled: r.enabled.unwrap_or(true),
            })
            .await?;
        self.inner.scheduler_wake.notify_one();
        self.schedule_view(id).await
    }

    /// Changes a schedule.
    pub async fn update_schedule(
        &self,
        id: ScheduleId,
        c: ScheduleChange,
    ) -> Result<ScheduleView, ServiceError> {
        let s = self.inner.store.get_schedule(id).await?;
        let mut plan = RunPlan::from_parameters(&s)?;
        let name = c.name.as_deref().map(Self::check_name).transpose()?;
        if let Some(expr) = &c.cron {
            cron::parse(expr)?;
        }
        if let Some(m) = c.method {
            plan.method = m;
        }
        if let Some(v) = c.placements {
            plan.placements = v;
        }
        if let Some(v) = c.poses_per_placement {
            plan.poses_per_placement = v;
        }
        if let Some(v) = c.test_poses {
            plan.test_poses = v;
        }
        if let Some(v) = c.auto_activate {
            plan.auto_activate = v;
        }
        self.check_plan(&plan)?;
        self.inner
            .store
            .update_schedule(
                id,
                ScheduleUpdate {
                    name,
                    cron: c.cron,
                    parameters: Some(json!(plan)),
                    enabled: c.enabled,
                },
            )
            .await?;
        self.inner.scheduler_wake.notify_one();
        self.schedule_view(id).await
    }

    /// Deletes a schedule and its runs. A run in progress finishes its session and
    /// solve but its result is not stored.
    pub async fn delete_schedule(&self, id: ScheduleId) -> Result<(), ServiceError> {
        self.inner.store.delete_schedule(id).await?;
        self.inner.scheduler_wake.notify_one();
        Ok(())
    }

    fn view_of(
        &self,
        s: Schedule,
        last: Option<&ScheduleRun>,
    ) -> Result<ScheduleView, ServiceError> {
        let plan = RunPlan::from_parameters(&s)?;
        let next_run_at_ms = if s.enabled {
            cron::parse(&s.cron).ok().and_then(|spec| {
                cron::next_due(&spec, s.last_run_at_ms.unwrap_or(0).max(s.updated_at_ms))
                    .map(|t| t.timestamp_millis())
            })
        } else {
            None
        };
        Ok(ScheduleView {
            id: s.id,
            running: self.schedule_running(s.id),
            name: s.name,
            cron: s.cron,
            enabled: s.enabled,
            plan,
            next_run_at_ms,
            last_run: last.map(RunSummary::from),
            created_at_ms: s.created_at_ms,
            updated_at_ms: s.updated_at_ms,
        })
    }

    /// One schedule with its last run.
    pub async fn schedule_view(&self, id: ScheduleId) -> Result<ScheduleView, ServiceError> {
        let s = self.inner.store.get_schedule(id).await?;
        let last = self.inner.store.list_schedule_runs(id, 1).await?;
        self.view_of(s, last.first())
    }

    /// Every schedule with its last run, by id.
    pub async fn schedule_views(&self) -> Result<Vec<ScheduleView>, ServiceError> {
        let last = self.inner.store.last_schedule_runs().await?;
        self.inner
            .store
            .list_schedules()
            .await?
            .into_iter()
            .filter(|s| s.kind == ScheduleKind::Recalibrate)
            .map(|s| {
                let l = last.get(&s.id);
                self.view_of(s, l)
            })
            .collect()
    }

    /// The API / webhook form of a run.
    pub fn run_view(&self, schedule_name: &str, run: ScheduleRun) -> ScheduleRunView {
        ScheduleRunView {
            format: RUN_FORMAT,
            robot: self.inner.robot_name.clone(),
            schedule_name: schedule_name.to_string(),
            run,
        }
    }

    /// Runs of a schedule, newest first.
    pub async fn schedule_runs(
        &self,
        id: ScheduleId,
        limit: u32,
    ) -> Result<Vec<ScheduleRunView>, ServiceError> {
        let s = self.inner.store.get_schedule(id).await?;
        Ok(self
            .inner
            .store
            .list_schedule_runs(id, limit)
            .await?
            .into_iter()
            .map(|r| self.run_view(&s.name, r))
            .collect())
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
        let s = self.inner.store.get_schedule(id).await?;
        let plan = RunPlan::from_parameters(&s)?;
        if !lock(&self.inner.schedule_runs).insert(id) {
            return Err(ServiceError::Conflict {
                what: format!("running schedule {id}"),
                reason: "a run of it is in progress; wait for it to end (GET its runs)".into(),
            });
        }
        let running = Running {
            svc: self.clone(),
            id,
        };
        if trigger == RunTrigger::Cron {
            self.inner.store.mark_schedule_fired(id, now_ms()).await?;
        }
        let run = self
            .inner
            .store
            .add_schedule_run(id, trigger, due_at_ms)
            .await?;
        let svc = self.clone();
        let row = run.clone();
        let handle = tokio::spawn(async move {
            svc.finish_run(s, plan, row, running).await;
        });
        self.track(handle);
        Ok(run)
    }

    async fn finish_run(&self, s: Schedule, plan: RunPlan, run: ScheduleRun, running: Running) {
        let mut o = RunOutcome {
            verdict: Verdict::Failed,
            reason: String::new(),
            session: None,
            solve: None,
            calibration: None,
            compared_with: None,
            activated: false,
            metrics: json!({}),
        };
        if let Err(e) = self.execute(&s, &plan, &run, &mut o).await {
            o.verdict = Verdict::Failed;
            o.reason = e.to_string();
        }
        let url = self.inner.schedules.webhook_url.clone();
        let webhook = if url.is_some() {
            WebhookStatus::Pending
        } else {
            WebhookStatus::None
        };
        let store = &self.inner.store;
        let finished = match store.finish_schedule_run(run.id, &o, webhook).await {
            Ok(r) => r,
            Err(e) => {
                eprintln!(
                    "armcal scheduler: run {} of schedule {} could not be stored: {e}",
                    run.id, s.id
                );
                return;
            }
        };
        let _ = store
            .audit(
                "scheduler",
                "schedule.run",
                Some(&format!("schedule/{}", s.id)),
                json!({"run": run.id, "trigger": run.trigger, "verdict": o.verdict, "reason": o.reason,
                       "calibration": o.calibration, "activated": o.activated}),
            )
            .await;
        drop(running);
        let view = self.run_view(&s.name, finished);
        self.publish(ServiceEvent::ScheduleRun(Box::new(view.clone())));
        let Some(url) = url else { return };
        let cfg = &self.inner.schedules;
        let delivery = match reqwest::Client::builder()
            .timeout(Duration::from_secs_f64(cfg.webhook_timeout_s))
            .build()
        {
            Ok(client) => {
                let body = json!(view);
                let delays = webhook::backoff_delays(cfg.webhook_retries, cfg.webhook_backoff_s);
                let signing = cfg.webhook_secret.as_ref().map(|secret| webhook::Signing {
                    secret: secret.0.as_bytes().to_vec(),
                    // Row ids restart with a new data directory; the start time
                    // keeps ids of two installations apart.
                    delivery_id: format!("schedule-run-{}-{}", run.id, run.started_at_ms),
                });
                webhook::deliver(&client, &url, &body, &delays, signing.as_ref()).await
            }
            Err(e) => webhook::Delivery {
                delivered: false,
                attempts: 0,
                errors: vec![webhook::AttemptError::Transport(format!(
                    "building the HTTP client: {e}"
                ))],
            },
        };
        let (status, error) = if delivery.delivered {
            (WebhookStatus::Delivered, None)
        } else {
            eprintln!(
                "armcal scheduler: webhook for run {} failed after {} attempt(s)",
                run.id, delivery.attempts
            );
            (
                WebhookStatus::Failed,
                delivery.errors.last().map(|e| e.to_string()),
            )
        };
        // The errors of attempts that were retried successfully are kept too.
        let error = error.or_else(|| {
            (!delivery.errors.is_empty()).then(|| {
                format!(
                    "delivered after {} failed attempt(s); first: {}",
                    delivery.errors.len(),
                    delivery.errors[0]
                )
            })
        });
        match store
            .set_run_webhook(run.id, status, delivery.attempts, error.as_deref())
            .await
        {
            Ok(r) => self.publish(ServiceEvent::ScheduleRun(Box::new(
                self.run_view(&s.name, r),
            ))),
            Err(e) => eprintln!(
                "armcal scheduler: recording the webhook of run {}: {e}",
                run.id
            ),
        }
    }

    /// Steps 1-5 of the module doc; fills `o` as it goes. `Err` = verdict `failed`.
    async fn execute(
        &self,
        s: &Schedule,
        plan: &RunPlan,
        run: &ScheduleRun,
        o: &mut RunOutcome,
    ) -> Result<(), ServiceError> {
        let store = &self.inner.store;
        let robot = self.inner.robot_name.clone();
        let Some(active) = store.active_calibration(&robot).await? else {
            o.reason = format!(
                "robot '{robot}' has no active calibration to compare with; solve a session and activate it first"
            );
            return Ok(());
        };
        o.compared_with = Some(active.id);
        // Busy arm: skipped (the lock is only tried, then released for the runner).
        if self.inner.motion.clone().try_lock_owned().is_err() {
            o.verdict = Verdict::Skipped;
            o.reason = match *lock(&self.inner.owner) {
                Some(owner) => format!("the arm is busy: session {owner} holds it"),
                None => "the arm is busy (a validation move or another run holds it)".into(),
            };
            return Ok(());
        }
        let session = self
            .create_session(SessionRequest {
                name: Some(format!("schedule '{}' run {}", s.name, run.id)),
                placements: plan.placements,
                poses_per_placement: plan.poses_per_placement,
                test_poses: plan.test_poses,
                seed: run.id.0 as u64,
                // Unattended: scheduled runs use the boards where they are.
                confirm_placements: false,
            })
            .await?;
        o.session = Some(session.id);
        store
            .link_schedule_run(run.id, Some(session.id), None)
            .await?;
        if let Err(e) = self.start_session(session.id).await {
            let _ = self.abort_session(session.id).await;
            if let ServiceError::Conflict { reason, .. } = &e {
                o.verdict = Verdict::Skipped;
                o.reason = format!("the arm is busy: {reason}");
                return Ok(());
            }
            return Err(e);
        }
        let deadline = Instant::now() + Duration::from_secs_f64(self.inner.schedules.run_timeout_s);
        self.wait_session(session.id, deadline).await?;
        let solve = self.start_solve(session.id, &plan.method).await?;
        o.solve = Some(solve.id);
        store
            .link_schedule_run(run.id, None, Some(solve.id))
            .await?;
        let new_id = self.wait_solve(solve.id, deadline).await?;
        o.calibration = Some(new_id);
        let new = store.get_calibration(new_id).await?;
        let session = store.get_session(session.id).await?;
        let captures = store.list_captures(session.id).await?;
        let ds = super::solver::session_dataset(&session, &captures);
        let (active_cal, new_cal) = (active.calibration.clone(), new.calibration.clone());
        let model_name = session.robot.clone();
        let model = session.model();
        let numbers = runner::blocking(move || -> Result<_, String> {
            let model = model.map_err(|e| format!("robot model '{model_name}': {e}"))?;
            let drift = prediction_drift(&model, &active_cal, &new_cal, &DriftOptions::default())
                .map_err(|e| format!("prediction drift: {e}"))?;
            let corners = ds.captures.iter().map(|c| c.corners.clone()).collect();
            let (problem, _) = Problem::from_dataset(&ds, model.clone(), corners);
            let arm = |c: &crate::calib::Calibration| {
                c.camera_arm(&model.nominal)
                    .map_err(|e| format!("calibration: {e}"))
            };
            let old = paper_metric(&problem, &arm(&active_cal)?);
            let fresh = paper_metric(&problem, &arm(&new_cal)?);
            Ok((drift, old, fresh))
        })
        .await?
        .map_err(|reason| ServiceError::Invalid {
            what: format!(
                "comparing calibration {new_id} with the active {}",
                active.id
            ),
            reason,
        })?;
        let (drift, old, fresh) = numbers;
        let cmp = verdict::Comparison {
            drift_mean_mm: drift.mean_mm,
            drift_max_mm: drift.max_mm,
            active_error_mm: (old.pairs > 0).then_some(old.err3d_mm.mean),
            new_rms_px: new.calibration.residuals.rms_px,
        };
        let t = &self.inner.schedules;
        let (v, reason) = verdict::verdict(&cmp, t);
        o.verdict = v;
        o.reason = reason;
        o.metrics = json!({
            "drift": drift,
            "active_on_new_data": old,
            "new_on_new_data": fresh,
            "new_rms_px": cmp.new_rms_px,
            "captures": captures.len(),
            "method": plan.method,
            "thresholds": {
                "drift_mm": t.drift_mm,
                "drift_max_mm": t.drift_max_mm,
                "error_mm": t.error_mm,
                "max_rms_px": t.max_rms_px,
            },
        });
        if v == Verdict::Drift && plan.auto_activate {
            self.activate_calibration(new_id, "scheduler").await?;
            o.activated = true;
            o.reason
                .push_str(&format!("; activated calibration {new_id}"));
        }
        Ok(())
    }

    async fn wait_session(&self, id: SessionId, deadline: Instant) -> Result<(), ServiceError> {
        loop {
            let s = self.inner.store.get_session(id).await?;
            match s.state {
                SessionState::Done => return Ok(()),
                SessionState::Aborted | SessionState::Failed => {
                    let why = lock(&self.inner.progress)
                        .get(&id)
                        .and_then(|p| p.message.clone())
                        .unwrap_or_default();
                    return Err(ServiceError::Invalid {
                        what: format!("session {id}"),
                        reason: format!("it ended '{}' {why}", s.state)
                            .trim_end()
                            .to_string(),
                    });
                }
                SessionState::Created | SessionState::Running | SessionState::Paused => {}
            }
            if Instant::now() >= deadline {
                let _ = self.abort_session(id).await;
                // A session paused by a fault says why (robot, full disk).
                let why = lock(&self.inner.progress)
                    .get(&id)
                    .and_then(|p| p.message.clone())
                    .map(|m| format!(": {m}"))
                    .unwrap_or_default();
                return Err(ServiceError::Invalid {
                    what: format!("session {id}"),
                    reason: format!(
                        "not done after run_timeout_s = {} s (state '{}'{why}); aborted",
                        self.inner.schedules.run_timeout_s, s.state
                    ),
                });
            }
            tokio::time::sleep(POLL).await;
        }
    }

    async fn wait_solve(
        &self,
        id: crate::store::SolveId,
        deadline: Instant,
    ) -> Result<CalibrationId, ServiceError> {
        loop {
            let (solve, progress, calibration) = self.solve(id).await?;
            match (solve.status, calibration) {
                (SolveStatus::Done, Some(c)) => return Ok(c),
                (SolveStatus::Failed | SolveStatus::Cancelled, _) => {
                    let why = solve
                        .error
                        .or_else(|| progress.and_then(|p| p.error))
                        .unwrap_or_default();
                    return Err(ServiceError::Invalid {
                        what: format!("solve {id}"),
                        reason: format!("it ended '{}': {why}", solve.status),
                    });
                }
                _ => {}
            }
            if Instant::now() >= deadline {
                return Err(ServiceError::Invalid {
                    what: format!("solve {id}"),
                    reason: format!(
                        "not done after run_timeout_s = {} s",
                        self.inner.schedules.run_timeout_s
                    ),
                });
            }
            tokio::time::sleep(POLL).await;
        }
    }
}
