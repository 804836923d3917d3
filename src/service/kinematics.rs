//! Forward and inverse kinematics under the robot's active calibration, for an MES
//! that sends targets in the base frame. Poses are `t_base_ee` (the flange in the base
//! frame, metres) and `t_base_cam`; joints in radians, checked against the model's
//! joint count and limits.

use super::{Service, ServiceError};
use crate::calib::CameraArm;
use crate::geometry::Pose;
use crate::kinematics::{IkOptions, RobotModel, solve_ik};
use crate::store::CalibrationId;

/// Position and rotation tolerance of the IK search (m, rad): tight, because the
/// answer is meant to be sent to the robot as it is.
pub const IK_TOLERANCE: f64 = 1e-7;

/// The active calibration's kinematics.
#[derive(Debug, Clone)]
pub struct ActiveKinematics {
    /// The calibration.
    pub calibration: CalibrationId,
    /// The robot model, with the calibration's nominal table.
    pub model: RobotModel,
    /// Calibrated kinematics, hand-eye and intrinsics.
    pub arm: CameraArm,
}

/// Flange and camera poses for a joint vector.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardKinematics {
    /// The calibration used.
    pub calibration: CalibrationId,
    /// The flange in the base frame.
    pub t_base_ee: Pose,
    /// The camera in the base frame.
    pub t_base_cam: Pose,
}

/// Joints that reach a flange pose.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseKinematics {
    /// The calibration used.
    pub calibration: CalibrationId,
    /// Joint angles, radians.
    pub joints: Vec<f64>,
    /// Distance of the reached flange position from the target, metres.
    pub position_error_m: f64,
    /// Angle between the reached and the target orientation, radians.
    pub rotation_error_rad: f64,
}

/// `q` has the model's joint count and lies within its limits; `what` names it in the
/// error (`joints`, `seed`).
fn check_joints(model: &RobotModel, q: &[f64], what: &str) -> Result<(), ServiceError> {
    let invalid = |reason: String| ServiceError::Invalid {
        what: what.to_string(),
        reason,
    };
    model.check_joints(q).map_err(|e| invalid(e.to_string()))?;
    if let Some((i, (v, l))) = q
        .iter()
        .zip(&model.limits)
        .enumerate()
        .find(|(_, (v, l))| **v < l.lower || **v > l.upper)
    {
        return Err(invalid(format!(
            "joint {} = {v:.4} rad is outside its limits [{:.4}, {:.4}] rad",
            i + 1,
            l.lower,
            l.upper
        )));
    }
    Ok(())
}

impl Service {
    /// The active calibration's kinematics, or [`ServiceError::NoActiveCalibration`].
    pub async fn active_kinematics(&self) -> Result<ActiveKinematics, ServiceError> {
        let robot = self.robot_name();
        let Some(rec) = self.store().active_calibration(robot).await? else {
            return Err(ServiceError::NoActiveCalibration {
                robot: robot.to_string(),
            });
        };
        let internal = |e: &dyn std::fmt::Display| {
            ServiceError::Internal(format!("active calibration {}: {e}", rec.id))
        };
        let model = RobotModel::load_with(&rec.calibration.robot, rec.calibration.nominal.as_ref())
            .map_err(|e| internal(&e))?;
        let arm = rec
            .calibration
            .camera_arm(&model)
            .map_err(|e| internal(&e))?;
        Ok(ActiveKinematics {
            calibration: rec.id,
            model,
            arm,
        })
    }

    /// Flange and camera poses for `joints` under the active calibration.
    pub async fn forward_kinematics(
        &self,
        joints: &[f64],
    ) -> Result<ForwardKinematics, ServiceError> {
        let k = self.active_kinematics().await?;
        check_joints(&k.model, joints, "joints")?;
        let t_base_ee = k.arm.t_base_ee(joints).map_err(|e| ServiceError::Invalid {
            what: "joints".into(),
            reason: e.to_string(),
        })?;
        Ok(ForwardKinematics {
            calibration: k.calibration,
            t_base_ee,
            t_base_cam: t_base_ee * k.arm.t_ee_cam,
        })
    }

    /// Joints that put the flange at `target` under the active calibration, searched
    /// from `seed` (checked like joints) and then from the model's home pose, to
    /// [`IK_TOLERANCE`]; the search runs off the async workers.
    pub async fn inverse_kinematics(
        &self,
        target: Pose,
        seed: Option<Vec<f64>>,
    ) -> Result<InverseKinematics, ServiceError> {
        let k = self.active_kinematics().await?;
        let mut seeds = Vec::new();
        if let Some(s) = seed {
            check_joints(&k.model, &s, "seed")?;
            seeds.push(s);
        }
        seeds.push(k.model.home.clone());
        let opts = IkOptions {
            position_tolerance: IK_TOLERANCE,
            rotation_tolerance: IK_TOLERANCE,
            ..IkOptions::default()
        };
        let id = k.calibration;
        let (model, mdh) = (k.model, k.arm.mdh.clone());
        let q_arm =
            tokio::task::spawn_blocking(move || solve_ik(&model, &mdh, &target, &seeds, &opts))
                .await
                .map_err(|e| ServiceError::Internal(format!("IK task: {e}")))?
                .map_err(|e| ServiceError::Invalid {
                    what: format!("no joint solution for t_base_ee under calibration {id}"),
                    reason: e.to_string(),
                })?;
        // Where the arm must stand, then the reading that puts it there under its sag.
        let q = k
            .arm
            .encoder_joints(&q_arm)
            .map_err(|e| ServiceError::Internal(format!("sag of an IK solution: {e}")))?;
        let reached = k
            .arm
            .t_base_ee(&q)
            .map_err(|e| ServiceError::Internal(format!("FK of an IK solution: {e}")))?;
        Ok(InverseKinematics {
            calibration: id,
            joints: q,
            position_error_m: (reached.translation.vector - target.translation.vector).norm(),
            rotation_error_rad: (reached.rotation * target.rotation.inverse()).angle(),
        })
    }
}
