//! What one run of a schedule does (steps 1-6 of [`super`]'s doc), as a background
//! task started by [`Schedules::start_run`].

use super::{POLL, RunPlan, Running, Schedules};
use crate::calib::{Problem, paper_metric};
use crate::export::{DriftOptions, prediction_drift};
use crate::jobs::{verdict, webhook};
use crate::service::ServiceError;
use crate::service::events::ServiceEvent;
use crate::service::sessions::SessionRequest;
use crate::service::solves::session_dataset;
use crate::service::tasks::blocking;
use crate::store::{
    CalibrationId, RunOutcome, Schedule, ScheduleRun, SessionId, SessionState, SolveStatus,
    Verdict, WebhookStatus,
};
use serde_json::json;
use std::time::{Duration, Instant};

impl Schedules {
    pub(super) async fn finish_run(
        &self,
        s: Schedule,
        plan: RunPlan,
        run: ScheduleRun,
        running: Running,
    ) {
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
        let url = self.config.webhook_url.clone();
        let webhook = if url.is_some() {
            WebhookStatus::Pending
        } else {
            WebhookStatus::None
        };
        let store = &self.store;
        let finished = match store.finish_schedule_run(run.id, &o, webhook).await {
            Ok(r) => r,
            Err(e) => {
                tracing::error!(error = %e, "the outcome of the schedule run could not be stored");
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
        self.events
            .send(ServiceEvent::ScheduleRun(Box::new(view.clone())));
        let Some(url) = url else { return };
        let cfg = &self.config;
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
            tracing::warn!(
                attempts = delivery.attempts,
                error = delivery.errors.last().map(tracing::field::display),
                "the webhook of the schedule run was not delivered"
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
            Ok(r) => self.events.send(ServiceEvent::ScheduleRun(Box::new(
                self.run_view(&s.name, r),
            ))),
            Err(e) => tracing::error!(
                error = %e,
                "recording the webhook delivery of the schedule run failed"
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
        let store = &self.store;
        let robot = self.cell.robot_name().to_string();
        let Some(active) = store.active_calibration(&robot).await? else {
            o.reason = format!(
                "robot '{robot}' has no active calibration to compare with; solve a session and activate it first"
            );
            return Ok(());
        };
        o.compared_with = Some(active.id);
        // Busy arm: skipped (the lock is only tried, then released for the runner).
        if self.cell.busy() {
            o.verdict = Verdict::Skipped;
            o.reason = match self.cell.owner() {
                Some(owner) => format!("the arm is busy: session {owner} holds it"),
                None => "the arm is busy (a validation move or another run holds it)".into(),
            };
            return Ok(());
        }
        let session = self
            .sessions
            .create(SessionRequest {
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
        if let Err(e) = self.sessions.start(session.id).await {
            let _ = self.sessions.abort(session.id).await;
            if let ServiceError::Conflict { reason, .. } = &e {
                o.verdict = Verdict::Skipped;
                o.reason = format!("the arm is busy: {reason}");
                return Ok(());
            }
            return Err(e);
        }
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.run_timeout_s);
        self.wait_session(session.id, deadline).await?;
        let solve = self.solves.start(session.id, &plan.method).await?;
        o.solve = Some(solve.id);
        store
            .link_schedule_run(run.id, None, Some(solve.id))
            .await?;
        let new_id = self.wait_solve(solve.id, deadline).await?;
        o.calibration = Some(new_id);
        let new = store.get_calibration(new_id).await?;
        let session = store.get_session(session.id).await?;
        let captures = store.list_captures(session.id).await?;
        let ds = session_dataset(&session, &captures);
        let (active_cal, new_cal) = (active.calibration.clone(), new.calibration.clone());
        let model_name = session.robot.clone();
        let model = session.model();
        let numbers = blocking(move || -> Result<_, String> {
            let model = model.map_err(|e| format!("robot model '{model_name}': {e}"))?;
            let drift = prediction_drift(&model, &active_cal, &new_cal, &DriftOptions::default())
                .map_err(|e| format!("prediction drift: {e}"))?;
            let corners = ds.captures.iter().map(|c| c.corners.clone()).collect();
            let (problem, _) = Problem::from_dataset(&ds, model.clone(), corners);
            let arm = |c: &crate::calib::Calibration| {
                c.camera_arm(&model)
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
        let t = &self.config;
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
            self.solves.activate(new_id, "scheduler").await?;
            o.activated = true;
            o.reason
                .push_str(&format!("; activated calibration {new_id}"));
        }
        Ok(())
    }

    async fn wait_session(&self, id: SessionId, deadline: Instant) -> Result<(), ServiceError> {
        loop {
            // The view's message is the reason stored with the state, if any, else the
            // runner's last note.
            let view = self.sessions.view(id).await?;
            let (s, message) = (view.session, view.progress.and_then(|p| p.message));
            match s.state {
                SessionState::Done => return Ok(()),
                SessionState::Aborted | SessionState::Failed => {
                    let why = message.unwrap_or_default();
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
                let _ = self.sessions.abort(id).await;
                // A session paused by a fault says why (robot, full disk).
                let why = message.map(|m| format!(": {m}")).unwrap_or_default();
                return Err(ServiceError::Invalid {
                    what: format!("session {id}"),
                    reason: format!(
                        "not done after run_timeout_s = {} s (state '{}'{why}); aborted",
                        self.config.run_timeout_s, s.state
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
            let (solve, progress, calibration) = self.solves.view(id).await?;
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
                        self.config.run_timeout_s
                    ),
                });
            }
            tokio::time::sleep(POLL).await;
        }
    }
}
