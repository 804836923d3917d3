//! Where a session's poses come from: for each placement, take the board pose from the
//! config (`[board] fixed_poses`, boards mounted at fixed places) or locate the board
//! once from a seed view (detect, PnP, forward kinematics under the best estimate
//! available: the robot's active calibration, else nominal kinematics and the nominal
//! camera), plan collision-checked, observability-ranked poses around it with
//! [`crate::planner::plan`], and store that board pose with the session.
//!
//! Planning is deterministic: the same stored board pose, session seed and placement
//! give the same poses (the plan starts from the model's home pose, not from wherever
//! the arm happens to be), so a session resumed after a crash captures the missing keys
//! at the poses it would have used.

use super::Sessions;
use crate::calib::{CameraArm, PnpOptions, solve_pnp};
use crate::camera_model::Intrinsics;
use crate::geometry::{Pose, pose_from_rows, pose_to_rows};
use crate::kinematics::{RobotModel, fk};
use crate::planner::{
    CollisionModel, Environment, Estimate, PlanError, PlanOptions, PlanRequest, PlannedPose,
};
use crate::service::ServiceError;
use crate::service::cell::{encode_and_detect, refuses_target};
use crate::service::tasks::blocking;
use crate::store::Session;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The best current estimate of the cell: the active calibration, else nominal
/// kinematics with the nominal D435-like camera scaled to the camera's image width.
async fn estimate(sessions: &Sessions, model: &RobotModel, width: u32) -> Estimate {
    if let Ok(Some(rec)) = sessions
        .store
        .active_calibration(sessions.cell.robot_name())
        .await
        && let Ok(cal) = rec.calibration.camera_arm(model)
    {
        let CameraArm {
            mdh,
            t_ee_cam,
            intrinsics,
            // Planning needs the camera's view to a few millimetres; the sag is below.
            sag: _,
        } = cal;
        return Estimate {
            mdh,
            t_ee_cam,
            intrinsics,
        };
    }
    let mut e = Estimate::nominal_d435(model);
    let s = f64::from(width) / 1920.0;
    let k = e.intrinsics;
    e.intrinsics = Intrinsics::pinhole(
        k.fx * s,
        k.fy * s,
        (k.cx + 0.5) * s - 0.5,
        (k.cy + 0.5) * s - 0.5,
    );
    e
}

/// Locates placement `p`'s board (or reads it from the session) and plans `count`
/// poses around it. `Err(reason)`: the placement cannot be captured (its poses are
/// skipped with that reason); `ServiceError`: the session cannot go on.
pub(super) async fn plan_placement(
    sessions: &Sessions,
    session: &Session,
    seed: u64,
    p: usize,
    count: usize,
) -> Result<Result<Vec<PlannedPose>, String>, ServiceError> {
    let model = session.model().map_err(|e| ServiceError::Invalid {
        what: format!("session {}", session.id),
        reason: format!("robot model '{}': {e}", session.robot),
    })?;
    let info = sessions.cell.camera_info();
    let est = estimate(sessions, &model, info.width).await;
    let stored = sessions
        .store
        .list_placements(session.id)
        .await?
        .into_iter()
        .find(|pl| pl.index == p)
        .and_then(|pl| pl.board_pose);
    // A board pose comes from the session (located before a restart), from the
    // config (boards mounted at fixed places), or is located now from a seed view.
    let t_base_board = match &stored {
        Some(rows) => pose_from_rows(rows).map_err(|e| ServiceError::Invalid {
            what: format!("placement {p} of session {}", session.id),
            reason: format!("its stored board pose: {e}"),
        })?,
        None => match sessions.settings.fixed_boards.get(p) {
            Some(t) => *t,
            None => match locate(sessions, session, &est, seed, p).await? {
                Ok(t) => t,
                Err(reason) => return Ok(Err(reason)),
            },
        },
    };
    let collision = CollisionModel::for_robot(&model, None).map_err(|e| ServiceError::Invalid {
        what: format!("session {}", session.id),
        reason: format!("collision model of '{}': {e}", model.name),
    })?;
    let mut req = PlanRequest {
        start: Some(model.home.clone()),
        model,
        collision,
        estimate: est,
        image: crate::target::ImageSize {
            width: info.width,
            height: info.height,
        },
        board: session.board,
        t_base_board,
        environment: Environment {
            table_z: Some(sessions.cell.table_z()),
            boxes: Vec::new(),
        },
        captured: Vec::new(),
        count,
        options: PlanOptions::default(),
    };
    let plan_seed = seed ^ ((p as u64 + 1) << 40);
    let planned = blocking(move || {
        let mut rng = ChaCha8Rng::seed_from_u64(plan_seed);
        match crate::planner::plan(&req, &mut rng) {
            Ok(plan) => Ok(plan.poses),
            // Fewer feasible views than asked (a board near the edge of the reach):
            // capture those, skip the rest with the reason.
            Err(PlanError::TooFewViews { found, .. }) if found > 0 => {
                req.count = found;
                let mut rng = ChaCha8Rng::seed_from_u64(plan_seed);
                crate::planner::plan(&req, &mut rng).map(|p| p.poses)
            }
            Err(e) => Err(e),
        }
        .map_err(|e| format!("planning placement {p}: {e}"))
    })
    .await?;
    // Kept with the session only once it has poses: a resumed session then plans the
    // same poses, and a board that could not be planned around is located afresh.
    if stored.is_none() && planned.is_ok() {
        sessions
            .store
            .set_placement_pose(session.id, p, pose_to_rows(&t_base_board))
            .await?;
    }
    Ok(planned)
}

