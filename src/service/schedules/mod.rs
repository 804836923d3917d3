//! The schedules owner: scheduled re-calibration. The schedules' CRUD as the API asks
//! for it, the scheduler loop that decides when a run happens ([`scheduler`]), and what
//! one run does ([`run`]); cron expressions, verdict rules and webhook delivery are
//! [`crate::jobs`]'. It keeps the runs in progress in this process and the loop's
//! wake-up; sessions and solves of a run go through their owners like the API's.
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

mod run;
mod scheduler;

use super::ServiceError;
use super::cell::Cell;
use super::events::{Events, RUN_FORMAT, ScheduleRunView};
use super::sessions::{SessionRequest, Sessions};
use super::solves::Solves;
use super::tasks::{Tasks, lock};
use crate::calib::Method;
use crate::config::SchedulesSection;
use crate::jobs::cron;
use crate::store::{
    NewSchedule, RunTrigger, Schedule, ScheduleId, ScheduleKind, ScheduleRun, ScheduleUpdate,
    Store, Verdict, WebhookStatus, now_ms,
};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::Notify;
use tracing::Instrument;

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
    #[schema(minimum = 1)]
    pub placements: Option<usize>,
    /// Training poses per placement (default 8).
    #[serde(default)]
    #[schema(minimum = 1)]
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
    #[schema(minimum = 1)]
    pub placements: Option<usize>,
    /// Training poses per placement.
    #[serde(default)]
    #[schema(minimum = 1)]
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

impl RunPlan {
    fn from_parameters(s: &Schedule) -> Result<RunPlan, ServiceError> {
        serde_json::from_value(s.parameters.clone()).map_err(|e| ServiceError::Invalid {
            what: format!("schedule {}", s.id),
            reason: format!("its stored parameters are not a run plan ({e})"),
        })
    }
}

/// The schedules owner (see the module doc).
pub(super) struct Schedules {
    store: Store,
    cell: Arc<Cell>,
    sessions: Arc<Sessions>,
    solves: Arc<Solves>,
    events: Events,
    tasks: Tasks,
    /// `[schedules]` of the configuration.
    config: SchedulesSection,
    /// Schedules with a run in progress in this process.
    running: Mutex<HashSet<ScheduleId>>,
    /// Wakes the scheduler loop (a schedule changed, a run ended).
    wake: Arc<Notify>,
}

/// Removes a schedule from the running set and wakes the scheduler when dropped (also
/// when the run's task is aborted).
struct Running {
    schedules: Arc<Schedules>,
    id: ScheduleId,
}

impl Drop for Running {
    fn drop(&mut self) {
        lock(&self.schedules.running).remove(&self.id);
        self.schedules.wake.notify_one();
    }
}

impl Schedules {
    pub(super) fn new(
        store: Store,
        cell: Arc<Cell>,
        sessions: Arc<Sessions>,
        solves: Arc<Solves>,
        events: Events,
        tasks: Tasks,
        config: SchedulesSection,
    ) -> Self {
        Schedules {
            store,
            cell,
            sessions,
            solves,
            events,
            tasks,
            config,
            running: Mutex::new(HashSet::new()),
            wake: Arc::new(Notify::new()),
        }
    }

    /// The `[schedules]` configuration.
    pub(super) fn config(&self) -> &SchedulesSection {
        &self.config
    }

    /// Wakes the scheduler loop when notified.
    pub(super) fn wake_handle(&self) -> Arc<Notify> {
        self.wake.clone()
    }

    /// Whether a run of schedule `id` is in progress in this process.
    pub(super) fn is_running(&self, id: ScheduleId) -> bool {
        lock(&self.running).contains(&id)
    }

    /// Starts the scheduler loop ([`scheduler`]) as a background task.
    pub(super) fn start_loop(self: &Arc<Self>) {
        let schedules = self.clone();
        let span = tracing::info_span!(parent: None, "scheduler");
        self.tasks
            .spawn(async move { scheduler::run(&schedules).await }.instrument(span));
    }

