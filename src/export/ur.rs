//! UR `calibration.conf`: the `[mounting]` deltas Universal Robots controllers keep on
//! top of the nominal standard-DH table of `urcontrol.conf` (`[DH] a, d, alpha`, theta 0).
//!
//! # UR's convention
//! `T_base_flange(q) = prod_i RotZ(q_i + theta_i) TransZ(d_i) TransX(a_i) RotX(alpha_i)`
//! with `theta_i = delta_theta_i`, `d_i = d_nom_i + delta_d_i`, `a_i = a_nom_i + delta_a_i`,
//! `alpha_i = alpha_nom_i + delta_alpha_i` (the layout of a controller's
//! `calibration.conf`, read by community tools and by `ur_calibration`'s algorithm).
//!
//! # From armcal's rows to standard DH, exactly
//! armcal's rows are modified DH with Hayati's `beta` on parallel axes. Writing
//! `P_k` for armcal's joint frame k at `q = 0` (its z axis is joint k's axis), the chain
//! is `t_base_ee(q) = D_0 prod_k [RotZ(q_k) D_{k-1}^-1 D_k] E` for ANY frames `D_k`
//! whose z axis is joint k+1's axis (same direction), because a rotation about an axis
//! conjugated into any frame on that axis is the same motion. Choosing each `D_k` with
//! its x axis on the common normal of axes k and k+1 makes every `D_{k-1}^-1 D_k` a
//! standard DH transform, read off as `(theta, d, a, alpha)`:
//! - rows without tilt (`beta = 0`): `D_k = P_k RotX(alpha_{k+1}) TransX(a_{k+1})`,
//!   which is the textbook regrouping (DH `a_k, alpha_k` = MDH `a_{k+1}, alpha_{k+1}`);
//! - tilted rows: the x axis is `±(z_k x z_{k+1})` (sign towards armcal's x, so values
//!   stay near nominal) and the origin is the foot of the common normal on axis k+1.
//!   A tilt `beta` between parallel axes puts that foot about `a / beta` away, so `d`
//!   of the two rows becomes large and opposite, which is what UR's own factory
//!   calibrations show (hundreds of metres). This is still exact: the FK of the
//!   written table matches armcal's to rounding, which grows as `d` does, measured
//!   about `3e-16 m / beta` (3e-12 m at beta = 1e-4, 3e-10 m at 1e-6, so below 1e-9 m
//!   for tilts above about 3e-7 rad and below 1e-8 m down to [`MIN_TILT`]).
//! - tilts below [`MIN_TILT`] (3e-8 rad) would need `d` beyond 1e7 m; they are dropped
//!   and listed in the file, with an FK error below `|beta| x reach` (< 1e-7 m). The
//!   threshold balances the two errors; real calibrations' tilts are 1e-5 to 1e-2 rad
//!   (or exactly 0 where held at nominal).
//!
//! UR's DH base frame lies on joint 1's axis and its flange is DH frame 6, so armcal's
//! base and flange relate to UR's by `T_armcalbase_urbase = RotX(alpha_1) TransX(a_1)
//! RotY(beta_1)` and `T_urflange_armcalflange = RotZ(theta_f) TransZ(d_f)` (flange row):
//! identity when those are at their nominal 0, as solves keep them (base and flange
//! offsets are not identifiable from a wrist camera). Both, and `T_urflange_cam` (the
//! hand-eye relative to UR's flange), are written as comments; calibration.conf has no
//! place for them.
//!
//! About 650 lines of code; the rest of the file is its unit tests.

use super::{ExportError, checked, fmt_list, parse_list, safe_name};
use crate::calib::Calibration;
use crate::geometry::{Pose, pose_from_rows, pose_to_rows};
use crate::kinematics::{Mdh, MdhRow, RobotModel, fk_all};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;
use std::fmt::Write;

/// The calibrated kinematics a UR controller reports in the KinematicsInfo package of
/// its primary interface (standard DH, absolute values, m and rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicsInfo {
    /// Per-joint checksums of the calibration.
    pub checksum: [u32; 6],
    /// Joint zero offsets, rad.
    pub dh_theta: [f64; 6],
    /// Link lengths along the new x axis, m.
    pub dh_a: [f64; 6],
    /// Offsets along the previous z axis, m.
    pub dh_d: [f64; 6],
    /// Link twists about the new x axis, rad.
    pub dh_alpha: [f64; 6],
    /// Raw `calibration_status` as sent.
    pub calibration_status: u32,
}

/// Tilt between parallel axes (radians) below which `beta` is dropped (see the module
/// doc): an exact DH table would need `d` of about `a / beta`.
pub const MIN_TILT: f64 = 3e-8;

