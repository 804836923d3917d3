//! Robot models as data: MDH tables, joint limits and (optionally) link masses and
//! centres of mass, read from `config/robots/*.toml`.
//!
//! About 650 lines of code; the rest of the file is its unit tests.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors from robot models and kinematics.
#[derive(Debug, thiserror::Error)]
pub enum KinematicsError {
    /// A robot name with no built-in model.
    #[error("unknown robot '{name}': built-in models are {known}; or pass a model file path")]
    UnknownRobot {
        /// The name asked for.
        name: String,
        /// Comma-separated built-in names.
        known: String,
    },
    /// A model file that cannot be read or parsed.
    #[error("robot model {path}: {reason}")]
    BadModel {
        /// File or model name.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A joint vector of the wrong length.
    #[error("robot '{robot}' has {expected} joints, got {actual} joint values")]
    JointCount {
        /// Model name.
        robot: String,
        /// Joints in the model.
        expected: usize,
        /// Values supplied.
        actual: usize,
    },
    /// A non-finite joint value.
    #[error("joint {joint} is not a finite number ({value})")]
    NonFinite {
        /// 1-based joint number.
        joint: usize,
        /// The value.
        value: f64,
    },
    /// Link inertials that do not match the chain (one per joint row).
    #[error("{actual} link inertials for a chain of {expected} joints: give one per joint")]
    InertialCount {
        /// Joints of the chain.
        expected: usize,
        /// Inertials supplied.
        actual: usize,
    },
}

/// One MDH row: `RotX(alpha) TransX(a) RotY(beta) RotZ(theta + q) TransZ(d)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MdhRow {
    /// Link length along the previous x axis, metres.
    pub a: f64,
    /// Twist about the previous x axis, radians.
    pub alpha: f64,
    /// Offset along the joint axis z, metres.
    pub d: f64,
    /// Joint zero offset added to the joint angle, radians.
    pub theta: f64,
    /// Hayati's rotation about y (parallel-axis rows only), radians.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub beta: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// A parameter of an MDH row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamKind {
    /// Twist.
    Alpha,
    /// Length.
    A,
    /// Hayati tilt.
    Beta,
    /// Zero offset.
    Theta,
    /// Axial offset.
    D,
}

impl ParamKind {
    /// Short name as used in parameter names (`joint3.alpha`).
    pub fn name(self) -> &'static str {
        match self {
            ParamKind::Alpha => "alpha",
            ParamKind::A => "a",
            ParamKind::Beta => "beta",
            ParamKind::Theta => "theta",
            ParamKind::D => "d",
        }
    }
    /// Whether the parameter is an angle (radians) rather than a length (metres).
    pub fn is_angle(self) -> bool {
        matches!(self, ParamKind::Alpha | ParamKind::Beta | ParamKind::Theta)
    }
}

impl MdhRow {
    /// The value of one parameter.
    pub fn get(&self, k: ParamKind) -> f64 {
        match k {
            ParamKind::Alpha => self.alpha,
            ParamKind::A => self.a,
            ParamKind::Beta => self.beta,
            ParamKind::Theta => self.theta,
            ParamKind::D => self.d,
        }
    }
    /// Mutable access to one parameter.
    pub fn get_mut(&mut self, k: ParamKind) -> &mut f64 {
        match k {
            ParamKind::Alpha => &mut self.alpha,
            ParamKind::A => &mut self.a,
            ParamKind::Beta => &mut self.beta,
            ParamKind::Theta => &mut self.theta,
            ParamKind::D => &mut self.d,
        }
    }
}

/// An MDH table: one row per joint, then the flange row (no joint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mdh {
    /// Joint rows then the flange row.
    pub rows: Vec<MdhRow>,
    /// Per row: whether Hayati's `beta` is a parameter of that row.
    pub has_beta: Vec<bool>,
}

impl Mdh {
    /// Number of joints (rows minus the flange).
    pub fn joints(&self) -> usize {
        self.rows.len().saturating_sub(1)
    }

    /// Name of a row: `joint1`..`jointN`, then `flange`.
    pub fn row_name(&self, row: usize) -> String {
        if row + 1 == self.rows.len() {
            "flange".to_string()
        } else {
            format!("joint{}", row + 1)
        }
    }

