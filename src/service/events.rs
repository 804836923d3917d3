//! What the service publishes: [`ServiceEvent`] and the progress records it carries,
//! on one broadcast channel ([`Events`]) that the API's server-sent events subscribe
//! to. The owners publish after the store has the change, so an event never announces
//! what a reader of the store could not see yet.

use crate::store::{
    CalibrationId, CaptureId, ScheduleRun, SessionId, SessionState, SolveId, SolveStatus,
    Validation,
};
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;

/// How many events a slow SSE client may lag behind before it misses some.
const EVENT_BUFFER: usize = 256;

/// Version tag of the run JSON (API, events and webhook).
pub const RUN_FORMAT: &str = "armcal-schedule-run/1";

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
    pub last_capture: Option<CaptureId>,
    /// Last error or note.
    pub message: Option<String>,
    /// Placement the runner waits for the technician to place and confirm.
    pub awaiting_placement: Option<usize>,
}

impl SessionProgress {
    /// Nothing done yet.
    pub(super) fn empty(session: SessionId) -> Self {
        SessionProgress {
            session,
            state: SessionState::Running,
            captured: 0,
            total: 0,
            skipped: Vec::new(),
            current: None,
            last_capture: None,
            message: None,
            awaiting_placement: None,
        }
    }
}

/// A pose that was not captured, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SkippedPose {
    /// Capture key.
    pub key: String,
    /// Why.
    pub reason: String,
}

/// Progress of a solve.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SolveProgress {
    /// Solve.
    pub solve: SolveId,
    /// Status.
    pub status: SolveStatus,
    /// Optimiser iteration, when running.
    pub iteration: Option<usize>,
    /// Cost at that iteration.
    pub cost: Option<f64>,
    /// Calibration stored from it, when done.
    pub calibration: Option<CalibrationId>,
    /// Error, when failed.
    pub error: Option<String>,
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

/// What the event stream carries.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServiceEvent {
    /// A session changed or made progress.
    Session(SessionProgress),
    /// A solve changed or made progress.
    Solve(SolveProgress),
    /// A validation move finished (passed, failed or error).
    Validation(Validation),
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

/// The broadcast channel of [`ServiceEvent`]s; clones send on the same channel.
#[derive(Clone)]
pub(super) struct Events(broadcast::Sender<ServiceEvent>);

impl Events {
    pub(super) fn new() -> Self {
        Events(broadcast::channel(EVENT_BUFFER).0)
    }

    /// Sends `e` to every subscriber (none is fine).
    pub(super) fn send(&self, e: ServiceEvent) {
        let _ = self.0.send(e);
    }

    pub(super) fn subscribe(&self) -> broadcast::Receiver<ServiceEvent> {
        self.0.subscribe()
    }
}
impl ServiceEvent {
    /// Every event kind: (event name, the `type` of its JSON), in declaration order.
    pub const KINDS: [(&'static str, &'static str); 5] = [
        ("session", "session"),
        ("solve", "solve"),
        ("validation", "validation"),
        ("robot", "robot_stopped"),
        ("schedule", "schedule_run"),
    ];

    /// One event of every kind, in [`ServiceEvent::KINDS`] order, with made-up content
    /// (for tests and examples of the event stream's documentation).
    pub fn samples() -> Vec<ServiceEvent> {
        use crate::store::{
            RunTrigger, ScheduleId, ScheduleRun, ScheduleRunId, ValidationId, ValidationStatus,
            Verdict, WebhookStatus,
        };
        vec![
            ServiceEvent::Session(SessionProgress {
                session: SessionId(1),
                state: SessionState::Running,
                captured: 3,
                total: 10,
                skipped: vec![SkippedPose {
                    key: "p0-1".into(),
                    reason: "no complete board".into(),
                }],
                current: Some("p0-3".into()),
                last_capture: None,
                message: None,
                awaiting_placement: None,
            }),
            ServiceEvent::Solve(SolveProgress {
                solve: SolveId(1),
                status: SolveStatus::Running,
                iteration: Some(4),
                cost: Some(12.5),
                calibration: None,
                error: None,
            }),
            ServiceEvent::Validation(Validation {
                id: ValidationId(1),
                calibration: CalibrationId(1),
                session: None,
                status: ValidationStatus::Passed,
                metrics: serde_json::json!({"offset_mm": 0.4, "pass_mm": 1.0}),
                created_at_ms: 1_700_000_000_000,
            }),
            ServiceEvent::RobotStopped {
                paused_session: Some(SessionId(1)),
            },
            ServiceEvent::ScheduleRun(Box::new(ScheduleRunView {
                format: RUN_FORMAT,
                robot: "panda".into(),
                schedule_name: "nightly".into(),
                run: ScheduleRun {
                    id: ScheduleRunId(1),
                    schedule: ScheduleId(1),
                    trigger: RunTrigger::Cron,
                    due_at_ms: Some(1_700_000_000_000),
                    verdict: Some(Verdict::Ok),
                    reason: Some("drift within limits".into()),
                    session: Some(SessionId(2)),
                    solve: Some(SolveId(2)),
                    calibration: Some(CalibrationId(2)),
                    compared_with: Some(CalibrationId(1)),
                    activated: false,
                    metrics: serde_json::json!({"drift_mean_mm": 0.1}),
                    webhook_status: WebhookStatus::None,
                    webhook_attempts: 0,
                    webhook_error: None,
                    webhook_at_ms: None,
                    started_at_ms: 1_700_000_000_000,
                    finished_at_ms: Some(1_700_000_060_000),
                },
            })),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Position of a variant in [`ServiceEvent::KINDS`]; exhaustive, so a new variant
    /// does not compile until it is added here, to the table and to the samples.
    fn position(e: &ServiceEvent) -> usize {
        match e {
            ServiceEvent::Session(_) => 0,
            ServiceEvent::Solve(_) => 1,
            ServiceEvent::Validation(_) => 2,
            ServiceEvent::RobotStopped { .. } => 3,
            ServiceEvent::ScheduleRun(_) => 4,
        }
    }

    /// The table agrees with `kind()` and with the tag serde writes, for every variant.
    #[test]
    fn kinds_match_the_names_and_tags() {
        let samples = ServiceEvent::samples();
        assert_eq!(samples.len(), ServiceEvent::KINDS.len());
        for (i, (ev, (name, tag))) in samples.iter().zip(ServiceEvent::KINDS).enumerate() {
            assert_eq!(position(ev), i, "{ev:?}");
            assert_eq!(ev.kind(), name);
            assert_eq!(serde_json::to_value(ev).unwrap()["type"], tag, "{ev:?}");
        }
    }
}
