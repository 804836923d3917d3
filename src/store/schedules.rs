//! Schedules beyond add / list (in [`super::admin`]): one by id, change, delete, the
//! scheduler's firing mark, and the `schedule_runs` table (migration 0002).
//!
//! `schedules.last_run_at_ms` is the time the scheduler last fired the schedule (a run
//! started or was skipped); the jobs module computes the next due time from it and
//! from `updated_at_ms`. Marking a firing does not touch `updated_at_ms`, which changes
//! only through [`Store::update_schedule`].

use super::admin::ScheduleRow;
use super::error::{StoreError, db};
use super::sessions::{parse_json, to_json};
use super::types::*;
use super::{Store, now_ms};
use std::collections::HashMap;

macro_rules! schedule_columns {
    () => {
        "id, name, kind, cron, parameters_json, enabled, last_run_at_ms, created_at_ms, updated_at_ms"
    };
}

macro_rules! run_columns {
    () => {
        "id, schedule_id, trigger, due_at_ms, verdict, reason, session_id, solve_id, calibration_id, compared_with_id, activated, metrics_json, webhook_status, webhook_attempts, webhook_error, webhook_at_ms, started_at_ms, finished_at_ms"
    };
}

#[derive(sqlx::FromRow)]
struct RunRow {
    id: i64,
    schedule_id: i64,
    trigger: String,
    due_at_ms: Option<i64>,
    verdict: Option<String>,
    reason: Option<String>,
    session_id: Option<i64>,
    solve_id: Option<i64>,
    calibration_id: Option<i64>,
    compared_with_id: Option<i64>,
    activated: bool,
    metrics_json: String,
    webhook_status: String,
    webhook_attempts: i64,
    webhook_error: Option<String>,
    webhook_at_ms: Option<i64>,
    started_at_ms: i64,
    finished_at_ms: Option<i64>,
}

impl TryFrom<RunRow> for ScheduleRun {
    type Error = StoreError;
    fn try_from(r: RunRow) -> Result<Self, StoreError> {
        let bad = |reason: String| StoreError::Corrupt {
            table: "schedule_runs",
            id: r.id,
            reason,
        };
        Ok(ScheduleRun {
            id: ScheduleRunId(r.id),
            schedule: ScheduleId(r.schedule_id),
            trigger: RunTrigger::parse(&r.trigger)
                .ok_or_else(|| bad(format!("unknown trigger '{}'", r.trigger)))?,
            due_at_ms: r.due_at_ms,
            verdict: match &r.verdict {
                None => None,
                Some(v) => {
                    Some(Verdict::parse(v).ok_or_else(|| bad(format!("unknown verdict '{v}'")))?)
                }
            },
            reason: r.reason,
            session: r.session_id.map(SessionId),
            solve: r.solve_id.map(SolveId),
            calibration: r.calibration_id.map(CalibrationId),
            compared_with: r.compared_with_id.map(CalibrationId),
            activated: r.activated,
            metrics: parse_json(&r.metrics_json, "schedule_runs", r.id)?,
            webhook_status: WebhookStatus::parse(&r.webhook_status)
                .ok_or_else(|| bad(format!("unknown webhook status '{}'", r.webhook_status)))?,
            webhook_attempts: u32::try_from(r.webhook_attempts).unwrap_or(0),
            webhook_error: r.webhook_error,
            webhook_at_ms: r.webhook_at_ms,
            started_at_ms: r.started_at_ms,
            finished_at_ms: r.finished_at_ms,
        })
    }
}

impl Store {
    /// One schedule.
    pub async fn get_schedule(&self, id: ScheduleId) -> Result<Schedule, StoreError> {
        sqlx::query_as::<_, ScheduleRow>(concat!(
            "SELECT ",
            schedule_columns!(),
            " FROM schedules WHERE id = ?"
        ))
        .bind(id.0)
        .fetch_optional(&self.pool)
        .await
        .map_err(db("reading a schedule"))?
        .ok_or_else(|| StoreError::not_found("schedule", id))?
        .try_into()
    }

