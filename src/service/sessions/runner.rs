//! The capture-session runner: for each placement, locate the board and plan its poses
//! ([`super::placement`]); for each pose index, move, settle, grab (retrying once),
//! detect the board, and store the capture under the key `p{placement}-{index}`. One
//! runner per session, holding the arm (see [`super`]).
//!
//! State changes come from the store: at every capture boundary the runner re-reads the
//! session's state; `paused` waits for a wake-up, `aborted`/`failed`/`done` end it. When
//! every key is stored or skipped it moves the session to `done`.

use super::{SessionPlan, Sessions, placement};
use crate::dataset::Split;
use crate::hardware::RobotError;
use crate::planner::PlannedPose;
use crate::service::ServiceError;
use crate::service::cell::{encode_and_detect, refuses_target};
use crate::service::events::{SessionProgress, SkippedPose};
use crate::service::storage::{self, MAX_RETRY as STORAGE_RETRY};
use crate::service::tasks::{blocking, lock};
use crate::store::{CaptureId, NewCapture, Session, SessionId, SessionState, StoreError};
use std::collections::{HashMap, HashSet};
use tokio::sync::watch;
use tracing::Instrument;

enum Step {
    Stored(CaptureId),
    Skipped(String),
    /// The session left `running` meanwhile: nothing stored, redo after a resume.
    Interrupted,
}

/// Runs a session until it is done, aborted, failed, or the task is cancelled.
pub(super) async fn run(sessions: &Sessions, id: SessionId, mut wake: watch::Receiver<u64>) {
    let mut memory = Memory::default();
    loop {
        match run_inner(sessions, id, &mut wake, &mut memory).await {
            Ok(()) => return,
            Err(ServiceError::Store(e)) if e.is_storage_full() => {
                if !pause_for(sessions, id, PauseCause::StorageFull(&e), &mut wake).await {
                    return;
                }
            }
            Err(ServiceError::Robot(e)) => {
                if !pause_for(sessions, id, PauseCause::Robot(&e), &mut wake).await {
                    return;
                }
            }
            Err(ServiceError::Store(e)) if e.is_busy() => {
                if !wait_out_lock(sessions, id, &e, &mut wake).await {
                    return;
                }
            }
            Err(e) => return fail(sessions, id, e).await,
        }
    }
}

/// Another program held the database locked past the busy timeout: nothing of the
/// capture was stored. The lock is usually brief (a backup, an open `sqlite3` shell),
/// so the runner says so and tries again after the busy timeout (1 to 10 s), or at a
/// pause, abort or resume, without pausing the session. `false` when the runner should end.
async fn wait_out_lock(
    sessions: &Sessions,
    id: SessionId,
    e: &StoreError,
    wake: &mut watch::Receiver<u64>,
) -> bool {
    let retry = storage::lock_retry(&sessions.settings.data);
    let message = format!(
        "the database is locked by another program ({e}); nothing was lost and the capture is taken again in {:.0} s: close the program holding armcal.sqlite",
        retry.as_secs_f64()
    );
    tracing::warn!(
        error = %e,
        retry_s = retry.as_secs_f64(),
        "the database is locked by another program; the capture is taken again: close the program holding armcal.sqlite"
    );
    publish_with_message(sessions, id, SessionState::Running, message);
    tokio::select! {
        woken = wake.changed() => woken.is_ok(),
        () = tokio::time::sleep(retry) => true,
    }
}

/// Why a runner pauses its own session: something a technician must fix, after which
/// a resume continues at the next missing capture.
enum PauseCause<'a> {
    /// A capture did not fit on the data disk; the store removed what it had written.
    StorageFull(&'a StoreError),
    /// The robot failed mid-session (disconnected, protective stop, stalled state
    /// stream); the arm has been told to stop.
    Robot(&'a RobotError),
}

impl PauseCause<'_> {
    fn what(&self) -> String {
        match self {
            PauseCause::StorageFull(e) => format!("the data disk is full ({e})"),
            PauseCause::Robot(e) => format!("robot fault: {e}"),
        }
    }

    fn remedy(&self) -> &'static str {
        match self {
            PauseCause::StorageFull(_) => "free space in the data directory",
            PauseCause::Robot(_) => "make the robot ready as the message says",
        }
    }

    fn audit_action(&self) -> &'static str {
        match self {
            PauseCause::StorageFull(_) => "session.storage_full",
            PauseCause::Robot(_) => "session.robot_fault",
        }
    }
}