    /// After a restart: runs left in progress by a stop of the daemon are recorded
    /// `failed` (their sessions resume like any other but are not solved for them).
    pub(super) async fn interrupt_after_restart(&self) -> Result<(), ServiceError> {
        let interrupted = self
            .store
            .interrupt_schedule_runs(
                "the daemon stopped during this run; its session resumes on its own but is not solved by the schedule",
            )
            .await?;
        if interrupted > 0 {
            tracing::warn!(
                interrupted,
                "schedule runs were interrupted by a stop and are recorded as failed"
            );
        }
        Ok(())
    }

    fn check_plan(&self, plan: &RunPlan) -> Result<(), ServiceError> {
        Method::parse(&plan.method, None).map_err(|reason| ServiceError::Invalid {
            what: "schedule method".into(),
            reason,
        })?;
        self.sessions.check_request(&SessionRequest {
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
    pub(super) async fn create(&self, r: ScheduleRequest) -> Result<ScheduleView, ServiceError> {
        let name = Self::check_name(&r.name)?;
        cron::parse(&r.cron)?;
        let cell_placements = self
            .cell
            .sim()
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
            .store
            .add_schedule(NewSchedule {
                name,
                kind: ScheduleKind::Recalibrate,
                cron: r.cron.trim().to_string(),
                parameters: json!(plan),
                enabled: r.enabled.unwrap_or(true),
            })
            .await?;
        self.wake.notify_one();
        self.view(id).await
    }

    /// Changes a schedule.
    pub(super) async fn update(
        &self,
        id: ScheduleId,
        c: ScheduleChange,
    ) -> Result<ScheduleView, ServiceError> {
        let s = self.store.get_schedule(id).await?;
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
        self.store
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
        self.wake.notify_one();
        self.view(id).await
    }

    /// Deletes a schedule and its runs. A run in progress finishes its session and
    /// solve but its result is not stored.
    pub(super) async fn delete(&self, id: ScheduleId) -> Result<(), ServiceError> {
        self.store.delete_schedule(id).await?;
        self.wake.notify_one();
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
            running: self.is_running(s.id),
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
    pub(super) async fn view(&self, id: ScheduleId) -> Result<ScheduleView, ServiceError> {
        let s = self.store.get_schedule(id).await?;
        let last = self.store.list_schedule_runs(id, 1).await?;
        self.view_of(s, last.first())
    }

    /// Every schedule with its last run, by id.
    pub(super) async fn views(&self) -> Result<Vec<ScheduleView>, ServiceError> {
        let last = self.store.last_schedule_runs().await?;
        self.store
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
    pub(super) fn run_view(&self, schedule_name: &str, run: ScheduleRun) -> ScheduleRunView {
        ScheduleRunView {
            format: RUN_FORMAT,
            robot: self.cell.robot_name().to_string(),
            schedule_name: schedule_name.to_string(),
            run,
        }
    }

    /// Runs of a schedule, newest first.
    pub(super) async fn runs(
        &self,
        id: ScheduleId,
        limit: u32,
    ) -> Result<Vec<ScheduleRunView>, ServiceError> {
        let s = self.store.get_schedule(id).await?;
        Ok(self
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
    pub(super) async fn start_run(
        self: &Arc<Self>,
        id: ScheduleId,
        trigger: RunTrigger,
        due_at_ms: Option<i64>,
    ) -> Result<ScheduleRun, ServiceError> {
        let s = self.store.get_schedule(id).await?;
        let plan = RunPlan::from_parameters(&s)?;
        if !lock(&self.running).insert(id) {
            return Err(ServiceError::Conflict {
                what: format!("running schedule {id}"),
                reason: "a run of it is in progress; wait for it to end (GET its runs)".into(),
            });
        }
        let running = Running {
            schedules: self.clone(),
            id,
        };
        if trigger == RunTrigger::Cron {
            self.store.mark_schedule_fired(id, now_ms()).await?;
        }
        let run = self.store.add_schedule_run(id, trigger, due_at_ms).await?;
        let schedules = self.clone();
        let row = run.clone();
        // A root span: the run outlives the scheduler pass or request that started it.
        let span = tracing::info_span!(
            parent: None,
            "schedule_run",
            schedule_id = id.0,
            run_id = run.id.0,
            trigger = %trigger,
        );
        self.tasks.spawn(
            async move {
                schedules.finish_run(s, plan, row, running).await;
            }
            .instrument(span),
        );
        Ok(run)
    }
}