    /// Changes the fields given; bumps `updated_at_ms`.
    pub async fn update_schedule(
        &self,
        id: ScheduleId,
        u: ScheduleUpdate,
    ) -> Result<Schedule, StoreError> {
        let old = self.get_schedule(id).await?;
        let name = u.name.unwrap_or(old.name);
        let cron = u.cron.map(|c| c.trim().to_string()).unwrap_or(old.cron);
        let parameters = u.parameters.unwrap_or(old.parameters);
        let enabled = u.enabled.unwrap_or(old.enabled);
        let result = sqlx::query(
            "UPDATE schedules SET name = ?, cron = ?, parameters_json = ?, enabled = ?, updated_at_ms = ?
             WHERE id = ?",
        )
        .bind(&name)
        .bind(&cron)
        .bind(to_json(&parameters)?)
        .bind(enabled)
        .bind(now_ms())
        .bind(id.0)
        .execute(&self.pool)
        .await;
        match result {
            Ok(r) if r.rows_affected() == 0 => Err(StoreError::not_found("schedule", id)),
            Ok(_) => self.get_schedule(id).await,
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => Err(StoreError::conflict(
                format!("renaming schedule {id} to '{name}'"),
                "a schedule with this name exists; choose another name",
            )),
            Err(e) => Err(db("changing a schedule")(e)),
        }
    }

    /// Deletes a schedule and its runs.
    pub async fn delete_schedule(&self, id: ScheduleId) -> Result<(), StoreError> {
        let n = sqlx::query("DELETE FROM schedules WHERE id = ?")
            .bind(id.0)
            .execute(&self.pool)
            .await
            .map_err(db("deleting a schedule"))?
            .rows_affected();
        if n == 0 {
            return Err(StoreError::not_found("schedule", id));
        }
        Ok(())
    }

    /// Records that the scheduler fired a schedule at `at_ms` (see the module doc).
    pub async fn mark_schedule_fired(&self, id: ScheduleId, at_ms: i64) -> Result<(), StoreError> {
        let n = sqlx::query("UPDATE schedules SET last_run_at_ms = ? WHERE id = ?")
            .bind(at_ms)
            .bind(id.0)
            .execute(&self.pool)
            .await
            .map_err(db("marking a schedule fired"))?
            .rows_affected();
        if n == 0 {
            return Err(StoreError::not_found("schedule", id));
        }
        Ok(())
    }

    /// Starts a run row (verdict pending).
    pub async fn add_schedule_run(
        &self,
        schedule: ScheduleId,
        trigger: RunTrigger,
        due_at_ms: Option<i64>,
    ) -> Result<ScheduleRun, StoreError> {
        let id = sqlx::query(
            "INSERT INTO schedule_runs (schedule_id, trigger, due_at_ms, started_at_ms) VALUES (?, ?, ?, ?)",
        )
        .bind(schedule.0)
        .bind(trigger.as_str())
        .bind(due_at_ms)
        .bind(now_ms())
        .execute(&self.pool)
        .await
        .map_err(db("starting a schedule run"))?
        .last_insert_rowid();
        self.get_schedule_run(ScheduleRunId(id)).await
    }