/// One standard DH row: `RotZ(theta + q) TransZ(d) TransX(a) RotX(alpha)` (m, rad).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DhRow {
    /// Joint zero offset, radians.
    pub theta: f64,
    /// Offset along the previous z, metres.
    pub d: f64,
    /// Length along the new x, metres.
    pub a: f64,
    /// Twist about the new x, radians.
    pub alpha: f64,
}

impl DhRow {
    /// `T_prev_next` at joint angle `q` (radians).
    pub fn transform(&self, q: f64) -> Pose {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, self.d),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.theta + q),
        ) * Isometry3::from_parts(
            Translation3::new(self.a, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha),
        )
    }
}

/// armcal's calibrated chain as standard DH:
/// `t_base_ee(q) = t_base_dhbase * dh_fk(rows, q) * t_dhflange_ee`.
#[derive(Debug, Clone, PartialEq)]
pub struct StandardDh {
    /// One row per joint.
    pub rows: Vec<DhRow>,
    /// armcal's base to the DH base frame (on joint 1's axis).
    pub t_base_dhbase: Pose,
    /// The DH flange frame to armcal's flange.
    pub t_dhflange_ee: Pose,
    /// Tilts dropped as below [`MIN_TILT`]: (1-based joint row, beta in radians).
    pub dropped_tilts: Vec<(usize, f64)>,
}

/// Whether a model name is a Universal Robots arm (`ur3e`, `ur5e`, `ur10e`, ...).
pub fn is_ur(robot: &str) -> bool {
    robot.to_ascii_lowercase().starts_with("ur")
}

/// Product of the DH rows at joint angles `q` (radians): `T_dhbase_dhflange`.
pub fn dh_fk(rows: &[DhRow], q: &[f64]) -> Result<Pose, ExportError> {
    if rows.len() != q.len() {
        return Err(ExportError::Kinematics(
            crate::kinematics::KinematicsError::JointCount {
                robot: "DH table".into(),
                expected: rows.len(),
                actual: q.len(),
            },
        ));
    }
    Ok(rows
        .iter()
        .zip(q)
        .fold(Pose::identity(), |t, (r, qi)| t * r.transform(*qi)))
}

fn rot_x(v: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), v),
    )
}

/// A DH transform's parameters; the second value is how far it is from one (the
/// out-of-form rotation entry plus the out-of-form translation, m).
fn dh_params(s: &Pose) -> (DhRow, f64) {
    let r = s.rotation.to_rotation_matrix();
    let m = r.matrix();
    let t = s.translation.vector;
    let theta = m[(1, 0)].atan2(m[(0, 0)]);
    let alpha = m[(2, 1)].atan2(m[(2, 2)]);
    let (st, ct) = theta.sin_cos();
    let row = DhRow {
        theta,
        d: t.z,
        a: t.x * ct + t.y * st,
        alpha,
    };
    (row, m[(2, 0)].abs() + (t.x * st - t.y * ct).abs())
}

/// The exact standard-DH form of an MDH table (see the module doc).
pub fn mdh_to_standard_dh(mdh: &Mdh) -> Result<StandardDh, ExportError> {
    let n = mdh.joints();
    let p = fk_all(mdh, &vec![0.0; n])?; // p[k-1] = P_k, p[n] = flange
    let beta = |row: usize| {
        if mdh.has_beta[row] {
            mdh.rows[row].beta
        } else {
            0.0
        }
    };
    let first = mdh.rows[0];
    let base = rot_x(first.alpha)
        * Isometry3::translation(first.a, 0.0, 0.0)
        * Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), beta(0)),
        );
    let mut frames = vec![base];
    let mut dropped = Vec::new();
    for k in 1..n {
        let row = mdh.rows[k];
        let pk = p[k - 1];
        let regrouped = pk * rot_x(row.alpha) * Isometry3::translation(row.a, 0.0, 0.0);
        let b = beta(k);
        if b == 0.0 {
            frames.push(regrouped);
            continue;
        }
        // Axis k as the previous DH frame holds it (not P_k): then D_{k-1}^-1 D_k is a DH
        // transform to rounding even where an earlier tilt was dropped, and no error is
        // levered by the far foot of the common normal.
        let prev = frames[k - 1];
        let next = p[k];
        let u = prev.rotation * Vector3::z();
        let v = next.rotation * Vector3::z();
        let w = u.cross(&v);
        let nw = w.norm();
        if nw < MIN_TILT {
            dropped.push((k + 1, b));
            frames.push(regrouped);
            continue;
        }
        let dp = next.translation.vector - prev.translation.vector;
        let t = dp.dot(&u.cross(&w)) / (nw * nw);
        let foot = next.translation.vector + t * v;
        let mut x = w / nw;
        if x.dot(&(pk.rotation * Vector3::x())) < 0.0 {
            x = -x;
        }
        let y = v.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, v]));
        frames.push(Isometry3::from_parts(
            Translation3::from(foot),
            UnitQuaternion::from_rotation_matrix(&rot),
        ));
    }
    let flange = mdh.rows[n];
    frames.push(p[n - 1] * rot_x(flange.alpha) * Isometry3::translation(flange.a, 0.0, 0.0));
    let t_dhflange_ee = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, flange.d),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), flange.theta),
    );
    let rows = frames
        .windows(2)
        .map(|f| dh_params(&(f[0].inverse() * f[1])).0)
        .collect();
    Ok(StandardDh {
        rows,
        t_base_dhbase: base,
        t_dhflange_ee,
        dropped_tilts: dropped,
    })
}

