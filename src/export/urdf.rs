//! URDF of the calibrated arm: one revolute joint per MDH row, a fixed flange joint and
//! the camera (`camera_link`, REP 103 body frame, and `camera_optical_frame`, the
//! OpenCV optical frame the calibration's `T_ee_cam` ends in).
//!
//! # From an MDH row to a URDF joint
//! A URDF joint places its child at `T_parent_child = Origin(xyz, rpy) * Rot(axis, q)`
//! with `Origin = Trans(xyz) * Rz(yaw) Ry(pitch) Rx(roll)` (fixed-axis roll-pitch-yaw).
//! An MDH row is `RotX(alpha) TransX(a) RotY(beta) RotZ(theta + q) TransZ(d)`; since
//! `RotZ(q)` and `TransZ(d)` commute,
//! `row(q) = [RotX(alpha) TransX(a) RotY(beta) RotZ(theta) TransZ(d)] * RotZ(q)`.
//! So each joint gets `axis = 0 0 1`, `origin` = the bracket (`theta`, `beta` and `d`
//! included) and child link `link<i>` is exactly armcal's joint frame `i`: the URDF
//! joint angle is armcal's (and the robot's) joint angle, with no offset. The flange
//! row (no joint) becomes the fixed joint `flange_joint`; `T_ee_cam` becomes
//! `flange -> camera_link -> camera_optical_frame` with the usual ROS optical rotation
//! `rpy = (-pi/2, 0, -pi/2)` in the last joint.
//!
//! rpy are extracted with `atan2` on both sides of the pitch (accurate up to the
//! gimbal lock at pitch = +-pi/2, handled there with yaw = 0), and every number is
//! written round-trip exact ([`super::fmt_f64`]); the read-back FK matches armcal's
//! FK to rounding (about 1e-15 m).

use super::{ExportError, checked, fmt_f64, parse_f64, safe_name};
use crate::calib::Calibration;
use crate::geometry::{Pose, rot_zyx};
use crate::kinematics::{MdhRow, RobotModel};
use nalgebra::{Isometry3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use std::fmt::Write;

/// `rpy` of the fixed joint `camera_link -> camera_optical_frame` (ROS convention:
/// optical z forward = body x, optical x right = body -y).
pub const OPTICAL_RPY: [f64; 3] = [
    -std::f64::consts::FRAC_PI_2,
    0.0,
    -std::f64::consts::FRAC_PI_2,
];

/// The fixed part of an MDH row, `RotX(alpha) TransX(a) RotY(beta) RotZ(theta)
/// TransZ(d)` (`beta` only where the model has it), as `T_prev_frame` at `q = 0`.
pub fn row_origin(row: &MdhRow, has_beta: bool) -> Pose {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha);
    let ry =
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), if has_beta { row.beta } else { 0.0 });
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), row.theta);
    Isometry3::from_parts(Translation3::identity(), rx)
        * Isometry3::translation(row.a, 0.0, 0.0)
        * Isometry3::from_parts(Translation3::identity(), ry * rz)
        * Isometry3::translation(0.0, 0.0, row.d)
}

/// URDF `rpy = (roll, pitch, yaw)` of a rotation, `R = Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rpy_from_rotation(r: &Rotation3<f64>) -> [f64; 3] {
    let m = r.matrix();
    let c = m[(0, 0)].hypot(m[(1, 0)]);
    let pitch = (-m[(2, 0)]).atan2(c);
    if c > 1e-12 {
        [
            m[(2, 1)].atan2(m[(2, 2)]),
            pitch,
            m[(1, 0)].atan2(m[(0, 0)]),
        ]
    } else {
        // Gimbal lock: only roll -/+ yaw is defined; put it all in roll.
        [(-m[(2, 0)] * m[(0, 1)]).atan2(m[(1, 1)]), pitch, 0.0]
    }
}

/// `Trans(xyz) * Rz(yaw) Ry(pitch) Rx(roll)`, a URDF `<origin>`.
pub fn origin_pose(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_rotation_matrix(&rot_zyx(rpy[0], rpy[1], rpy[2])),
    )
}

