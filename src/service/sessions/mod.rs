//! The sessions owner: capture sessions from the API's request to `done`. It keeps the
//! runners of this process (one task per running session, [`runner`]), their live
//! progress and the placements technicians confirmed; the session rows, their state
//! and the reason for it are the store's.
//!
//! State changes asked for through the API are written to the store first (the store
//! refuses an invalid transition), then the session's runner is woken; a runner that
//! changes the state itself (a pause for a fault, a failure) writes the reason with the
//! state in the same store write, and publishes its progress after it.

mod action;
mod placement;
mod runner;

pub use action::SessionAction;

use super::cell::{Arm, Cell};
use super::events::{Events, ServiceEvent, SessionProgress};
use super::tasks::{Tasks, lock};
use super::thumbnails::Thumbnails;
use super::{ServiceError, storage};
use crate::config::DataSection;
use crate::dataset::Split;
use crate::geometry::Pose;
use crate::kinematics::NominalTable;
use crate::store::{NewSession, Session, SessionId, SessionState, Store};
use crate::target::{BoardSpec, ImageSize};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use tokio::sync::watch;
use tracing::Instrument;

/// Upper bound of train + test poses per placement a session may ask for.
pub const MAX_POSES_PER_PLACEMENT: usize = 1000;

/// A new session as the API asks for it.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionRequest {
    /// Label (default `session`).
    #[serde(default)]
    pub name: Option<String>,
    /// Board placements to use (the first N of the cell).
    #[schema(minimum = 1)]
    pub placements: usize,
    /// Training poses per placement.
    #[schema(minimum = 1)]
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

/// What a session captures; stored as the session's `parameters`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SessionPlan {
    /// Board placements (the first N of the cell).
    pub placements: usize,
    /// Training poses per placement.
    pub poses_per_placement: usize,
    /// Test poses per placement (indices after the training ones).
    pub test_poses: usize,
    /// Seed of the pose sampler.
    pub seed: u64,
    /// Wait for the technician's confirmation before locating each placement's board.
    #[serde(default)]
    pub confirm_placements: bool,
}

impl SessionPlan {
    /// Every pose in capture order: (placement, index, split).
    pub fn poses(&self) -> Vec<(usize, usize, Split)> {
        let per = self.poses_per_placement + self.test_poses;
        (0..self.placements)
            .flat_map(|p| {
                (0..per).map(move |i| {
                    let split = if i < self.poses_per_placement {
                        Split::Train
                    } else {
                        Split::Test
                    };
                    (p, i, split)
                })
            })
            .collect()
    }

    /// The capture key of a pose.
    pub fn key(placement: usize, index: usize) -> String {
        format!("p{placement}-{index}")
    }

    /// The plan stored with `session`.
    fn of(session: &Session) -> Result<SessionPlan, ServiceError> {
        serde_json::from_value(session.parameters.clone()).map_err(|e| ServiceError::Invalid {
            what: format!("session {}", session.id),
            reason: format!("its parameters are not a capture plan ({e})"),
        })
    }
}

/// A session with its live progress.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct SessionView {
    /// The stored session.
    #[serde(flatten)]
    pub session: Session,
    /// Progress of its runner in this process, if one ran. Its `message` is the
    /// stored reason of the session's state when one was recorded with it.
    pub progress: Option<SessionProgress>,
}

/// What sessions take from the service's settings.
pub(super) struct CaptureSettings {
    /// The board sessions capture.
    pub(super) board: BoardSpec,
    /// `t_base_board` of boards mounted at fixed places.
    pub(super) fixed_boards: Vec<Pose>,
    /// The nominal kinematics recorded in every new session.
    pub(super) nominal: Option<NominalTable>,
    /// `[data]`: free-space floor, reserve, busy timeout.
    pub(super) data: DataSection,
}

/// The sessions owner (see the module doc).
pub(super) struct Sessions {
    store: Store,
    cell: Arc<Cell>,
    events: Events,
    tasks: Tasks,
    thumbnails: Arc<Thumbnails>,
    settings: CaptureSettings,
    /// Wakes runners when their session's state changed (value: a change counter).
    runners: Mutex<HashMap<SessionId, watch::Sender<u64>>>,
    /// Last progress each runner published.
    progress: Mutex<HashMap<SessionId, SessionProgress>>,
    /// Placements confirmed by the technician: (session, placement index).
    confirmed: Mutex<HashSet<(SessionId, usize)>>,
}

impl Sessions {
    pub(super) fn new(
        store: Store,
        cell: Arc<Cell>,
        events: Events,
        tasks: Tasks,
        thumbnails: Arc<Thumbnails>,
        settings: CaptureSettings,
    ) -> Self {
        Sessions {
            store,
            cell,
            events,
            tasks,
            thumbnails,
            settings,
            runners: Mutex::new(HashMap::new()),
            progress: Mutex::new(HashMap::new()),
            confirmed: Mutex::new(HashSet::new()),
        }
    }

    /// Records a runner's progress and publishes it.
    fn publish(&self, p: SessionProgress) {
        lock(&self.progress).insert(p.session, p.clone());
        self.events.send(ServiceEvent::Session(p));
    }

    /// Creates a session (state `created`) after checking the request against the cell.
    pub(super) async fn create(&self, r: SessionRequest) -> Result<Session, ServiceError> {
        self.check_request(&r)?;
        let info = self.cell.camera_info();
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
            .store
            .create_session(NewSession {
                name: r
                    .name
                    .filter(|n| !n.trim().is_empty())
                    .unwrap_or_else(|| "session".into()),
                robot: self.cell.robot_name().to_string(),
                board: self.settings.board,
                camera: ImageSize {
                    width: info.width,
                    height: info.height,
                },
                parameters,
                nominal: self.settings.nominal.clone(),
            })
            .await?;
        Ok(self.store.get_session(id).await?)
    }