/// The nominal standard-DH table of a UR model (what `urcontrol.conf [DH]` holds),
/// regrouped from its nominal MDH rows: DH `theta_k, d_k` = MDH row k's, DH
/// `a_k, alpha_k` = MDH row k+1's (the flange row for the last joint).
pub fn nominal_dh(model: &RobotModel) -> Result<Vec<DhRow>, ExportError> {
    let rows = &model.nominal.rows;
    let n = model.nominal.joints();
    let unsupported = |reason: String| ExportError::Unsupported {
        robot: model.name.clone(),
        format: "ur",
        reason,
    };
    if rows[0].alpha != 0.0 || rows[0].a != 0.0 || rows[n].theta != 0.0 || rows[n].d != 0.0 {
        return Err(unsupported(
            "its nominal first row or flange row is not on the joint-1 / joint-6 axis, unlike UR's DH table".into(),
        ));
    }
    if rows.iter().any(|r| r.beta != 0.0) {
        return Err(unsupported("its nominal table has a non-zero beta".into()));
    }
    Ok((0..n)
        .map(|k| DhRow {
            theta: rows[k].theta,
            d: rows[k].d,
            a: rows[k + 1].a,
            alpha: rows[k + 1].alpha,
        })
        .collect())
}

/// Below this `|z_k x z_{k+1}|` two consecutive axes count as parallel when the next
/// row has no `beta` (its x axis cannot then be a common normal; see
/// [`standard_dh_to_mdh`]).
const PARALLEL_EPS: f64 = 1e-14;

