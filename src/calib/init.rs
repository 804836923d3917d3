//! Initial values: intrinsics (nominal or Zhang), per-image board poses (PnP),
//! a consistent corner order per placement for 180°-symmetric boards, hand-eye by a
//! closed form on nominal kinematics, and one board pose per placement.

use super::camera_only::calibrate_camera_only;
use super::lm::LmOptions;
use super::pnp::{PnpOptions, solve_pnp, zhang_intrinsics};
use super::problem::{Problem, Skipped};
use super::state::State;
use crate::camera_model::Intrinsics;
use crate::geometry::{HandEyeMethod, HandEyeOptions, Pose, solve_hand_eye_grouped};
use crate::kinematics::Mdh;
use nalgebra::{Isometry3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Why initialisation failed.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    /// Intrinsics could not be estimated.
    #[error("initial intrinsics: {0}; pass nominal intrinsics from the camera's data sheet")]
    Intrinsics(String),
    /// Hand-eye closed form failed.
    #[error("initial hand-eye: {0}")]
    HandEye(#[from] crate::geometry::HandEyeError),
    /// A placement has no usable training capture.
    #[error("placement {0} has no usable training capture; capture at least 3 poses per placement")]
    EmptyPlacement(usize),
}

/// Mean of poses: chordal quaternion mean for rotation, arithmetic mean for translation.
pub fn mean_pose(poses: &[Pose]) -> Pose {
    let mut m = Matrix4::zeros();
    let mut t = Vector3::zeros();
    for p in poses {
        let q = p.rotation.into_inner().coords;
        m += q * q.transpose();
        t += p.translation.vector;
    }
    let eig = m.symmetric_eigen();
    let (imax, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap_or((0, &0.0));
    let q = eig.eigenvectors.column(imax);
    let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
    Isometry3::from_parts(Translation3::from(t / poses.len().max(1) as f64), rot)
}

/// Screw invariants of a motion: rotation angle and pitch (translation along the axis).
fn screw(p: &Pose) -> (f64, f64) {
    let angle = p.rotation.angle();
    let pitch = p
        .rotation
        .axis()
        .map(|a| a.dot(&p.translation.vector))
        .unwrap_or(0.0);
    (angle, pitch)
}

/// Mismatch of two motions' screw invariants (hand-eye free: `A X = X B` preserves them).
fn screw_mismatch(a: &Pose, b: &Pose) -> f64 {
    let (aa, ap) = screw(a);
    let (ba, bp) = screw(b);
    (aa - ba).abs() + (ap.abs() - bp.abs()).abs() / 0.05
}

/// Largest screw mismatch (radians-equivalent) accepted when resolving corner order.
const ORDER_MISMATCH_LIMIT: f64 = 5f64.to_radians();

/// Computes initial values and resolves the corner order of symmetric boards. Captures
/// whose order cannot be resolved, or whose PnP fails, are removed from `problem` and
/// listed in the returned skip list.
pub fn initialize(
    problem: &mut Problem,
    nominal_intrinsics: Option<Intrinsics>,
    t_ee_cam_nominal: Option<Pose>,
    kinematics: Option<&Mdh>,
) -> Result<(State, Vec<Skipped>), InitError> {
    let mut skipped = Vec::new();
    let plane: Vec<[f64; 2]> = problem.object_points.iter().map(|p| [p.x, p.y]).collect();
    let intrinsics = match nominal_intrinsics {
        Some(k) => k,
        None => {
            let views: Vec<_> = problem
                .train()
                .iter()
                .map(|&o| (plane.clone(), problem.observations[o].corners.clone()))
                .collect();
            zhang_intrinsics(&views).map_err(|e| InitError::Intrinsics(e.to_string()))?
        }
    };
    // PnP for every capture; drop those it cannot handle.
    let mut poses = Vec::new();
    let mut keep = Vec::new();
    for ob in &problem.observations {
        match solve_pnp(
            &intrinsics,
            &problem.object_points,
            &ob.corners,
            &PnpOptions::default(),
        ) {
            Ok(r) => {
                poses.push(r.pose);
                keep.push(true);
            }
            Err(e) => {
                skipped.push(Skipped {
                    id: ob.id.clone(),
                    reason: format!("board pose (PnP) failed: {e}"),
                });
                keep.push(false);
            }
        }
    }
    retain(problem, &keep);
    let mdh = kinematics
        .cloned()
        .unwrap_or_else(|| problem.model.nominal.clone());
    let mut state = State {
        mdh,
        t_ee_cam: t_ee_cam_nominal.unwrap_or_else(Pose::identity),
        intrinsics,
        boards: vec![Pose::identity(); problem.placements],
        image_poses: poses,
        pose_errors: Vec::new(),
        compliance: Vec::new(),
    };
    let n = problem.board.corner_count();
    let symmetric = (problem.board.cols % 2) == (problem.board.rows % 2);
    if symmetric {
        // Reversing the corner list turns the board 180° about its centre.
        let s = problem.board.square_mm * 1e-3;
        let c = Vector3::new(
            (problem.board.cols - 1) as f64 * s / 2.0,
            (problem.board.rows - 1) as f64 * s / 2.0,
            0.0,
        );
        let flip = Isometry3::from_parts(
            Translation3::from(2.0 * c),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        let mut keep = vec![true; problem.observations.len()];
        for p in 0..problem.placements {
            let members: Vec<usize> = (0..problem.observations.len())
                .filter(|&o| problem.observations[o].placement == p)
                .collect();
            let mut decided: Vec<usize> = Vec::new();
            for &o in &members {
                if decided.is_empty() {
                    decided.push(o);
                    continue;
                }
                let ee_o = problem.t_base_ee(&state, o);
                // Median mismatch against the captures already decided: robust to one
                // poor PnP pose among them.
                let score = |cam_o: &Pose| -> f64 {
                    let mut m: Vec<f64> = decided
                        .iter()
                        .map(|&d| {
                            let a = ee_o.inverse() * problem.t_base_ee(&state, d);
                            let b = cam_o * state.image_poses[d].inverse();
                            screw_mismatch(&a, &b)
                        })
                        .collect();
                    m.sort_by(f64::total_cmp);
                    m[m.len() / 2]
                };
                let as_is = score(&state.image_poses[o]);
                let flipped_pose = state.image_poses[o] * flip;
                let reversed = score(&flipped_pose);
                let (best, flip_it) = if reversed < as_is {
                    (reversed, true)
                } else {
                    (as_is, false)
                };
                let other = if flip_it { as_is } else { reversed };
                if best > ORDER_MISMATCH_LIMIT || other < 2.0 * best {
                    keep[o] = false;
                    skipped.push(Skipped {
                        id: problem.observations[o].id.clone(),
                        reason: format!(
                            "corner order of the 180°-symmetric board could not be resolved (screw mismatch {:.2}° as detected, {:.2}° reversed)",
                            as_is.to_degrees(),
                            reversed.to_degrees()
                        ),
                    });
                    continue;
                }
                if flip_it {
                    let ob = &mut problem.observations[o];
                    ob.corners.reverse();
                    ob.reversed = true;
                    state.image_poses[o] = flipped_pose;
                }
                decided.push(o);
            }
        }
        let kept: Vec<Pose> = state
            .image_poses
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect();
        retain(problem, &keep);
        state.image_poses = kept;
        debug_assert_eq!(n, problem.board.corner_count());
    }
    // Hand-eye from the training captures, pairs within each placement.
    let train = problem.train();
    state.t_ee_cam = closed_form_hand_eye(problem, &state, HandEyeMethod::Park)?;
    // Board per placement: mean of t_base_ee · t_ee_cam · t_cam_board over its captures.
    for p in 0..problem.placements {
        let estimates: Vec<Pose> = train
            .iter()
            .filter(|&&o| problem.observations[o].placement == p)
            .map(|&o| problem.t_base_ee(&state, o) * state.t_ee_cam * state.image_poses[o])
            .collect();
        if estimates.is_empty() {
            return Err(InitError::EmptyPlacement(p));
        }
        state.boards[p] = mean_pose(&estimates);
    }
    Ok((state, skipped))
}

/// Closed-form hand-eye from the training captures' flange poses (under `state`'s
/// kinematics) and PnP board poses, with motion pairs formed within each placement.
pub(crate) fn closed_form_hand_eye(
    problem: &Problem,
    state: &State,
    method: HandEyeMethod,
) -> Result<Pose, crate::geometry::HandEyeError> {
    let train = problem.train();
    let ee: Vec<Pose> = train.iter().map(|&o| problem.t_base_ee(state, o)).collect();
    let cam: Vec<Pose> = train.iter().map(|&o| state.image_poses[o]).collect();
    let groups: Vec<usize> = train
        .iter()
        .map(|&o| problem.observations[o].placement)
        .collect();
    solve_hand_eye_grouped(&ee, &cam, &groups, method, &HandEyeOptions::default())
}

fn retain(problem: &mut Problem, keep: &[bool]) {
    let mut i = 0;
    problem.observations.retain(|_| {
        let k = keep[i];
        i += 1;
        k
    });
}

/// The images-only stage: OpenCV's calibrateCamera objective over the training views
/// ([`calibrate_camera_only`]), so that the starting intrinsics owe nothing to the
/// robot's poses (which would otherwise pull them towards whatever the arm's errors
/// need). Refines `state`'s intrinsics and image poses (the test views' by PnP under
/// the refined intrinsics); leaves them as they are if the refinement fails.
pub fn refine_intrinsics_from_images(problem: &Problem, state: &mut State) {
    let train = problem.train();
    let views: Vec<Vec<[f64; 2]>> = train
        .iter()
        .map(|&o| problem.observations[o].corners.clone())
        .collect();
    let refined = calibrate_camera_only(
        &problem.object_points,
        &views,
        state.intrinsics,
        train.iter().map(|&o| state.image_poses[o]).collect(),
        &[false; 9],
        &LmOptions::default(),
    );
    let finite = refined.intrinsics.to_array().iter().all(|v| v.is_finite());
    if !(finite && refined.intrinsics.fx > 0.0 && refined.intrinsics.fy > 0.0) {
        return;
    }
    for (&o, p) in train.iter().zip(&refined.poses) {
        state.image_poses[o] = *p;
    }
    for (o, ob) in problem.observations.iter().enumerate() {
        if ob.split != super::problem::Split::Train
            && let Ok(r) = solve_pnp(
                &refined.intrinsics,
                &problem.object_points,
                &ob.corners,
                &PnpOptions::default(),
            )
        {
            state.image_poses[o] = r.pose;
        }
    }
    state.intrinsics = refined.intrinsics;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_of_identical_poses_is_that_pose() {
        let p = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let m = mean_pose(&[p, p, p]);
        assert!((m.to_homogeneous() - p.to_homogeneous()).abs().max() < 1e-12);
    }
}