    /// Every kinematic parameter `(row, kind)` in the canonical order
    /// (per row: alpha, a, beta where enabled, theta, d).
    pub fn parameters(&self) -> Vec<(usize, ParamKind)> {
        let mut out = Vec::new();
        for row in 0..self.rows.len() {
            out.push((row, ParamKind::Alpha));
            out.push((row, ParamKind::A));
            if self.has_beta[row] {
                out.push((row, ParamKind::Beta));
            }
            out.push((row, ParamKind::Theta));
            out.push((row, ParamKind::D));
        }
        out
    }

    /// Parameter name such as `joint3.alpha` or `flange.d`.
    pub fn param_name(&self, row: usize, kind: ParamKind) -> String {
        format!("{}.{}", self.row_name(row), kind.name())
    }
}

/// A nominal MDH table that replaces a model file's published one: the solver's
/// starting point and the reference that offsets are reported against (for example a
/// UR controller's factory-calibrated kinematics). Stored with sessions, datasets and
/// calibrations so a solve always starts from what the capture was planned with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NominalTable {
    /// Where the values come from, for people: e.g. `controller 10.0.0.5:30001
    /// (KinematicsInfo)` or `calibration.conf /etc/armcal/calibration.conf`.
    pub source: String,
    /// Absolute rows, joints then the flange, in `truth.json`'s layout (metres, radians).
    pub mdh: Vec<MdhRow>,
}

/// Position, velocity and acceleration limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointLimit {
    /// Lower position limit, radians.
    pub lower: f64,
    /// Upper position limit, radians.
    pub upper: f64,
    /// Speed limit, rad/s.
    pub max_velocity: f64,
    /// Acceleration limit, rad/s².
    pub max_acceleration: f64,
}

/// Mass properties of one link (the body that joint `i` moves, up to joint `i + 1`):
/// what static joint torques under gravity need ([`crate::kinematics::gravity`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkInertial {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the link's own MDH frame (frame `i`, on joint `i`'s axis), m.
    pub com_m: [f64; 3],
}

/// A robot model: nominal MDH table, joint limits, a home configuration and, where the
/// model file gives them, the links' masses and centres of mass.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// Short name (`panda`, `ur5e`).
    pub name: String,
    /// Human description.
    pub description: String,
    /// Nominal kinematics.
    pub nominal: Mdh,
    /// One per joint.
    pub limits: Vec<JointLimit>,
    /// A comfortable configuration: first IK seed, simulator home.
    pub home: Vec<f64>,
    /// One per joint row when the model file gives `mass` and `com` (all rows or none).
    pub inertials: Option<Vec<LinkInertial>>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointFile {
    a: f64,
    alpha: f64,
    d: f64,
    theta: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    beta: Option<BetaFile>,
    lower: f64,
    upper: f64,
    max_velocity: f64,
    max_acceleration: f64,
    /// Link mass, kg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mass: Option<f64>,
    /// Link centre of mass in the row's MDH frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    com: Option<[f64; 3]>,
}