    /// Links a running run to its session and solve as they are made.
    pub async fn link_schedule_run(
        &self,
        id: ScheduleRunId,
        session: Option<SessionId>,
        solve: Option<SolveId>,
    ) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE schedule_runs SET session_id = COALESCE(?, session_id), solve_id = COALESCE(?, solve_id)
             WHERE id = ?",
        )
        .bind(session.map(|s| s.0))
        .bind(solve.map(|s| s.0))
        .bind(id.0)
        .execute(&self.pool)
        .await
        .map_err(db("linking a schedule run"))?;
        Ok(())
    }

    /// Finishes a run with its outcome; `webhook` is `pending` when one will be sent.
    pub async fn finish_schedule_run(
        &self,
        id: ScheduleRunId,
        o: &RunOutcome,
        webhook: WebhookStatus,
    ) -> Result<ScheduleRun, StoreError> {
        let n = sqlx::query(
            "UPDATE schedule_runs SET verdict = ?, reason = ?, session_id = ?, solve_id = ?, calibration_id = ?,
             compared_with_id = ?, activated = ?, metrics_json = ?, webhook_status = ?, finished_at_ms = ?
             WHERE id = ? AND verdict IS NULL",
        )
        .bind(o.verdict.as_str())
        .bind(&o.reason)
        .bind(o.session.map(|s| s.0))
        .bind(o.solve.map(|s| s.0))
        .bind(o.calibration.map(|c| c.0))
        .bind(o.compared_with.map(|c| c.0))
        .bind(o.activated)
        .bind(to_json(&o.metrics)?)
        .bind(webhook.as_str())
        .bind(now_ms())
        .bind(id.0)
        .execute(&self.pool)
        .await
        .map_err(db("finishing a schedule run"))?
        .rows_affected();
        if n == 0 {
            let run = self.get_schedule_run(id).await?;
            return Err(StoreError::conflict(
                format!("finishing schedule run {id}"),
                format!(
                    "it already finished with verdict '{}'",
                    run.verdict.map(|v| v.as_str()).unwrap_or("?")
                ),
            ));
        }
        self.get_schedule_run(id).await
    }

    /// Records the webhook delivery of a run.
    pub async fn set_run_webhook(
        &self,
        id: ScheduleRunId,
        status: WebhookStatus,
        attempts: u32,
        error: Option<&str>,
    ) -> Result<ScheduleRun, StoreError> {
        let n = sqlx::query(
            "UPDATE schedule_runs SET webhook_status = ?, webhook_attempts = ?, webhook_error = ?, webhook_at_ms = ?
             WHERE id = ?",
        )
        .bind(status.as_str())
        .bind(i64::from(attempts))
        .bind(error)
        .bind(now_ms())
        .bind(id.0)
        .execute(&self.pool)
        .await
        .map_err(db("recording a webhook delivery"))?
        .rows_affected();
        if n == 0 {
            return Err(StoreError::not_found("schedule run", id));
        }
        self.get_schedule_run(id).await
    }

    /// One run.
    pub async fn get_schedule_run(&self, id: ScheduleRunId) -> Result<ScheduleRun, StoreError> {
        sqlx::query_as::<_, RunRow>(concat!(
            "SELECT ",
            run_columns!(),
            " FROM schedule_runs WHERE id = ?"
        ))
        .bind(id.0)
        .fetch_optional(&self.pool)
        .await
        .map_err(db("reading a schedule run"))?
        .ok_or_else(|| StoreError::not_found("schedule run", id))?
        .try_into()
    }

    /// Runs of a schedule, newest first, at most `limit`.
    pub async fn list_schedule_runs(
        &self,
        schedule: ScheduleId,
        limit: u32,
    ) -> Result<Vec<ScheduleRun>, StoreError> {
        sqlx::query_as::<_, RunRow>(concat!(
            "SELECT ",
            run_columns!(),
            " FROM schedule_runs WHERE schedule_id = ? ORDER BY id DESC LIMIT ?"
        ))
        .bind(schedule.0)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing schedule runs"))?
        .into_iter()
        .map(ScheduleRun::try_from)
        .collect()
    }

    /// The latest run of every schedule that has one.
    pub async fn last_schedule_runs(&self) -> Result<HashMap<ScheduleId, ScheduleRun>, StoreError> {
        let rows: Vec<RunRow> = sqlx::query_as(concat!(
            "SELECT ",
            run_columns!(),
            " FROM schedule_runs
             WHERE id IN (SELECT MAX(id) FROM schedule_runs GROUP BY schedule_id)"
        ))
        .fetch_all(&self.pool)
        .await
        .map_err(db("reading the last schedule runs"))?;
        rows.into_iter()
            .map(|r| ScheduleRun::try_from(r).map(|r| (r.schedule, r)))
            .collect()
    }

    /// Ends runs left in progress by a stopped daemon: verdict `failed` with `reason`;
    /// webhooks left `pending` become `failed`. Returns how many runs were ended.
    pub async fn interrupt_schedule_runs(&self, reason: &str) -> Result<u64, StoreError> {
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE schedule_runs SET verdict = 'failed', reason = ?, finished_at_ms = MAX(?, started_at_ms)
             WHERE verdict IS NULL",
        )
        .bind(reason)
        .bind(now)
        .execute(&self.pool)
        .await
        .map_err(db("ending interrupted schedule runs"))?
        .rows_affected();
        sqlx::query(
            "UPDATE schedule_runs SET webhook_status = 'failed', webhook_at_ms = ?,
             webhook_error = COALESCE(webhook_error, 'the daemon stopped before the delivery ended')
             WHERE webhook_status = 'pending'",
        )
        .bind(now)
        .execute(&self.pool)
        .await
        .map_err(db("ending interrupted webhook deliveries"))?;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    fn schedule(name: &str) -> NewSchedule {
        NewSchedule {
            name: name.into(),
            kind: ScheduleKind::Recalibrate,
            cron: "0 2 * * *".into(),
            parameters: serde_json::json!({"method": "ba"}),
            enabled: true,
        }
    }

    #[tokio::test]
    async fn schedule_crud_and_runs() {
        let (_dir, store) = store().await;
        let a = store.add_schedule(schedule("a")).await.unwrap();
        let b = store.add_schedule(schedule("b")).await.unwrap();
        let err = store.add_schedule(schedule("a")).await.unwrap_err();
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");
        let err = store
            .update_schedule(
                b,
                ScheduleUpdate {
                    name: Some("a".into()),
                    ..Default::default()
                },
            )
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");
        let s = store
            .update_schedule(
                a,
                ScheduleUpdate {
                    enabled: Some(false),
                    cron: Some(" */5 * * * * ".into()),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        assert!(!s.enabled);
        assert_eq!(s.cron, "*/5 * * * *");
        store.mark_schedule_fired(a, 1234).await.unwrap();
        let s2 = store.get_schedule(a).await.unwrap();
        assert_eq!(s2.last_run_at_ms, Some(1234));
        assert_eq!(s2.updated_at_ms, s.updated_at_ms, "firing is not an update");

        let r1 = store
            .add_schedule_run(a, RunTrigger::Cron, Some(1000))
            .await
            .unwrap();
        assert_eq!(r1.verdict, None);
        let outcome = RunOutcome {
            verdict: Verdict::Drift,
            reason: "mean drift 0.8 mm > 0.5 mm".into(),
            session: None,
            solve: None,
            calibration: None,
            compared_with: None,
            activated: false,
            metrics: serde_json::json!({"drift": {"mean_mm": 0.8}}),
        };
        let done = store
            .finish_schedule_run(r1.id, &outcome, WebhookStatus::Pending)
            .await
            .unwrap();
        assert_eq!(done.verdict, Some(Verdict::Drift));
        assert!(
            store
                .finish_schedule_run(r1.id, &outcome, WebhookStatus::None)
                .await
                .is_err()
        );
        let r2 = store
            .add_schedule_run(a, RunTrigger::Manual, None)
            .await
            .unwrap();
        let last = store.last_schedule_runs().await.unwrap();
        assert_eq!(last[&a].id, r2.id);
        assert!(!last.contains_key(&b));
        assert_eq!(store.interrupt_schedule_runs("stopped").await.unwrap(), 1);
        let r2 = store.get_schedule_run(r2.id).await.unwrap();
        assert_eq!(r2.verdict, Some(Verdict::Failed));
        let r1 = store.get_schedule_run(r1.id).await.unwrap();
        assert_eq!(r1.webhook_status, WebhookStatus::Failed);
        let runs = store.list_schedule_runs(a, 10).await.unwrap();
        assert_eq!(
            runs.iter().map(|r| r.id).collect::<Vec<_>>(),
            vec![r2.id, r1.id]
        );

        store.delete_schedule(a).await.unwrap();
        assert!(matches!(
            store.get_schedule(a).await,
            Err(StoreError::NotFound { .. })
        ));
        assert!(store.list_schedule_runs(a, 10).await.unwrap().is_empty());
        assert!(matches!(
            store.delete_schedule(a).await,
            Err(StoreError::NotFound { .. })
        ));
    }
}