/// Pauses the session for `cause` rather than failing it (every capture stored so far
/// stays valid), says why and what to do, and waits for a wake-up (a resume or an
/// abort). If the disk is too full even to record the pause, the reserve file gives
/// its space; if that is not enough, a full disk is retried every [`STORAGE_RETRY`]
/// without a pause, while a robot fault still waits for a person. `false` when the
/// runner should end.
async fn pause_for(
    sessions: &Sessions,
    id: SessionId,
    cause: PauseCause<'_>,
    wake: &mut watch::Receiver<u64>,
) -> bool {
    let store = &sessions.store;
    if let PauseCause::Robot(_) = cause {
        // Stop first, record after. A disconnected robot cannot be told; it halts by itself.
        if let Ok(Err(e)) = sessions.cell.stop().await {
            tracing::error!(error = %e, "stopping the robot failed");
        }
    }
    let (what, remedy) = (cause.what(), cause.remedy());
    // Stored with the state, in the same write: whoever sees the pause sees why.
    let why = format!(
        "{what}; the session is paused and every capture stored so far is kept: {remedy}, then resume the session"
    );
    let mut paused = store
        .set_session_state_with_message(id, SessionState::Paused, &why)
        .await;
    if paused.as_ref().is_err_and(StoreError::is_storage_full)
        && store.release_reserve().unwrap_or(false)
    {
        tracing::warn!("the data disk is full: deleted the reserve file to record the pause");
        paused = store
            .set_session_state_with_message(id, SessionState::Paused, &why)
            .await;
    }
    let message = match &paused {
        Ok(_) => why,
        // Paused or aborted meanwhile: the loop handles the new state.
        Err(StoreError::InvalidTransition { .. }) => return true,
        // The arm never moves again without a person: a robot fault waits for a resume
        // (or abort) even when the pause itself could not be written.
        Err(pe) if matches!(cause, PauseCause::Robot(_)) => format!(
            "{what}; the pause could not be recorded ({pe}) and the arm stays stopped: {remedy}, then pause and resume the session (or abort it)"
        ),
        Err(pe) => format!(
            "{what}; the pause could not be recorded ({pe}): {remedy} and the session continues by itself (retried every {} s)",
            STORAGE_RETRY.as_secs()
        ),
    };
    // The operator's text as stored, with its cause and remedy; the ids are the span's.
    tracing::warn!(paused = paused.is_ok(), "{message}");
    // On a full disk the audit row may not fit either; the message above is logged.
    let _ = store
        .audit(
            "runner",
            cause.audit_action(),
            Some(&format!("session/{id}")),
            serde_json::json!({ "error": what, "paused": paused.is_ok() }),
        )
        .await;
    let state = paused
        .as_ref()
        .map(|s| s.state)
        .unwrap_or(SessionState::Running);
    publish_with_message(sessions, id, state, message);
    let go_on = if paused.is_ok() || matches!(cause, PauseCause::Robot(_)) {
        wake.changed().await.is_ok()
    } else {
        tokio::select! {
            woken = wake.changed() => woken.is_ok(),
            () = tokio::time::sleep(STORAGE_RETRY) => true,
        }
    };
    sessions.restore_reserve().await;
    go_on
}

/// Marks a session failed with the runner's error (stored with the state) and says so.
async fn fail(sessions: &Sessions, id: SessionId, e: ServiceError) {
    let message = e.to_string();
    tracing::error!(error = %message, "session failed");
    let store = &sessions.store;
    let state = match store
        .set_session_state_with_message(id, SessionState::Failed, &message)
        .await
    {
        Ok(s) => s.state,
        Err(_) => store
            .get_session(id)
            .await
            .map(|s| s.state)
            .unwrap_or(SessionState::Failed),
    };
    let _ = store
        .audit(
            "runner",
            "session.failed",
            Some(&format!("session/{id}")),
            serde_json::json!({ "error": message }),
        )
        .await;
    publish_with_message(sessions, id, state, message);
}

/// Publishes the session's last progress with its (new) state and a message.
fn publish_with_message(sessions: &Sessions, id: SessionId, state: SessionState, message: String) {
    let mut p = lock(&sessions.progress)
        .get(&id)
        .cloned()
        .unwrap_or_else(|| SessionProgress::empty(id));
    p.state = state;
    p.current = None;
    p.message = Some(message);
    sessions.publish(p);
}