fn origin_attrs(p: &Pose) -> String {
    let t = p.translation.vector;
    let rpy = rpy_from_rotation(&p.rotation.to_rotation_matrix());
    format!(
        "<origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>",
        fmt_f64(t.x),
        fmt_f64(t.y),
        fmt_f64(t.z),
        fmt_f64(rpy[0]),
        fmt_f64(rpy[1]),
        fmt_f64(rpy[2])
    )
}

/// Link names: `base_link`, `link1`..`linkN`, then `flange`.
fn link_name(i: usize, joints: usize) -> String {
    match i {
        0 => "base_link".into(),
        i if i > joints => "flange".into(),
        i => format!("link{i}"),
    }
}

/// The URDF of `cal` (robot `model`): revolute `joint1..N` (axis z, limits from the
/// model; effort is unknown to armcal and written as 0), `flange_joint`,
/// `camera_joint` and `camera_optical_joint` (fixed). Kinematics only: links have no
/// inertia or geometry; merge the joints into a xacro description by name.
pub fn urdf(cal: &Calibration, model: &RobotModel) -> Result<String, ExportError> {
    let (mdh, t_ee_cam) = checked(cal, model)?;
    let n = mdh.joints();
    let mut s = String::from("<?xml version=\"1.0\"?>\n");
    let _ = writeln!(
        s,
        "<!-- Calibrated kinematics of robot '{}' exported by armcal {} (method {}).\n     \
         Joint i's origin is armcal's MDH row i at q = 0 (RotX(alpha) TransX(a) RotY(beta) RotZ(theta) TransZ(d));\n     \
         its angle is the robot's joint angle. camera_optical_frame is the calibrated camera (OpenCV optical frame:\n     \
         x right, y down, z forward); metres and radians. -->",
        safe_name(&cal.robot),
        safe_name(&cal.armcal_version),
        safe_name(&cal.method),
    );
    let _ = writeln!(s, "<robot name=\"{}_calibrated\">", safe_name(&cal.robot));
    for i in 0..=n + 1 {
        let _ = writeln!(s, "  <link name=\"{}\"/>", link_name(i, n));
    }
    for name in ["camera_link", "camera_optical_frame"] {
        let _ = writeln!(s, "  <link name=\"{name}\"/>");
    }
    for (i, row) in mdh.rows.iter().enumerate().take(n) {
        let l = model.limits[i];
        let _ = writeln!(
            s,
            "  <joint name=\"joint{}\" type=\"revolute\">\n    <parent link=\"{}\"/>\n    <child link=\"{}\"/>\n    {}\n    <axis xyz=\"0 0 1\"/>\n    <limit lower=\"{}\" upper=\"{}\" effort=\"0\" velocity=\"{}\"/>\n  </joint>",
            i + 1,
            link_name(i, n),
            link_name(i + 1, n),
            origin_attrs(&row_origin(row, mdh.has_beta[i])),
            fmt_f64(l.lower),
            fmt_f64(l.upper),
            fmt_f64(l.max_velocity),
        );
    }
    let fixed = |s: &mut String, name: &str, parent: &str, child: &str, origin: String| {
        let _ = writeln!(
            s,
            "  <joint name=\"{name}\" type=\"fixed\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{child}\"/>\n    {origin}\n  </joint>"
        );
    };
    fixed(
        &mut s,
        "flange_joint",
        &link_name(n, n),
        "flange",
        origin_attrs(&row_origin(&mdh.rows[n], mdh.has_beta[n])),
    );
    let t_link_optical = origin_pose([0.0; 3], OPTICAL_RPY);
    fixed(
        &mut s,
        "camera_joint",
        "flange",
        "camera_link",
        origin_attrs(&(t_ee_cam * t_link_optical.inverse())),
    );
    fixed(
        &mut s,
        "camera_optical_joint",
        "camera_link",
        "camera_optical_frame",
        format!(
            "<origin xyz=\"0 0 0\" rpy=\"{} {} {}\"/>",
            fmt_f64(OPTICAL_RPY[0]),
            fmt_f64(OPTICAL_RPY[1]),
            fmt_f64(OPTICAL_RPY[2])
        ),
    );
    s.push_str("</robot>\n");
    Ok(s)
}