/// armcal's modified-DH rows (with Hayati's `beta` where `nominal.has_beta` says) of a
/// UR standard-DH table, exactly: `fk(result, q) = dh_fk(rows, q)` for every `q`, in
/// UR's base frame (armcal's base, as UR models' nominal first row is on joint 1's axis)
/// and with armcal's flange at UR's DH flange frame.
///
/// UR's factory tables place the x axes of parallel joints (2-4) on the common normals
/// of slightly tilted axes, hundreds of metres away (large opposite `d`). Here each
/// armcal frame `P_k` keeps joint k's axis as its z axis, and where the next row has
/// `beta` its origin stays at the nominal `d` and its x axis points at where the next
/// axis crosses the plane normal to joint k's axis: the tilt goes into `beta` and every
/// value stays near nominal. Rows without `beta` take the common normal as the MDH
/// form requires. Signs follow the nominal table, so the result reads as offsets.
pub fn standard_dh_to_mdh(rows: &[DhRow], nominal: &Mdh) -> Result<Mdh, ExportError> {
    let n = nominal.joints();
    let bad = |reason: String| ExportError::Parse {
        format: UR,
        line: 0,
        reason,
    };
    if rows.len() != n {
        return Err(bad(format!(
            "the DH table has {} rows, the model {n} joints",
            rows.len()
        )));
    }
    // Joint axes as lines (point, direction) in the base frame at q = 0, then the flange z.
    let mut frame = Pose::identity();
    let mut lines = Vec::with_capacity(n + 1);
    for r in rows {
        lines.push((frame.translation.vector, frame.rotation * Vector3::z()));
        frame *= r.transform(0.0);
    }
    let flange = frame;
    lines.push((flange.translation.vector, flange.rotation * Vector3::z()));
    let mut prev = Pose::identity();
    let mut out = Vec::with_capacity(n + 1);
    for r in 0..=n {
        let (point, dir) = lines[r];
        let u = prev.rotation.inverse() * dir;
        let c = prev.inverse() * nalgebra::Point3::from(point);
        let alpha = (-u.y).atan2(u.z);
        let beta = if nominal.has_beta[r] {
            u.x.clamp(-1.0, 1.0).asin()
        } else {
            0.0
        };
        // The line meets P_{k-1}'s x axis (by the choice of P_{k-1} below): at x = a.
        let t = -(c.y * u.y + c.z * u.z) / (u.y * u.y + u.z * u.z);
        let a = c.x + t * u.x;
        let m = prev
            * rot_x(alpha)
            * Isometry3::translation(a, 0.0, 0.0)
            * Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), beta),
            );
        let (mx, my, mo) = (
            m.rotation * Vector3::x(),
            m.rotation * Vector3::y(),
            m.translation.vector,
        );
        let (x, origin) = if r == n {
            (flange.rotation * Vector3::x(), flange.translation.vector)
        } else {
            let nom = nominal.rows[r];
            let guess = m.rotation
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), nom.theta)
                * Vector3::x();
            let (p2, u2) = lines[r + 1];
            let w = dir.cross(&u2);
            let toward = |v: Vector3<f64>| {
                let v = v - v.dot(&dir) * dir;
                let x = if v.norm() < 1e-12 {
                    guess - guess.dot(&dir) * dir
                } else {
                    v
                };
                let x = x.normalize();
                if x.dot(&guess) < 0.0 { -x } else { x }
            };
            if nominal.has_beta[r + 1] || w.norm() < PARALLEL_EPS {
                let origin = mo + nom.d * dir;
                let along = u2.dot(&dir);
                if along.abs() < 1e-6 {
                    return Err(bad(format!(
                        "joint {} axis is nearly perpendicular to joint {}'s, unlike this model's parallel pair",
                        r + 2,
                        r + 1
                    )));
                }
                let cross_at = p2 + ((origin - p2).dot(&dir) / along) * u2;
                (toward(cross_at - origin), origin)
            } else {
                let s = (p2 - point).cross(&u2).dot(&w) / w.norm_squared();
                (toward(w), point + s * dir)
            }
        };
        let theta = x.dot(&my).atan2(x.dot(&mx));
        let d = (origin - mo).dot(&dir);
        let row = MdhRow {
            a,
            alpha,
            d,
            theta,
            beta,
        };
        prev =
            m * Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
            ) * Isometry3::translation(0.0, 0.0, d);
        out.push(row);
    }
    Ok(Mdh {
        rows: out,
        has_beta: nominal.has_beta.clone(),
    })
}

/// `model` with its nominal kinematics replaced by a UR controller's calibrated DH table
/// (limits and home kept), through [`standard_dh_to_mdh`].
pub fn model_with_dh(model: &RobotModel, rows: &[DhRow]) -> Result<RobotModel, ExportError> {
    if !is_ur(&model.name) {
        return Err(ExportError::NotUr {
            robot: model.name.clone(),
        });
    }
    nominal_dh(model)?;
    let mut out = model.clone();
    out.nominal = standard_dh_to_mdh(rows, &model.nominal)?;
    out.description = format!(
        "{} with the controller's calibrated kinematics",
        model.description
    );
    Ok(out)
}

/// The standard-DH table of a controller's KinematicsInfo, one row per joint.
pub fn dh_rows_of(info: &KinematicsInfo) -> Vec<DhRow> {
    (0..6)
        .map(|i| DhRow {
            theta: info.dh_theta[i],
            d: info.dh_d[i],
            a: info.dh_a[i],
            alpha: info.dh_alpha[i],
        })
        .collect()
}

/// A KinematicsInfo carrying a 6-row DH table (checksums 0), e.g. for the fake controller.
pub fn kinematics_info_of(
    rows: &[DhRow],
    calibration_status: u32,
) -> Result<KinematicsInfo, ExportError> {
    let rows: &[DhRow; 6] = rows.try_into().map_err(|_| ExportError::Parse {
        format: UR,
        line: 0,
        reason: format!(
            "KinematicsInfo holds 6 joints, the table has {}",
            rows.len()
        ),
    })?;
    Ok(KinematicsInfo {
        checksum: [0; 6],
        dh_theta: rows.map(|r| r.theta),
        dh_a: rows.map(|r| r.a),
        dh_d: rows.map(|r| r.d),
        dh_alpha: rows.map(|r| r.alpha),
        calibration_status,
    })
}