/// A joint row's `beta`: `true`/`false` says whether the tilt is a parameter (at 0 rad);
/// a number is the tilt itself in radians (a parameter too), as in a controller's
/// factory-calibrated table.
#[derive(Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "true or false (whether beta is a parameter), or the tilt in radians"
)]
enum BetaFile {
    Flag(bool),
    Value(f64),
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FlangeFile {
    a: f64,
    alpha: f64,
    d: f64,
    theta: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HomeFile {
    joints: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    name: String,
    #[serde(default)]
    description: String,
    joints: Vec<JointFile>,
    flange: FlangeFile,
    #[serde(skip_serializing_if = "Option::is_none")]
    home: Option<HomeFile>,
}

const BUILTIN: [(&str, &str); 3] = [
    ("panda", include_str!("../../config/robots/panda.toml")),
    ("ur5e", include_str!("../../config/robots/ur5e.toml")),
    ("ur10e", include_str!("../../config/robots/ur10e.toml")),
];

/// Names of the models compiled into the binary.
pub fn builtin_models() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// Largest model file read (the built-in ones are about 2 KB).
pub const MAX_MODEL_FILE_BYTES: u64 = 1 << 20;

/// Reads a model file: a regular file of at most [`MAX_MODEL_FILE_BYTES`] (a path such
/// as `/dev/zero` or a FIFO named in a config would otherwise be read without end).
fn read_model_file(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    let meta = file.metadata().map_err(|e| format!("cannot read: {e}"))?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    let mut text = String::new();
    file.take(MAX_MODEL_FILE_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("cannot read: {e}"))?;
    if text.len() as u64 > MAX_MODEL_FILE_BYTES {
        return Err(format!(
            "larger than {MAX_MODEL_FILE_BYTES} bytes: not a robot model"
        ));
    }
    Ok(text)
}

/// Twist below which two consecutive axes count as parallel (radians from 0 or π).
const PARALLEL_TOLERANCE: f64 = 1e-6;

impl RobotModel {
    /// A built-in model by name, or a model file if `name_or_path` names a file.
    pub fn load(name_or_path: &str) -> Result<Self, KinematicsError> {
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text, name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "toml") || path.exists() {
            let text = read_model_file(path).map_err(|reason| KinematicsError::BadModel {
                path: name_or_path.into(),
                reason,
            })?;
            return Self::from_toml(&text, name_or_path);
        }
        Err(KinematicsError::UnknownRobot {
            name: name_or_path.into(),
            known: builtin_models().join(", "),
        })
    }

    /// [`RobotModel::load`], then [`RobotModel::with_nominal`] where a table is given:
    /// the model a session or dataset that recorded its own nominal kinematics means.
    pub fn load_with(
        name_or_path: &str,
        nominal: Option<&NominalTable>,
    ) -> Result<Self, KinematicsError> {
        let model = Self::load(name_or_path)?;
        match nominal {
            Some(table) => model.with_nominal(table),
            None => Ok(model),
        }
    }

    /// Parses a model file's text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, KinematicsError> {
        let bad = |reason: String| KinematicsError::BadModel {
            path: origin.into(),
            reason,
        };
        let f: ModelFile =
            toml::from_str(text).map_err(|e| bad(e.to_string().trim().replace('\n', " ")))?;
        if f.joints.is_empty() {
            return Err(bad("no [[joints]] rows".into()));
        }
        let mut rows = Vec::new();
        let mut has_beta = Vec::new();
        let mut limits = Vec::new();
        let mut inertials = Vec::new();
        for (i, j) in f.joints.iter().enumerate() {
            for (what, v) in [
                ("a", j.a),
                ("alpha", j.alpha),
                ("d", j.d),
                ("theta", j.theta),
            ] {
                if !v.is_finite() {
                    return Err(bad(format!("joint {} {what} is not finite", i + 1)));
                }
            }
            if !(j.lower < j.upper) || !j.lower.is_finite() || !j.upper.is_finite() {
                return Err(bad(format!(
                    "joint {}: lower limit {} must be below upper limit {}",
                    i + 1,
                    j.lower,
                    j.upper
                )));
            }
            if !(j.max_velocity > 0.0) || !(j.max_acceleration > 0.0) {
                return Err(bad(format!(
                    "joint {}: max_velocity and max_acceleration must be positive",
                    i + 1
                )));
            }
            let parallel = i > 0 && j.alpha.sin().abs() < PARALLEL_TOLERANCE;
            let (free, beta) = match j.beta {
                None => (parallel, 0.0),
                Some(BetaFile::Flag(f)) => (f, 0.0),
                Some(BetaFile::Value(v)) if v.is_finite() => (true, v),
                Some(BetaFile::Value(_)) => {
                    return Err(bad(format!("joint {} beta is not finite", i + 1)));
                }
            };
            rows.push(MdhRow {
                a: j.a,
                alpha: j.alpha,
                d: j.d,
                theta: j.theta,
                beta,
            });
            has_beta.push(free);
            limits.push(JointLimit {
                lower: j.lower,
                upper: j.upper,
                max_velocity: j.max_velocity,
                max_acceleration: j.max_acceleration,
            });
            match (j.mass, j.com) {
                (Some(mass_kg), Some(com_m)) => {
                    if !(mass_kg.is_finite() && mass_kg >= 0.0) {
                        return Err(bad(format!(
                            "joint {} mass {mass_kg} kg must be finite and >= 0",
                            i + 1
                        )));
                    }
                    if !com_m.iter().all(|v| v.is_finite()) {
                        return Err(bad(format!("joint {} com is not finite", i + 1)));
                    }
                    inertials.push(LinkInertial { mass_kg, com_m });
                }
                (None, None) => {}
                _ => {
                    return Err(bad(format!(
                        "joint {}: give mass and com together (kg; m in the row's frame)",
                        i + 1
                    )));
                }
            }
        }
        let inertials = match inertials.len() {
            0 => None,
            k if k == limits.len() => Some(inertials),
            k => {
                return Err(bad(format!(
                    "{k} of {} joint rows give mass and com: give them on every row or none",
                    limits.len()
                )));
            }
        };
        let fl = &f.flange;
        if ![fl.a, fl.alpha, fl.d, fl.theta]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(bad("flange values must be finite".into()));
        }
        rows.push(MdhRow {
            a: fl.a,
            alpha: fl.alpha,
            d: fl.d,
            theta: fl.theta,
            beta: 0.0,
        });
        has_beta.push(false);
        let n = limits.len();
        let home = match f.home {
            Some(h) => {
                if h.joints.len() != n {
                    return Err(bad(format!(
                        "[home] has {} joints, the model has {n}",
                        h.joints.len()
                    )));
                }
                h.joints
            }
            None => limits.iter().map(|l| 0.5 * (l.lower + l.upper)).collect(),
        };
        Ok(Self {
            name: f.name,
            description: f.description,
            nominal: Mdh { rows, has_beta },
            limits,
            home,
            inertials,
        })
    }

    /// The model as a model file (`config/robots/*.toml` layout) that
    /// [`RobotModel::from_toml`] reads back equal, with `beta` written on every joint
    /// row: the tilt in radians where it is a parameter and non-zero, else `true` or
    /// `false`; `mass` and `com` on every row where the model has link inertials.
    /// `header` goes first as `#` comment lines.
    pub fn to_toml(&self, header: &str) -> Result<String, KinematicsError> {
        let rows = &self.nominal.rows;
        let (Some(flange), true) = (rows.last(), rows.len() == self.limits.len() + 1) else {
            return Err(KinematicsError::BadModel {
                path: self.name.clone(),
                reason: format!(
                    "{} MDH rows for {} joints: expected one more row (the flange)",
                    rows.len(),
                    self.limits.len()
                ),
            });
        };
        if let Some(m) = &self.inertials
            && m.len() != self.limits.len()
        {
            return Err(KinematicsError::InertialCount {
                expected: self.limits.len(),
                actual: m.len(),
            });
        }
        let joints = rows
            .iter()
            .zip(&self.limits)
            .zip(&self.nominal.has_beta)
            .enumerate()
            .map(|(i, ((r, l), &free))| JointFile {
                a: r.a,
                alpha: r.alpha,
                d: r.d,
                theta: r.theta,
                beta: Some(if free && r.beta != 0.0 {
                    BetaFile::Value(r.beta)
                } else {
                    BetaFile::Flag(free)
                }),
                lower: l.lower,
                upper: l.upper,
                max_velocity: l.max_velocity,
                max_acceleration: l.max_acceleration,
                mass: self.inertials.as_ref().map(|m| m[i].mass_kg),
                com: self.inertials.as_ref().map(|m| m[i].com_m),
            })
            .collect();
        let file = ModelFile {
            name: self.name.clone(),
            description: self.description.clone(),
            joints,
            flange: FlangeFile {
                a: flange.a,
                alpha: flange.alpha,
                d: flange.d,
                theta: flange.theta,
            },
            home: Some(HomeFile {
                joints: self.home.clone(),
            }),
        };
        let body = toml::to_string(&file).map_err(|e| KinematicsError::BadModel {
            path: self.name.clone(),
            reason: format!("writing the model file: {e}"),
        })?;
        let mut out = String::new();
        for line in header.lines() {
            out.push_str("# ");
            out.push_str(line);
            out.push('\n');
        }
        out.push_str(&body);
        Ok(out)
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.limits.len()
    }

    /// This model with its nominal rows replaced by `table`'s (same structure: one row
    /// per joint then the flange, finite values, `beta` non-zero only on rows where the
    /// model has it). Limits, home, name and link inertials stay the model's.
    pub fn with_nominal(mut self, table: &NominalTable) -> Result<Self, KinematicsError> {
        let bad = |reason: String| KinematicsError::BadModel {
            path: format!("{} with nominal table from {}", self.name, table.source),
            reason,
        };
        let want = self.nominal.rows.len();
        if table.mdh.len() != want {
            return Err(bad(format!(
                "the table has {} rows, the model {want} ({} joints and the flange)",
                table.mdh.len(),
                self.joints()
            )));
        }
        for (i, r) in table.mdh.iter().enumerate() {
            let name = self.nominal.row_name(i);
            if ![r.a, r.alpha, r.d, r.theta, r.beta]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(bad(format!("{name} has a value that is not finite")));
            }
            if r.beta != 0.0 && !self.nominal.has_beta[i] {
                return Err(bad(format!(
                    "{name}.beta is {} rad but the model has no beta on that row",
                    r.beta
                )));
            }
        }
        self.nominal.rows = table.mdh.clone();
        Ok(self)
    }

    /// Checks the length and finiteness of a joint vector.
    pub fn check_joints(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.joints() {
            return Err(KinematicsError::JointCount {
                robot: self.name.clone(),
                expected: self.joints(),
                actual: q.len(),
            });
        }
        if let Some((i, v)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(KinematicsError::NonFinite {
                joint: i + 1,
                value: *v,
            });
        }
        Ok(())
    }

    /// Whether `q` is within the limits shrunk by `margin` (radians).
    pub fn within_limits(&self, q: &[f64], margin: f64) -> bool {
        q.len() == self.joints()
            && q.iter()
                .zip(&self.limits)
                .all(|(v, l)| *v >= l.lower + margin && *v <= l.upper - margin)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found while writing the `config` fuzz target (reproducer in
    /// fuzz/regressions/config): `robot.model = "/dev/zero"` in a config made validation
    /// read the device until memory ran out.
    #[test]
    fn model_files_are_regular_and_bounded() {
        let err = RobotModel::load("/dev/zero").unwrap_err().to_string();
        assert!(err.contains("not a regular file"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; MAX_MODEL_FILE_BYTES as usize + 1]).unwrap();
        let err = RobotModel::load(big.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(err.contains("larger than 1048576 bytes"), "{err}");
        let copy = dir.path().join("panda.toml");
        std::fs::write(&copy, BUILTIN[0].1).unwrap();
        let m = RobotModel::load(copy.to_str().unwrap()).unwrap();
        assert_eq!(m, RobotModel::load("panda").unwrap());
    }

    #[test]
    fn builtins_load() {
        for name in builtin_models() {
            let m = RobotModel::load(name).unwrap();
            assert_eq!(m.nominal.rows.len(), m.joints() + 1);
            assert_eq!(m.home.len(), m.joints());
            assert!(m.within_limits(&m.home, 0.0), "{name} home within limits");
        }
        let ur = RobotModel::load("ur5e").unwrap();
        // Parallel axes 2-3 and 3-4 get Hayati's beta, nothing else.
        assert_eq!(
            ur.nominal.has_beta,
            vec![false, false, true, true, false, false, false]
        );
        let panda = RobotModel::load("panda").unwrap();
        assert!(panda.nominal.has_beta.iter().all(|b| !b));
        assert_eq!(panda.nominal.parameters().len(), 8 * 4);
    }

    #[test]
    fn bad_models_name_the_problem() {
        let e = RobotModel::load("kuka-kr6").unwrap_err().to_string();
        assert!(
            e.contains("unknown robot 'kuka-kr6'") && e.contains("panda"),
            "{e}"
        );
        let e = RobotModel::from_toml("name = 'x'\n[[joints]]\na = 1.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("robot model x.toml:"), "{e}");
        let text = include_str!("../../config/robots/panda.toml")
            .replace("upper = 2.8973", "upper = -3.0");
        let e = RobotModel::from_toml(&text, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("lower limit"), "{e}");
        let e = RobotModel::load("/nonexistent/robot.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read"), "{e}");
    }

    #[test]
    fn joint_checks() {
        let m = RobotModel::load("panda").unwrap();
        assert!(matches!(
            m.check_joints(&[0.0; 6]),
            Err(KinematicsError::JointCount {
                expected: 7,
                actual: 6,
                ..
            })
        ));
        let mut q = m.home.clone();
        q[2] = f64::NAN;
        assert!(matches!(
            m.check_joints(&q),
            Err(KinematicsError::NonFinite { joint: 3, .. })
        ));
    }

    #[test]
    fn beta_in_a_model_file_is_a_flag_or_a_value() {
        let text = BUILTIN[1].1;
        // Joint 3 (a = -0.425) is a parallel-axis row: give it a tilt value.
        let with_value = text.replacen(
            "a = -0.425\nalpha = 0.0\nd = 0.0\ntheta = 0.0\n",
            "a = -0.425\nalpha = 0.0\nd = 0.0\ntheta = 0.0\nbeta = 1.5e-4\n",
            1,
        );
        assert_ne!(with_value, text, "the replacement must hit joint 3");
        let m = RobotModel::from_toml(&with_value, "ur5e-cal.toml").unwrap();
        assert_eq!(m.nominal.rows[2].beta, 1.5e-4);
        assert!(m.nominal.has_beta[2]);
        let off = with_value.replace("beta = 1.5e-4", "beta = false");
        let m = RobotModel::from_toml(&off, "ur5e-cal.toml").unwrap();
        assert!(!m.nominal.has_beta[2]);
        let bad = with_value.replace("beta = 1.5e-4", "beta = \"tilted\"");
        let e = RobotModel::from_toml(&bad, "ur5e-cal.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("the tilt in radians"), "{e}");
        let nan = with_value.replace("beta = 1.5e-4", "beta = nan");
        let e = RobotModel::from_toml(&nan, "ur5e-cal.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint 3 beta is not finite"), "{e}");
    }

    #[test]
    fn a_nominal_table_replaces_rows_and_is_checked() {
        let ur = RobotModel::load("ur5e").unwrap();
        let mut rows = ur.nominal.rows.clone();
        rows[1].d += 1e-3;
        rows[2].beta = -2e-4;
        let table = NominalTable {
            source: "test".into(),
            mdh: rows.clone(),
        };
        let m = ur.clone().with_nominal(&table).unwrap();
        assert_eq!(m.nominal.rows, rows);
        assert_eq!(m.limits, ur.limits);
        assert_eq!(m.nominal.has_beta, ur.nominal.has_beta);

        let short = NominalTable {
            source: "test".into(),
            mdh: rows[..6].to_vec(),
        };
        let e = ur.clone().with_nominal(&short).unwrap_err().to_string();
        assert!(e.contains("the table has 6 rows, the model 7"), "{e}");
        let mut tilted = rows.clone();
        tilted[0].beta = 1e-3;
        let e = ur
            .clone()
            .with_nominal(&NominalTable {
                source: "test".into(),
                mdh: tilted,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint1.beta"), "{e}");
        let mut nan = rows;
        nan[6].d = f64::NAN;
        let e = ur
            .with_nominal(&NominalTable {
                source: "test".into(),
                mdh: nan,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("flange has a value that is not finite"), "{e}");
    }

    /// UR publishes each link's centre of mass in its standard-DH frame; the model files
    /// hold them converted into the rows' MDH frames. Both must put every centre of mass
    /// at the same place in the base frame, at any joint values.
    #[test]
    fn ur_centres_of_mass_convert_exactly_from_standard_dh() {
        use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
        use rand::{Rng, SeedableRng};
        use std::f64::consts::FRAC_PI_2;
        // UR's "DH parameters for calculations of kinematics and dynamics" table:
        // standard DH (a, d, alpha) per joint, then mass and centre of mass per link.
        type Table = [([f64; 3], f64, [f64; 3]); 6];
        let ur5e: Table = [
            ([0.0, 0.1625, FRAC_PI_2], 3.761, [0.0, -0.02561, 0.00193]),
            ([-0.425, 0.0, 0.0], 8.058, [0.2125, 0.0, 0.11336]),
            ([-0.3922, 0.0, 0.0], 2.846, [0.15, 0.0, 0.0265]),
            ([0.0, 0.1333, FRAC_PI_2], 1.37, [0.0, -0.0018, 0.01634]),
            ([0.0, 0.0997, -FRAC_PI_2], 1.3, [0.0, 0.0018, 0.01634]),
            ([0.0, 0.0996, 0.0], 0.365, [0.0, 0.0, -0.001159]),
        ];
        let ur10e: Table = [
            ([0.0, 0.1807, FRAC_PI_2], 7.369, [0.021, 0.0, 0.027]),
            ([-0.6127, 0.0, 0.0], 13.051, [0.38, 0.0, 0.158]),
            ([-0.57155, 0.0, 0.0], 3.989, [0.24, 0.0, 0.068]),
            ([0.0, 0.17415, FRAC_PI_2], 2.1, [0.0, 0.007, 0.018]),
            ([0.0, 0.11985, -FRAC_PI_2], 1.98, [0.0, 0.007, 0.018]),
            ([0.0, 0.11655, 0.0], 0.615, [0.0, 0.0, -0.026]),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for (name, table) in [("ur5e", ur5e), ("ur10e", ur10e)] {
            let m = RobotModel::load(name).unwrap();
            let links = m.inertials.clone().unwrap();
            for (i, (_, mass, _)) in table.iter().enumerate() {
                assert_eq!(links[i].mass_kg, *mass, "{name} link {}", i + 1);
            }
            for _ in 0..50 {
                let q: Vec<f64> = (0..6).map(|_| rng.random_range(-3.0..3.0)).collect();
                let frames = crate::kinematics::fk_all(&m.nominal, &q).unwrap();
                // Standard DH: T_{i-1,i} = RotZ(q_i) TransZ(d_i) TransX(a_i) RotX(alpha_i).
                let mut t = Isometry3::identity();
                for (i, ([a, d, alpha], _, com)) in table.iter().enumerate() {
                    t =
                        t * Isometry3::from_parts(
                            Translation3::identity(),
                            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]),
                        ) * Isometry3::translation(*a, 0.0, *d)
                            * Isometry3::from_parts(
                                Translation3::identity(),
                                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), *alpha),
                            );
                    let want = t * Point3::from(*com);
                    let c = links[i].com_m;
                    let got = frames[i] * Point3::from(c);
                    assert!(
                        (want - got).norm() < 1e-12,
                        "{name} link {} at {q:?}: UR {want} vs model {got}",
                        i + 1
                    );
                }
            }
        }
    }

    #[test]
    fn inertials_are_optional_but_all_or_none() {
        let text = BUILTIN[0].1;
        let bare: String = text
            .lines()
            .filter(|l| !l.starts_with("mass =") && !l.starts_with("com ="))
            .map(|l| format!("{l}\n"))
            .collect();
        let m = RobotModel::from_toml(&bare, "bare.toml").unwrap();
        assert_eq!(m.inertials, None);
        assert_eq!(m.nominal, RobotModel::load("panda").unwrap().nominal);
        let back = RobotModel::from_toml(&m.to_toml("").unwrap(), "copy.toml").unwrap();
        assert_eq!(back, m);
        // One row without its mass: named, and so is a mass without a centre of mass.
        let partial = text.replacen("mass = 4.970684\n", "", 1);
        let e = RobotModel::from_toml(&partial, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint 1: give mass and com together"), "{e}");
        let one = bare.replacen(
            "max_acceleration = 15.0\n",
            "max_acceleration = 15.0\nmass = 1.0\ncom = [0.0, 0.0, 0.0]\n",
            1,
        );
        let e = RobotModel::from_toml(&one, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("1 of 7 joint rows give mass and com"), "{e}");
        let negative = text.replacen("mass = 4.970684", "mass = -4.9", 1);
        let e = RobotModel::from_toml(&negative, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint 1 mass -4.9 kg"), "{e}");
        let panda = RobotModel::load("panda").unwrap();
        assert_eq!(panda.inertials.as_ref().map(Vec::len), Some(7));
        assert_eq!(panda.inertials.unwrap()[6].mass_kg, 0.735522);
    }

    #[test]
    fn model_files_round_trip_including_beta_values() {
        for name in builtin_models() {
            let m = RobotModel::load(name).unwrap();
            let text = m.to_toml("a copy\nof a built-in model").unwrap();
            assert!(
                text.starts_with("# a copy\n# of a built-in model\n"),
                "{text}"
            );
            assert_eq!(RobotModel::from_toml(&text, "copy.toml").unwrap(), m);
        }
        let mut ur = RobotModel::load("ur5e").unwrap();
        ur.nominal.rows[2].beta = 1.25e-4;
        ur.nominal.rows[1].d = 1e-3;
        let back = RobotModel::from_toml(&ur.to_toml("").unwrap(), "ur.toml").unwrap();
        assert_eq!(back, ur);
        ur.nominal.rows.pop();
        assert!(ur.to_toml("").is_err());
    }
}