/// What a runner keeps across the restarts of [`run_inner`] after a pause for a fault
/// (the store keeps the captures; these are not stored).
#[derive(Default)]
struct Memory {
    /// Keys skipped, with the reason, in order.
    skipped: Vec<SkippedPose>,
    /// Planned poses per placement (or why there are none).
    plans: HashMap<usize, Result<Vec<PlannedPose>, String>>,
}

async fn run_inner(
    sessions: &Sessions,
    id: SessionId,
    wake: &mut watch::Receiver<u64>,
    memory: &mut Memory,
) -> Result<(), ServiceError> {
    let store = &sessions.store;
    let session = store.get_session(id).await?;
    let plan = SessionPlan::of(&session)?;
    let poses = plan.poses();
    let mut stored: HashSet<String> = store
        .list_captures(id)
        .await?
        .into_iter()
        .map(|c| c.key)
        .collect();
    let mut skipped: HashSet<String> = memory.skipped.iter().map(|k| k.key.clone()).collect();
    let plans = &mut memory.plans;
    let mut progress = SessionProgress {
        total: poses.len(),
        captured: stored.len(),
        skipped: memory.skipped.clone(),
        ..SessionProgress::empty(id)
    };
    sessions.publish(progress.clone());
    loop {
        let state = store.get_session(id).await?.state;
        progress.state = state;
        match state {
            SessionState::Running => {}
            SessionState::Paused => {
                progress.current = None;
                sessions.publish(progress.clone());
                if wake.changed().await.is_err() {
                    return Ok(());
                }
                continue;
            }
            SessionState::Created
            | SessionState::Done
            | SessionState::Aborted
            | SessionState::Failed => {
                progress.current = None;
                sessions.publish(progress.clone());
                return Ok(());
            }
        }
        let next = poses.iter().find(|(p, i, _)| {
            let k = SessionPlan::key(*p, *i);
            !stored.contains(&k) && !skipped.contains(&k)
        });
        let Some(&(placement, index, split)) = next else {
            match store.set_session_state(id, SessionState::Done).await {
                Ok(s) => {
                    tracing::debug!(
                        captured = stored.len(),
                        skipped = skipped.len(),
                        "session done"
                    );
                    progress.state = s.state;
                    progress.current = None;
                    sessions.publish(progress.clone());
                    return Ok(());
                }
                // Paused or aborted just now: the loop handles it.
                Err(StoreError::InvalidTransition { .. }) => continue,
                Err(e) => return Err(e.into()),
            }
        };
        let key = SessionPlan::key(placement, index);
        progress.current = Some(key.clone());
        sessions.publish(progress.clone());
        // Placements beyond the config's fixed boards are placed by the technician.
        let asks_technician =
            plan.confirm_placements && placement >= sessions.settings.fixed_boards.len();
        if asks_technician
            && !plans.contains_key(&placement)
            && !lock(&sessions.confirmed).contains(&(id, placement))
            && !store
                .list_placements(id)
                .await?
                .iter()
                .any(|pl| pl.index == placement && pl.board_pose.is_some())
        {
            // Ask, then wait for the confirmation (or a pause/abort) to wake us.
            progress.awaiting_placement = Some(placement);
            progress.current = None;
            progress.message = Some(format!(
                "place the board at position {} so the camera sees it, then confirm",
                placement + 1
            ));
            sessions.publish(progress.clone());
            if wake.changed().await.is_err() {
                return Ok(());
            }
            continue;
        }
        if progress.awaiting_placement.take().is_some() {
            progress.message = None;
        }
        if let std::collections::hash_map::Entry::Vacant(slot) = plans.entry(placement) {
            let per = plan.poses_per_placement + plan.test_poses;
            let planned =
                placement::plan_placement(sessions, &session, plan.seed, placement, per).await?;
            if let Err(reason) = &planned
                && asks_technician
                && sessions.cell.sim().is_none()
            {
                // On a real cell the technician can fix this (move the board, jog the
                // arm so the camera sees all of it): ask again instead of skipping.
                lock(&sessions.confirmed).remove(&(id, placement));
                progress.awaiting_placement = Some(placement);
                progress.current = None;
                progress.message = Some(format!(
                    "{reason}; move the board or jog the arm until the camera sees all of board position {}, then confirm again",
                    placement + 1
                ));
                sessions.publish(progress.clone());
                if wake.changed().await.is_err() {
                    return Ok(());
                }
                continue;
            }
            slot.insert(planned);
        }
        let target = match &plans[&placement] {
            Ok(poses) => match poses.get(index) {
                Some(p) => Ok(p.clone()),
                None => Err(format!(
                    "the planner found only {} feasible views of placement {placement}",
                    poses.len()
                )),
            },
            Err(reason) => Err(reason.clone()),
        };
        storage::check_space(store, &sessions.settings.data)?;
        let step = match target {
            Ok(pose) => {
                let span = tracing::info_span!("capture", key = %key, placement, index);
                capture_one(sessions, &session, &pose, placement, split, &key)
                    .instrument(span)
                    .await?
            }
            Err(reason) => Step::Skipped(reason),
        };
        match step {
            Step::Stored(c) => {
                sessions.thumbnails.warm(c);
                stored.insert(key);
                progress.captured = stored.len();
                progress.last_capture = Some(c);
            }
            Step::Skipped(reason) => {
                store
                    .audit(
                        "runner",
                        "capture.skipped",
                        Some(&format!("session/{id}")),
                        serde_json::json!({ "key": key, "reason": reason }),
                    )
                    .await?;
                skipped.insert(key.clone());
                let pose = SkippedPose { key, reason };
                memory.skipped.push(pose.clone());
                progress.skipped.push(pose);
            }
            Step::Interrupted => {}
        }
        progress.current = None;
        sessions.publish(progress.clone());
    }
}