/// A URDF joint as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfJoint {
    /// Name.
    pub name: String,
    /// `revolute`, `continuous`, `fixed`, ...
    pub kind: String,
    /// Parent link.
    pub parent: String,
    /// Child link.
    pub child: String,
    /// `<origin xyz>`, metres (zero if absent).
    pub xyz: [f64; 3],
    /// `<origin rpy>`, radians (zero if absent).
    pub rpy: [f64; 3],
    /// `<axis xyz>` (URDF's default `1 0 0` if absent).
    pub axis: [f64; 3],
}

impl UrdfJoint {
    /// Whether the joint takes a joint angle.
    pub fn is_movable(&self) -> bool {
        matches!(self.kind.as_str(), "revolute" | "continuous")
    }
}

const URDF: &str = "URDF";

fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!("{name}=\"");
    let mut from = 0;
    while let Some(p) = tag[from..].find(&key) {
        let at = from + p;
        let preceded_by_space = tag[..at].ends_with(|c: char| c.is_whitespace());
        let rest = &tag[at + key.len()..];
        if preceded_by_space {
            return rest.find('"').map(|e| &rest[..e]);
        }
        from = at + key.len();
    }
    None
}

fn triple(s: Option<&str>, default: [f64; 3], line: usize) -> Result<[f64; 3], ExportError> {
    let Some(s) = s else {
        return Ok(default);
    };
    let v: Vec<f64> = s
        .split_whitespace()
        .map(|t| parse_f64(t, URDF, line))
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| ExportError::Parse {
        format: URDF,
        line,
        reason: format!("'{s}' is not three numbers"),
    })
}

/// The first `<tag .../>` or `<tag ...>` inside `block`: its offset and text.
fn element_at<'a>(block: &'a str, tag: &str) -> Option<(usize, &'a str)> {
    let open = format!("<{tag}");
    let mut from = 0;
    while let Some(p) = block[from..].find(&open) {
        let at = from + p;
        let next = block[at + open.len()..].chars().next();
        if next.is_some_and(|c| c.is_whitespace() || c == '/' || c == '>') {
            let end = block[at..].find('>')?;
            return Some((at, &block[at..at + end + 1]));
        }
        from = at + open.len();
    }
    None
}

fn element<'a>(block: &'a str, tag: &str) -> Option<&'a str> {
    element_at(block, tag).map(|(_, e)| e)
}

/// Reads the `<joint>` elements of a URDF (a subset reader: no xacro macros, no
/// comments containing `<joint`). Joints come in document order.
pub fn parse_urdf_joints(text: &str) -> Result<Vec<UrdfJoint>, ExportError> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some((offset, head)) = element_at(&text[from..], "joint") {
        let (start, head_len) = (from + offset, head.len());
        let line = text[..start].lines().count() + 1;
        let body_end = if head.ends_with("/>") {
            start + head_len
        } else {
            text[start..]
                .find("</joint>")
                .map(|e| start + e)
                .ok_or_else(|| ExportError::Parse {
                    format: URDF,
                    line,
                    reason: "<joint> without </joint>".into(),
                })?
        };
        let block = &text[start..body_end];
        let need = |what: Option<&str>, which: &str| {
            what.map(str::to_string).ok_or_else(|| ExportError::Parse {
                format: URDF,
                line,
                reason: format!("joint without {which}"),
            })
        };
        let origin = element(&block[head_len..], "origin");
        out.push(UrdfJoint {
            name: need(attr(head, "name"), "a name")?,
            kind: need(attr(head, "type"), "a type")?,
            parent: need(
                element(block, "parent").and_then(|e| attr(e, "link")),
                "<parent link>",
            )?,
            child: need(
                element(block, "child").and_then(|e| attr(e, "link")),
                "<child link>",
            )?,
            xyz: triple(origin.and_then(|o| attr(o, "xyz")), [0.0; 3], line)?,
            rpy: triple(origin.and_then(|o| attr(o, "rpy")), [0.0; 3], line)?,
            axis: triple(
                element(block, "axis").and_then(|a| attr(a, "xyz")),
                [1.0, 0.0, 0.0],
                line,
            )?,
        });
        from = body_end.max(start + head_len);
    }
    if out.is_empty() {
        return Err(ExportError::Parse {
            format: URDF,
            line: 0,
            reason: "no <joint> elements".into(),
        });
    }
    Ok(out)
}