/// `t_base_board` of placement `p` from a seed view. On the simulated cell the seed
/// view is drawn from the world (as a technician would jog the arm to see the board);
/// on a real cell it is the arm's current pose, where the technician left it when
/// confirming the placement (the arm does not move).
async fn locate(
    sessions: &Sessions,
    session: &Session,
    est: &Estimate,
    seed: u64,
    p: usize,
) -> Result<Result<Pose, String>, ServiceError> {
    let cell = &sessions.cell;
    if let Some(sim) = cell.sim().cloned() {
        let view_seed = seed ^ 0x05ee_d0fb_0a7d ^ p as u64;
        let q = blocking(move || {
            let mut rng = ChaCha8Rng::seed_from_u64(view_seed);
            sim.world().sample_view(p, None, &mut rng)
        })
        .await?;
        let q = match q {
            Ok(q) => q,
            Err(e) => return Ok(Err(format!("no seed view of placement {p}: {e}"))),
        };
        match cell.move_joints(q).await? {
            Ok(_) => {}
            Err(e) if refuses_target(&e) => {
                return Ok(Err(format!(
                    "moving to the seed view of placement {p}: {e}"
                )));
            }
            Err(e) => return Err(ServiceError::Robot(e)),
        }
        cell.settle().await;
    }
    let frame = match cell.grab_retrying().await? {
        Ok(f) => f,
        Err(e) => return Ok(Err(format!("grabbing the seed view of placement {p}: {e}"))),
    };
    let board = session.board;
    let corners = match blocking(move || encode_and_detect(frame, board)).await? {
        Ok((_, d)) if d.found => d.corners.unwrap_or_default(),
        Ok(_) => {
            return Ok(Err(format!(
                "no complete board in the seed view of placement {p}"
            )));
        }
        Err(e) => return Ok(Err(e)),
    };
    let joints = cell.joint_state().await??.positions;
    let pnp = match solve_pnp(
        &est.intrinsics,
        &board.object_points(),
        &corners,
        &PnpOptions::default(),
    ) {
        Ok(r) => r,
        Err(e) => return Ok(Err(format!("locating the board of placement {p}: {e}"))),
    };
    let t_base_ee = fk(&est.mdh, &joints).map_err(|e| ServiceError::Invalid {
        what: format!("the robot's joint state at the seed view of placement {p}"),
        reason: format!("{e}; does robot.model match the connected arm?"),
    })?;
    Ok(Ok(t_base_ee * est.t_ee_cam * pnp.pose))
}