/// `v` wrapped into `(-pi, pi]`.
fn wrap(v: f64) -> f64 {
    let w = v.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

fn fmt_pose(p: &Pose) -> String {
    let rows = pose_to_rows(p);
    format!(
        "[{}]",
        fmt_list(&rows.iter().flatten().copied().collect::<Vec<_>>())
    )
}

/// `calibration.conf` for a UR calibration (see the module doc for what is written).
pub fn ur_calibration_conf(cal: &Calibration, model: &RobotModel) -> Result<String, ExportError> {
    if !is_ur(&model.name) {
        return Err(ExportError::NotUr {
            robot: model.name.clone(),
        });
    }
    let (mdh, t_ee_cam) = checked(cal, model)?;
    let nominal = nominal_dh(model)?;
    let dh = mdh_to_standard_dh(&mdh)?;
    let col = |f: fn(&DhRow) -> f64, rows: &[DhRow]| rows.iter().map(f).collect::<Vec<_>>();
    let delta = |f: fn(&DhRow) -> f64, angle: bool| {
        dh.rows
            .iter()
            .zip(&nominal)
            .map(|(e, n)| {
                let v = f(e) - f(n);
                if angle { wrap(v) } else { v }
            })
            .collect::<Vec<_>>()
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# UR calibration.conf-style kinematics of robot '{}', exported by armcal {} (method {}).",
        safe_name(&cal.robot),
        safe_name(&cal.armcal_version),
        safe_name(&cal.method)
    );
    s.push_str(
        "# For offline tools that read [mounting]. Not for copying onto a controller: joint_checksum,\n\
         # calibration_status and joint_raw_offset are not written.\n\
         # Standard DH (UR): T_base_flange(q) = prod_i RotZ(q_i + theta_i) TransZ(d_i) TransX(a_i) RotX(alpha_i),\n\
         # theta_i = delta_theta_i, d_i = d_nom_i + delta_d_i, a_i = a_nom_i + delta_a_i, alpha_i = alpha_nom_i + delta_alpha_i;\n\
         # metres and radians. Converted exactly from armcal's modified DH + Hayati beta: each joint axis is kept and\n\
         # the DH x axes are the common normals of consecutive axes, so a tilt between parallel axes shows as large\n\
         # opposite d values (as in UR's factory calibrations).\n",
    );
    let _ = writeln!(
        s,
        "# Nominal (urcontrol.conf [DH]): a = [{}], d = [{}], alpha = [{}]",
        fmt_list(&col(|r| r.a, &nominal)),
        fmt_list(&col(|r| r.d, &nominal)),
        fmt_list(&col(|r| r.alpha, &nominal))
    );
    let _ = writeln!(
        s,
        "# Effective: theta = [{}], a = [{}], d = [{}], alpha = [{}]",
        fmt_list(&col(|r| r.theta, &dh.rows)),
        fmt_list(&col(|r| r.a, &dh.rows)),
        fmt_list(&col(|r| r.d, &dh.rows)),
        fmt_list(&col(|r| r.alpha, &dh.rows))
    );
    if dh.dropped_tilts.is_empty() {
        s.push_str("# Dropped tilts: none (the table is exact to rounding).\n");
    } else {
        for (row, beta) in &dh.dropped_tilts {
            let _ = writeln!(
                s,
                "# Dropped tilt: joint{row}.beta = {beta:e} rad is below {MIN_TILT:e} rad (FK error below |beta| x reach)."
            );
        }
    }
    s.push_str(
        "# armcal frames relative to UR's (row-major 4x4, metres; identity when base and flange offsets are nominal):\n",
    );
    let _ = writeln!(s, "# T_armcalbase_urbase = {}", fmt_pose(&dh.t_base_dhbase));
    let _ = writeln!(
        s,
        "# T_urflange_armcalflange = {}",
        fmt_pose(&dh.t_dhflange_ee)
    );
    let _ = writeln!(
        s,
        "# T_urflange_cam = {}",
        fmt_pose(&(dh.t_dhflange_ee * t_ee_cam))
    );
    s.push_str("[mounting]\n");
    let _ = writeln!(
        s,
        "delta_theta = [ {}]",
        fmt_list(&delta(|r| r.theta, true))
    );
    let _ = writeln!(s, "delta_a = [ {}]", fmt_list(&delta(|r| r.a, false)));
    let _ = writeln!(s, "delta_d = [ {}]", fmt_list(&delta(|r| r.d, false)));
    let _ = writeln!(
        s,
        "delta_alpha = [ {}]",
        fmt_list(&delta(|r| r.alpha, true))
    );
    Ok(s)
}

/// A `calibration.conf` as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct UrCalibrationFile {
    /// `[mounting] delta_theta`, radians.
    pub delta_theta: Vec<f64>,
    /// `[mounting] delta_a`, metres.
    pub delta_a: Vec<f64>,
    /// `[mounting] delta_d`, metres.
    pub delta_d: Vec<f64>,
    /// `[mounting] delta_alpha`, radians.
    pub delta_alpha: Vec<f64>,
    /// armcal's comment `T_armcalbase_urbase` (identity if absent).
    pub t_armcalbase_urbase: Pose,
    /// armcal's comment `T_urflange_armcalflange` (identity if absent).
    pub t_urflange_armcalflange: Pose,
    /// armcal's comment `T_urflange_cam`, if present.
    pub t_urflange_cam: Option<Pose>,
}