    /// Checks a session request against the cell (also used for schedules' plans).
    pub(super) fn check_request(&self, r: &SessionRequest) -> Result<(), ServiceError> {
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
        if r.poses_per_placement.saturating_add(r.test_poses) > MAX_POSES_PER_PLACEMENT {
            return Err(invalid(format!(
                "at most {MAX_POSES_PER_PLACEMENT} poses per placement (train + test)"
            )));
        }
        let fixed = self.settings.fixed_boards.len();
        if let Some(sim) = self.cell.sim() {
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

    /// A session with its progress. The state and its reason come from one read of
    /// the store, so the view never shows a new state without the reason stored with
    /// it (the runner's progress is published after the store write).
    pub(super) async fn view(&self, id: SessionId) -> Result<SessionView, ServiceError> {
        let session = self.store.get_session(id).await?;
        let mut progress = lock(&self.progress).get(&id).cloned();
        if let (Some(p), Some(why)) = (progress.as_mut(), &session.state_message) {
            p.message = Some(why.clone());
        }
        Ok(SessionView { session, progress })
    }

    /// Starts a created session: takes the arm and spawns its runner.
    pub(super) async fn start(self: &Arc<Self>, id: SessionId) -> Result<Session, ServiceError> {
        let s = self.store.get_session(id).await?;
        if s.state != SessionState::Created {
            let hint = if s.state == SessionState::Paused {
                "start; a paused session is resumed, not started"
            } else {
                "start; only a created session can be started"
            };
            return Err(refuse(&s, hint));
        }
        let arm = self.cell.take_arm_for_session(id)?;
        let s = self
            .store
            .set_session_state(id, SessionState::Running)
            .await?;
        self.spawn_runner(id, arm);
        Ok(s)
    }

    /// Pauses a running session after its current capture.
    pub(super) async fn pause(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self
            .store
            .set_session_state(id, SessionState::Paused)
            .await?;
        self.wake(id);
        Ok(s)
    }

    /// Resumes a paused session (restarting its runner if none is alive).
    pub(super) async fn resume(self: &Arc<Self>, id: SessionId) -> Result<Session, ServiceError> {
        let s = self.store.get_session(id).await?;
        if s.state != SessionState::Paused {
            return Err(refuse(
                &s,
                "resume; only a paused session can be resumed (start a created one)",
            ));
        }
        let alive = lock(&self.runners).contains_key(&id);
        let arm = if alive {
            None
        } else {
            Some(self.cell.take_arm_for_session(id)?)
        };
        let s = self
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
    pub(super) async fn abort(&self, id: SessionId) -> Result<Session, ServiceError> {
        let s = self
            .store
            .set_session_state(id, SessionState::Aborted)
            .await?;
        if self.cell.owner() == Some(id) {
            let _ = self.cell.stop().await;
        }
        self.wake(id);
        Ok(s)
    }

    /// The technician placed the board at position `placement` (0-based) of a session
    /// that asks for confirmations; its runner goes on to locate it.
    pub(super) async fn confirm(
        &self,
        id: SessionId,
        placement: usize,
        actor: &str,
    ) -> Result<(), ServiceError> {
        let s = self.store.get_session(id).await?;
        let plan = SessionPlan::of(&s)?;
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
        lock(&self.confirmed).insert((id, placement));
        self.store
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

    /// Stops the arm at once (without taking the motion lock), then pauses the session
    /// that owned it.
    pub(super) async fn stop_robot(&self) -> Result<Option<SessionId>, ServiceError> {
        self.cell.stop().await??;
        let mut paused = None;
        if let Some(id) = self.cell.owner()
            && self
                .store
                .set_session_state(id, SessionState::Paused)
                .await
                .is_ok()
        {
            paused = Some(id);
            self.wake(id);
        }
        self.events.send(ServiceEvent::RobotStopped {
            paused_session: paused,
        });
        Ok(paused)
    }

    /// After a restart: a runner for every session left `running`.
    pub(super) async fn resume_after_restart(self: &Arc<Self>) -> Result<(), ServiceError> {
        for s in self.store.list_sessions().await? {
            if s.state == SessionState::Running {
                tracing::info!(session_id = s.id.0, "resuming session after a restart");
                let arm = self.cell.take_arm_for_session(s.id)?;
                self.spawn_runner(s.id, arm);
            }
        }
        Ok(())
    }

    /// Makes the data disk's reserve file again if it is missing (see [`storage`]).
    pub(super) async fn restore_reserve(&self) {
        storage::restore_reserve(&self.store, &self.settings.data).await;
    }

    fn wake(&self, id: SessionId) {
        if let Some(tx) = lock(&self.runners).get(&id) {
            tx.send_modify(|n| *n += 1);
        }
    }

    /// Spawns the runner of `id`, which owns `arm` until it ends.
    fn spawn_runner(self: &Arc<Self>, id: SessionId, arm: Arm) {
        let (tx, rx) = watch::channel(0u64);
        lock(&self.runners).insert(id, tx);
        let sessions = self.clone();
        // A root span: the runner outlives the request (or restart) that started it.
        let span = tracing::info_span!(parent: None, "session", session_id = id.0);
        self.tasks.spawn(
            async move {
                runner::run(&sessions, id, rx).await;
                lock(&sessions.runners).remove(&id);
                drop(arm);
            }
            .instrument(span),
        );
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
