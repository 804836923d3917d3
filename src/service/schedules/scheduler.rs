//! The scheduler loop: decides *when* a schedule runs; what a run does is [`super::run`].
//!
//! Started by [`Schedules::start_loop`] when the service starts and stopped at shutdown
//! (its task is aborted like the others). Each pass reads the enabled schedules from
//! the store, fires those that are due (see [`cron`] for the missed-slot rule: at most
//! one catch-up run however many slots were missed), then sleeps until the earliest
//! next due time, at most [`MAX_SLEEP`], or until woken (a schedule was changed through
//! the API, or a run ended). A schedule whose previous run is still going is not fired
//! again meanwhile; once the run ends the slot it missed is caught up once. A run that
//! finds the arm busy is recorded with verdict `skipped` and the reason.
//!
//! Times are UTC. A schedule with an expression that no longer parses (written by
//! another version) is skipped with a log line.

use super::Schedules;
use crate::jobs::cron;
use crate::service::ServiceError;
use crate::store::{RunTrigger, ScheduleId, ScheduleKind};
use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

/// Longest sleep between two passes (clock changes are noticed within it).
const MAX_SLEEP: Duration = Duration::from_secs(60);

/// Runs the scheduler until its task is aborted.
pub(super) async fn run(schedules: &Arc<Schedules>) {
    let wake = schedules.wake_handle();
    let mut reported: HashSet<ScheduleId> = HashSet::new();
    loop {
        // Registered before the pass, so a wake-up during it is not lost.
        let notified = wake.notified();
        let sleep = match pass(schedules, &mut reported).await {
            Ok(d) => d,
            Err(e) => {
                tracing::error!(
                    error = %e,
                    retry_s = MAX_SLEEP.as_secs(),
                    "scheduler pass failed; retrying"
                );
                MAX_SLEEP
            }
        };
        tokio::select! {
            _ = tokio::time::sleep(sleep) => {}
            _ = notified => {}
        }
    }
}

/// One pass: fires what is due; returns how long to sleep.
async fn pass(
    schedules: &Arc<Schedules>,
    reported: &mut HashSet<ScheduleId>,
) -> Result<Duration, ServiceError> {
    let now = cron::now();
    let mut sleep = MAX_SLEEP;
    for s in schedules.store.list_schedules().await? {
        if !s.enabled || s.kind != ScheduleKind::Recalibrate {
            continue;
        }
        let spec = match cron::parse(&s.cron) {
            Ok(spec) => {
                reported.remove(&s.id);
                spec
            }
            Err(e) => {
                if reported.insert(s.id) {
                    tracing::warn!(
                        schedule_id = s.id.0,
                        error = %e,
                        "schedule skipped: its cron expression does not parse"
                    );
                }
                continue;
            }
        };
        let reference = s.last_run_at_ms.unwrap_or(0).max(s.updated_at_ms);
        let Some(due) = cron::next_due(&spec, reference) else {
            continue;
        };
        if due > now {
            let wait = (due - now).to_std().unwrap_or(Duration::ZERO);
            sleep = sleep.min(wait);
            continue;
        }
        if schedules.is_running(s.id) {
            // Caught up once when the run ends (it wakes the loop).
            continue;
        }
        match schedules
            .start_run(s.id, RunTrigger::Cron, Some(due.timestamp_millis()))
            .await
        {
            Ok(run) => {
                if due < now - chrono::Duration::seconds(60) {
                    tracing::info!(
                        schedule_id = s.id.0,
                        schedule = %s.name,
                        run_id = run.id.0,
                        missed_slot = %due,
                        "schedule missed its slot; this run catches up once"
                    );
                }
            }
            Err(e) => {
                tracing::error!(schedule_id = s.id.0, error = %e, "schedule could not start")
            }
        }
    }
    Ok(sleep)
}