impl UrCalibrationFile {
    /// The effective DH table: `nominal` plus the deltas.
    pub fn effective(&self, nominal: &[DhRow]) -> Result<Vec<DhRow>, ExportError> {
        let n = nominal.len();
        for (name, v) in [
            ("delta_theta", &self.delta_theta),
            ("delta_a", &self.delta_a),
            ("delta_d", &self.delta_d),
            ("delta_alpha", &self.delta_alpha),
        ] {
            if v.len() != n {
                return Err(ExportError::Parse {
                    format: UR,
                    line: 0,
                    reason: format!("{name} has {} values, the nominal table {n} rows", v.len()),
                });
            }
        }
        Ok((0..n)
            .map(|i| DhRow {
                theta: nominal[i].theta + self.delta_theta[i],
                d: nominal[i].d + self.delta_d[i],
                a: nominal[i].a + self.delta_a[i],
                alpha: nominal[i].alpha + self.delta_alpha[i],
            })
            .collect())
    }
}

const UR: &str = "UR calibration.conf";

fn parse_pose(s: &str, line: usize) -> Result<Pose, ExportError> {
    let v = parse_list(s, UR, line)?;
    let Ok(v): Result<[f64; 16], _> = v.try_into() else {
        return Err(ExportError::Parse {
            format: UR,
            line,
            reason: "a 4x4 matrix needs 16 values".into(),
        });
    };
    let mut m = [[0.0; 4]; 4];
    for (i, x) in v.iter().enumerate() {
        m[i / 4][i % 4] = *x;
    }
    Ok(pose_from_rows(&m)?)
}