async fn still_running(sessions: &Sessions, id: SessionId) -> Result<bool, ServiceError> {
    Ok(sessions.store.get_session(id).await?.state == SessionState::Running)
}

async fn capture_one(
    sessions: &Sessions,
    session: &Session,
    pose: &PlannedPose,
    placement: usize,
    split: Split,
    key: &str,
) -> Result<Step, ServiceError> {
    let id = session.id;
    let cell = &sessions.cell;
    // Through the plan's start pose when the direct path is blocked.
    if pose.via_start
        && let Err(e) = cell.move_joints(robot_home(session)?).await?
    {
        if !still_running(sessions, id).await? {
            return Ok(Step::Interrupted);
        }
        return Err(ServiceError::Robot(e));
    }
    // Move.
    if let Err(e) = cell.move_joints(pose.joints.clone()).await? {
        if !still_running(sessions, id).await? {
            return Ok(Step::Interrupted);
        }
        return if refuses_target(&e) {
            Ok(Step::Skipped(format!("unreachable: {e}")))
        } else {
            Err(ServiceError::Robot(e))
        };
    }
    // Settle.
    cell.settle().await;
    // Grab, retrying once.
    let frame = match cell.grab_retrying().await? {
        Ok(f) => f,
        Err(reason) => return Ok(Step::Skipped(reason)),
    };
    // Where the arm is (at rest after the move).
    let (joints, flange) = cell.joints_and_flange().await?;
    let joints = joints?;
    let captured_at_ms = Some((frame.unix_seconds() * 1e3) as i64);
    // Encode and detect.
    let board = session.board;
    let (png, detection) = match blocking(move || encode_and_detect(frame, board)).await? {
        Ok(v) => v,
        Err(reason) => return Ok(Step::Skipped(reason)),
    };
    let capture = NewCapture {
        key: key.to_string(),
        placement,
        split,
        joints: Some(joints.positions),
        flange_pose: flange.ok(),
        image_bytes: png,
        depth_bytes: None,
        captured_at_ms,
        detection: Some(detection),
    };
    match sessions.store.add_capture(id, capture).await {
        Ok(c) => {
            tracing::debug!(capture_id = c.0, "capture stored");
            Ok(Step::Stored(c))
        }
        // Paused (or aborted) while this capture was in flight: not an error; the loop
        // re-reads the state and, once resumed, takes the capture again under its key.
        // Checked by variant, not by re-reading the state, which a quick resume may
        // already have turned back to running.
        Err(StoreError::NotAcceptingCaptures { .. }) => Ok(Step::Interrupted),
        Err(e) => Err(e.into()),
    }
}

/// The model's home pose (the planner's start).
fn robot_home(session: &Session) -> Result<Vec<f64>, ServiceError> {
    session
        .model()
        .map(|m| m.home)
        .map_err(|e| ServiceError::Invalid {
            what: format!("session {}", session.id),
            reason: format!("robot model '{}': {e}", session.robot),
        })
}