/// Pose of link `tip` in the root link of `joints` (`T_root_tip`), with `q[k]` the angle
/// (radians) of the k-th movable joint in document order.
pub fn chain_pose(joints: &[UrdfJoint], tip: &str, q: &[f64]) -> Result<Pose, ExportError> {
    let movable: Vec<&str> = joints
        .iter()
        .filter(|j| j.is_movable())
        .map(|j| j.name.as_str())
        .collect();
    if movable.len() != q.len() {
        return Err(ExportError::Parse {
            format: URDF,
            line: 0,
            reason: format!("{} movable joints, {} joint values", movable.len(), q.len()),
        });
    }
    let mut pose = Pose::identity();
    let mut link = tip.to_string();
    for _ in 0..=joints.len() {
        let Some(j) = joints.iter().find(|j| j.child == link) else {
            return Ok(pose);
        };
        let mut t = origin_pose(j.xyz, j.rpy);
        if let Some(k) = movable.iter().position(|m| *m == j.name) {
            let axis =
                Unit::try_new(Vector3::from(j.axis), 1e-12).ok_or_else(|| ExportError::Parse {
                    format: URDF,
                    line: 0,
                    reason: format!("joint {} has a zero axis", j.name),
                })?;
            t *= Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&axis, q[k]),
            );
        }
        pose = t * pose;
        link = j.parent.clone();
    }
    Err(ExportError::Parse {
        format: URDF,
        line: 0,
        reason: format!("the joints above '{tip}' form a loop"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::testing::{perturbed, pose_error, random_joints};
    use crate::geometry::pose_from_rows;
    use crate::kinematics::fk;

    #[test]
    fn rpy_round_trips_including_gimbal_lock() {
        for (r, p, y) in [
            (0.3, -0.2, 1.1),
            (3.0, 1.4, -2.9),
            (0.2, std::f64::consts::FRAC_PI_2, 0.0),
            (-0.7, -std::f64::consts::FRAC_PI_2, 0.4),
        ] {
            let rot = rot_zyx(r, p, y);
            let rpy = rpy_from_rotation(&rot);
            let back = rot_zyx(rpy[0], rpy[1], rpy[2]);
            let err = (back.matrix() - rot.matrix()).abs().max();
            assert!(err < 1e-15, "{r} {p} {y}: {err}");
        }
    }

    #[test]
    fn urdf_chain_reproduces_armcal_fk_and_camera() {
        let mut worst: f64 = 0.0;
        for (robot, seed) in [("panda", 1), ("ur5e", 2), ("ur10e", 3)] {
            let (model, cal) = perturbed(robot, seed, 2e-3);
            let mdh = cal.mdh_for(&model.nominal).unwrap();
            let t_ee_cam = pose_from_rows(&cal.hand_eye).unwrap();
            let text = urdf(&cal, &model).unwrap();
            let joints = parse_urdf_joints(&text).unwrap();
            assert_eq!(joints.len(), model.joints() + 3);
            assert!(
                joints
                    .iter()
                    .filter(|j| j.is_movable())
                    .all(|j| j.axis == [0.0, 0.0, 1.0])
            );
            for q in random_joints(&model, 20, seed + 10) {
                let want = fk(&mdh, &q).unwrap();
                let got = chain_pose(&joints, "flange", &q).unwrap();
                let cam = chain_pose(&joints, "camera_optical_frame", &q).unwrap();
                let e = pose_error(&want, &got).max(pose_error(&(want * t_ee_cam), &cam));
                worst = worst.max(e);
            }
        }
        assert!(worst < 1e-9, "URDF read-back FK error {worst:e}");
        eprintln!("URDF read-back: max FK error {worst:e} (m / rotation entries)");
    }

    #[test]
    fn parser_reports_bad_urdf() {
        assert!(parse_urdf_joints("<robot/>").is_err());
        let e = parse_urdf_joints(
            "<robot><joint name=\"j\" type=\"fixed\"><parent link=\"a\"/></joint></robot>",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("<child link>"), "{e}");
        let e = parse_urdf_joints("<joint name=\"j\" type=\"fixed\"><parent link=\"a\"/><child link=\"b\"/><origin xyz=\"1 2\"/></joint>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("three numbers"), "{e}");
    }
}