/// Reads a `calibration.conf`: the four `[mounting]` delta lists (other keys ignored)
/// and armcal's frame comments.
pub fn parse_ur_calibration_conf(text: &str) -> Result<UrCalibrationFile, ExportError> {
    let mut section = String::new();
    let mut lists: [Option<Vec<f64>>; 4] = Default::default();
    let names = ["delta_theta", "delta_a", "delta_d", "delta_alpha"];
    let mut frames: [Option<Pose>; 3] = [None, None, None];
    let frame_names = [
        "T_armcalbase_urbase",
        "T_urflange_armcalflange",
        "T_urflange_cam",
    ];
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let trimmed = raw.trim();
        if let Some(comment) = trimmed.strip_prefix('#') {
            if let Some((k, v)) = comment.split_once('=')
                && let Some(i) = frame_names.iter().position(|f| *f == k.trim())
            {
                frames[i] = Some(parse_pose(v, line)?);
            }
            continue;
        }
        let content = trimmed.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        if let Some(name) = content.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
            section = name.trim().to_string();
            continue;
        }
        let Some((k, v)) = content.split_once('=') else {
            return Err(ExportError::Parse {
                format: UR,
                line,
                reason: format!("expected 'key = value', got '{content}'"),
            });
        };
        if section == "mounting"
            && let Some(i) = names.iter().position(|m| *m == k.trim())
        {
            lists[i] = Some(parse_list(v, UR, line)?);
        }
    }
    let [theta, a, d, alpha] = lists;
    let need = |v: Option<Vec<f64>>, name: &str| {
        v.ok_or_else(|| ExportError::Parse {
            format: UR,
            line: 0,
            reason: format!("missing [mounting] {name}"),
        })
    };
    Ok(UrCalibrationFile {
        delta_theta: need(theta, "delta_theta")?,
        delta_a: need(a, "delta_a")?,
        delta_d: need(d, "delta_d")?,
        delta_alpha: need(alpha, "delta_alpha")?,
        t_armcalbase_urbase: frames[0].unwrap_or_else(Pose::identity),
        t_urflange_armcalflange: frames[1].unwrap_or_else(Pose::identity),
        t_urflange_cam: frames[2],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::testing::{perturbed, pose_error, random_joints};
    use crate::kinematics::{ParamKind, fk};

    /// armcal's FK against the UR FK of the file read back, over seeded joint vectors.
    fn read_back_error(model: &RobotModel, cal: &Calibration) -> f64 {
        let text = ur_calibration_conf(cal, model).unwrap();
        let file = parse_ur_calibration_conf(&text).unwrap();
        let eff = file.effective(&nominal_dh(model).unwrap()).unwrap();
        let mdh = cal.mdh_for(&model.nominal).unwrap();
        let t_ee_cam = pose_from_rows(&cal.hand_eye).unwrap();
        let mut worst: f64 = 0.0;
        for q in random_joints(model, 50, 77) {
            let ur_flange = file.t_armcalbase_urbase * dh_fk(&eff, &q).unwrap();
            let got = ur_flange * file.t_urflange_armcalflange;
            let want = fk(&mdh, &q).unwrap();
            let cam = ur_flange * file.t_urflange_cam.unwrap();
            worst = worst
                .max(pose_error(&want, &got))
                .max(pose_error(&(want * t_ee_cam), &cam));
        }
        worst
    }

    #[test]
    fn nominal_table_is_urs_published_one_and_has_zero_deltas() {
        let model = RobotModel::load("ur5e").unwrap();
        let dh = nominal_dh(&model).unwrap();
        let a: Vec<f64> = dh.iter().map(|r| r.a).collect();
        let d: Vec<f64> = dh.iter().map(|r| r.d).collect();
        assert_eq!(a, [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]);
        assert_eq!(d, [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]);
        let mut cal = perturbed("ur5e", 1, 0.0).1;
        cal.mdh = model.nominal.rows.clone();
        let file = parse_ur_calibration_conf(&ur_calibration_conf(&cal, &model).unwrap()).unwrap();
        for v in [
            file.delta_theta,
            file.delta_a,
            file.delta_d,
            file.delta_alpha,
        ]
        .iter()
        .flatten()
        {
            assert!(v.abs() < 1e-15, "{v}");
        }
        assert_eq!(file.t_armcalbase_urbase, Pose::identity());
    }

    #[test]
    fn tilted_calibrations_convert_exactly() {
        let mut worst: f64 = 0.0;
        let mut largest_d: f64 = 0.0;
        for (robot, seed, scale) in [
            ("ur5e", 1, 1e-3),
            ("ur5e", 2, 5e-3),
            ("ur10e", 3, 2e-3),
            ("ur10e", 4, 1e-4),
        ] {
            let (model, cal) = perturbed(robot, seed, scale);
            let e = read_back_error(&model, &cal);
            let dh = mdh_to_standard_dh(&cal.mdh_for(&model.nominal).unwrap()).unwrap();
            largest_d = dh.rows.iter().fold(largest_d, |m, r| m.max(r.d.abs()));
            assert!(dh.dropped_tilts.is_empty());
            worst = worst.max(e);
        }
        eprintln!("UR read-back: max FK error {worst:e} (largest |d| {largest_d:.1} m)");
        assert!(largest_d > 10.0, "tilts should produce far common normals");
        assert!(worst < 1e-9, "UR read-back FK error {worst:e}");
    }

    #[test]
    fn tiny_tilts_are_dropped_with_a_bounded_error() {
        let (model, mut cal) = perturbed("ur5e", 9, 1e-3);
        // Axes 2 and 3 parallel up to a 1e-9 rad tilt about y (alpha is DH-native).
        cal.mdh[2].alpha = 0.0;
        cal.mdh[2].beta = 1e-9;
        let text = ur_calibration_conf(&cal, &model).unwrap();
        assert!(
            text.contains("# Dropped tilt: joint3.beta = 1e-9 rad"),
            "{text}"
        );
        let e = read_back_error(&model, &cal);
        eprintln!("UR read-back with a dropped 1e-9 rad tilt: {e:e}");
        assert!(e < 1e-9 * 3.0, "{e:e}");
        // Just above the threshold the table is exact, with d of a few hundred km.
        cal.mdh[2].beta = 1e-6;
        let e = read_back_error(&model, &cal);
        let dh = mdh_to_standard_dh(&cal.mdh_for(&model.nominal).unwrap()).unwrap();
        let d = dh.rows.iter().fold(0.0f64, |m, r| m.max(r.d.abs()));
        eprintln!("UR read-back with a 1e-6 rad tilt: {e:e} (largest |d| {d:.0} m)");
        assert!(dh.dropped_tilts.is_empty() && e < 1e-9, "{e:e}");
    }

    /// Largest FK difference between armcal's rows and the DH table over seeded joints.
    fn dh_vs_mdh(model: &RobotModel, rows: &[DhRow], mdh: &Mdh) -> f64 {
        random_joints(model, 200, 5)
            .iter()
            .map(|q| pose_error(&dh_fk(rows, q).unwrap(), &fk(mdh, q).unwrap()))
            .fold(0.0, f64::max)
    }

    #[test]
    fn standard_dh_converts_to_mdh_exactly_and_near_nominal() {
        use rand::{Rng, SeedableRng};
        for robot in ["ur5e", "ur10e"] {
            let model = RobotModel::load(robot).unwrap();
            let nominal = nominal_dh(&model).unwrap();
            // The nominal table gives the nominal rows back.
            let back = standard_dh_to_mdh(&nominal, &model.nominal).unwrap();
            for (got, want) in back.rows.iter().zip(&model.nominal.rows) {
                for k in [
                    ParamKind::Alpha,
                    ParamKind::A,
                    ParamKind::Beta,
                    ParamKind::Theta,
                    ParamKind::D,
                ] {
                    assert!(
                        (got.get(k) - want.get(k)).abs() < 1e-15,
                        "{robot} {got:?} {want:?}"
                    );
                }
            }
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            for scale in [1e-5, 1e-3, 1e-2] {
                // Deltas added to the nominal standard-DH table, as calibration.conf has them.
                let rows: Vec<DhRow> = nominal
                    .iter()
                    .map(|r| DhRow {
                        theta: r.theta + rng.random_range(-scale..scale),
                        d: r.d + rng.random_range(-scale..scale),
                        a: r.a + rng.random_range(-scale..scale),
                        alpha: r.alpha + rng.random_range(-scale..scale),
                    })
                    .collect();
                let mdh = standard_dh_to_mdh(&rows, &model.nominal).unwrap();
                let e = dh_vs_mdh(&model, &rows, &mdh);
                assert!(e < 1e-12, "{robot} scale {scale}: FK differs by {e:e}");
                let worst = mdh
                    .rows
                    .iter()
                    .zip(&model.nominal.rows)
                    .fold(0.0f64, |m, (a, b)| {
                        m.max((a.a - b.a).abs()).max((a.d - b.d).abs())
                    });
                assert!(
                    worst < 0.1,
                    "{robot} scale {scale}: lengths {worst} m from nominal"
                );
            }
        }
    }

    #[test]
    fn factory_style_tables_with_far_common_normals_convert_exactly() {
        // A tilted calibration written as UR does (d of tens to hundreds of metres) comes
        // back as rows near nominal with the tilt in beta.
        for (robot, seed, scale) in [("ur5e", 1, 1e-3), ("ur10e", 3, 2e-3), ("ur5e", 4, 1e-4)] {
            let (model, cal) = perturbed(robot, seed, scale);
            let truth = cal.mdh_for(&model.nominal).unwrap();
            let dh = mdh_to_standard_dh(&truth).unwrap();
            let largest_d = dh.rows.iter().fold(0.0f64, |m, r| m.max(r.d.abs()));
            assert!(
                largest_d > 1.0,
                "{robot}: expected far common normals, got {largest_d}"
            );
            let mdh = standard_dh_to_mdh(&dh.rows, &model.nominal).unwrap();
            let e = dh_vs_mdh(&model, &dh.rows, &mdh);
            let d_back = mdh.rows.iter().fold(0.0f64, |m, r| m.max(r.d.abs()));
            eprintln!(
                "{robot}: DH |d| up to {largest_d:.1} m -> MDH |d| up to {d_back:.3} m, FK {e:e}"
            );
            assert!(
                e < 1e-12 * largest_d.max(1.0),
                "{robot}: FK differs by {e:e}"
            );
            assert!(d_back < 1.0, "{robot}: MDH d {d_back}");
        }
    }

    #[test]
    fn non_ur_models_and_bad_files_are_refused() {
        let (model, cal) = perturbed("panda", 1, 1e-3);
        let e = ur_calibration_conf(&cal, &model).unwrap_err();
        assert!(matches!(e, ExportError::NotUr { .. }), "{e}");
        assert!(e.to_string().contains("Universal Robots"));
        let e = parse_ur_calibration_conf("[mounting]\ndelta_a = [1, 2]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing [mounting] delta_theta"), "{e}");
        let f = parse_ur_calibration_conf(
            "[mounting]\ndelta_theta = [0, 0]\ndelta_a = [0, 0]\ndelta_d = [0, 0]\ndelta_alpha = [0, 0] # c\ncalibration_status = 2 # 2 == Linearised\n",
        )
        .unwrap();
        let model = RobotModel::load("ur5e").unwrap();
        assert!(f.effective(&nominal_dh(&model).unwrap()).is_err());
    }
}
