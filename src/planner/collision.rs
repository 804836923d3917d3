//! Capsule collision model of a robot, its tool and camera, and the cell around it.
//!
//! A robot is a set of capsules (segment + radius) fixed in its joint frames, read from
//! `config/robots/<name>.collision.toml` (see the comments in those files). A
//! configuration is checked by placing every capsule with `fk_all` and measuring:
//! - self collision: capsule-capsule distance (closest points of two segments, Ericson's
//!   algorithm) between every pair of capsules on rigid bodies at least two joints apart
//!   (neighbours share a joint and touch by design), minus the file's `allow` pairs;
//! - the table: the lowest point of each capsule above the table plane;
//! - keep-out boxes and the board: segment-box distance, the minimum over the segment
//!   of the point-box distance, a convex function of the segment parameter found by
//!   golden-section search (exact to 1e-6 of the segment length).
//!
//! Every distance must exceed a clearance. All positions are metres in the robot's base
//! frame unless a field says otherwise.

use crate::geometry::Pose;
use crate::kinematics::RobotModel;
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors reading a collision model.
#[derive(Debug, thiserror::Error)]
pub enum CollisionModelError {
    /// No collision file is compiled in for this robot name.
    #[error(
        "no collision model for robot '{robot}': built-in ones are {known}; pass a <name>.collision.toml file"
    )]
    Unknown {
        /// Robot name.
        robot: String,
        /// Comma-separated built-in names.
        known: String,
    },
    /// The file cannot be read or parsed, or does not fit the robot.
    #[error("collision model {origin}: {reason}")]
    Bad {
        /// File or model name.
        origin: String,
        /// What is wrong.
        reason: String,
    },
}

/// A capsule: all points within `radius` of the segment `a`-`b`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capsule {
    /// First end of the axis segment, metres (frame of the owner).
    pub a: [f64; 3],
    /// Second end of the axis segment, metres (frame of the owner).
    pub b: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

impl Capsule {
    /// The capsule moved by a pose.
    pub fn transformed(&self, t: &Pose) -> Capsule {
        let a = t * Point3::from(self.a);
        let b = t * Point3::from(self.b);
        Capsule {
            a: [a.x, a.y, a.z],
            b: [b.x, b.y, b.z],
            radius: self.radius,
        }
    }
    fn ends(&self) -> (Vector3<f64>, Vector3<f64>) {
        (Vector3::from(self.a), Vector3::from(self.b))
    }
}

/// A capsule on one of the robot's frames.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkCapsule {
    /// Name used in reports (`link3`, `hand`, `camera`).
    pub name: String,
    /// Frame: 0 base, `1..=n` joint frames (`fk_all()[i - 1]`), `n + 1` flange.
    pub frame: usize,
    /// Geometry in that frame.
    pub capsule: Capsule,
    /// Skip the table check (parts bolted to the table).
    pub ignore_table: bool,
}

/// The capsules of a robot and its tool.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionModel {
    /// Robot name.
    pub robot: String,
    /// Number of joints of the robot.
    pub joints: usize,
    /// All capsules.
    pub capsules: Vec<LinkCapsule>,
    /// Index pairs (into `capsules`, smaller first) never checked against each other.
    pub allowed: Vec<(usize, usize)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CapsuleFile {
    name: String,
    frame: usize,
    a: [f64; 3],
    b: [f64; 3],
    radius: f64,
    #[serde(default)]
    ignore_table: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CollisionFile {
    robot: String,
    #[serde(default)]
    allow: Vec<[String; 2]>,
    capsule: Vec<CapsuleFile>,
}

const BUILTIN: [(&str, &str); 3] = [
    (
        "panda",
        include_str!("../../config/robots/panda.collision.toml"),
    ),
    (
        "ur5e",
        include_str!("../../config/robots/ur5e.collision.toml"),
    ),
    (
        "ur10e",
        include_str!("../../config/robots/ur10e.collision.toml"),
    ),
];

impl CollisionModel {
    /// The built-in model of `model.name`, or for a robot loaded from `x.toml` the file
    /// `x.collision.toml` beside it (`model_path`).
    pub fn for_robot(
        model: &RobotModel,
        model_path: Option<&Path>,
    ) -> Result<Self, CollisionModelError> {
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == model.name) {
            return Self::from_toml(text, &model.name, model.joints());
        }
        if let Some(p) = model_path {
            let path = p.with_extension("collision.toml");
            let origin = path.display().to_string();
            let text = std::fs::read_to_string(&path).map_err(|e| CollisionModelError::Bad {
                origin: origin.clone(),
                reason: format!("cannot read: {e}"),
            })?;
            return Self::from_toml(&text, &origin, model.joints());
        }
        Err(CollisionModelError::Unknown {
            robot: model.name.clone(),
            known: BUILTIN
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })
    }

    /// Parses a collision file for a robot with `joints` joints; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str, joints: usize) -> Result<Self, CollisionModelError> {
        let bad = |reason: String| CollisionModelError::Bad {
            origin: origin.into(),
            reason,
        };
        let f: CollisionFile =
            toml::from_str(text).map_err(|e| bad(e.to_string().trim().replace('\n', " ")))?;
        let mut capsules = Vec::with_capacity(f.capsule.len());
        for c in f.capsule {
            if c.frame > joints + 1 {
                return Err(bad(format!(
                    "capsule '{}': frame {} does not exist (0 = base, 1..={joints} joints, {} = flange)",
                    c.name,
                    c.frame,
                    joints + 1
                )));
            }
            if !(c.radius > 0.0) || !c.radius.is_finite() {
                return Err(bad(format!(
                    "capsule '{}': radius must be positive",
                    c.name
                )));
            }
            if c.a.iter().chain(&c.b).any(|v| !v.is_finite()) {
                return Err(bad(format!("capsule '{}': ends must be finite", c.name)));
            }
            capsules.push(LinkCapsule {
                name: c.name,
                frame: c.frame,
                capsule: Capsule {
                    a: c.a,
                    b: c.b,
                    radius: c.radius,
                },
                ignore_table: c.ignore_table,
            });
        }
        let mut allowed = Vec::new();
        for [x, y] in &f.allow {
            let find = |n: &str| {
                capsules
                    .iter()
                    .position(|c| c.name == n)
                    .ok_or_else(|| bad(format!("allow names unknown capsule '{n}'")))
            };
            let (i, j) = (find(x)?, find(y)?);
            allowed.push((i.min(j), i.max(j)));
        }
        Ok(Self {
            robot: f.robot,
            joints,
            capsules,
            allowed,
        })
    }

    /// Rigid body of a frame: the flange is rigid with the last joint's frame.
    fn body(&self, frame: usize) -> usize {
        frame.min(self.joints)
    }

    /// Adds a capsule on the flange (the camera), returning the extended model.
    pub fn with_flange_capsule(mut self, name: &str, capsule: Capsule) -> Self {
        self.capsules.push(LinkCapsule {
            name: name.into(),
            frame: self.joints + 1,
            capsule,
            ignore_table: false,
        });
        self
    }

    /// Index pairs of capsules that are checked for self collision.
    pub fn checked_pairs(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for i in 0..self.capsules.len() {
            for j in i + 1..self.capsules.len() {
                let (bi, bj) = (
                    self.body(self.capsules[i].frame),
                    self.body(self.capsules[j].frame),
                );
                if bi.abs_diff(bj) >= 2 && !self.allowed.contains(&(i, j)) {
                    out.push((i, j));
                }
            }
        }
        out
    }
}

/// An oriented box to keep out of.
#[derive(Debug, Clone, PartialEq)]
pub struct KeepOutBox {
    /// Name used in reports.
    pub name: String,
    /// `t_base_box`: the box's centre and axes.
    pub t_base_box: Pose,
    /// Half sizes along the box's axes, metres.
    pub half_extents: Vector3<f64>,
}

/// The cell around the robot.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Environment {
    /// Height of the table top in the base frame (z up), metres; `None`: no table.
    pub table_z: Option<f64>,
    /// Obstacles.
    pub boxes: Vec<KeepOutBox>,
}

/// What a collision check found.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Contact {
    /// Two robot capsules closer than the self clearance.
    SelfCollision {
        /// First capsule.
        a: String,
        /// Second capsule.
        b: String,
        /// Surface distance, metres (negative: overlap).
        distance_m: f64,
    },
    /// A capsule closer to the table than the clearance.
    Table {
        /// Capsule.
        capsule: String,
        /// Height of its lowest point above the table, metres.
        distance_m: f64,
    },
    /// A capsule closer to an obstacle than the clearance.
    Obstacle {
        /// Capsule.
        capsule: String,
        /// Obstacle.
        obstacle: String,
        /// Surface distance, metres (0 when touching or inside).
        distance_m: f64,
    },
}

impl Contact {
    /// Whether this is a self collision (else the environment).
    pub fn is_self(&self) -> bool {
        matches!(self, Contact::SelfCollision { .. })
    }

    /// Whether `other` is the same contact (kind and names), whatever the distance.
    pub fn same_place(&self, other: &Contact) -> bool {
        match (self, other) {
            (Contact::SelfCollision { a, b, .. }, Contact::SelfCollision { a: c, b: d, .. }) => {
                (a == c && b == d) || (a == d && b == c)
            }
            (Contact::Table { capsule: a, .. }, Contact::Table { capsule: b, .. }) => a == b,
            (
                Contact::Obstacle {
                    capsule: a,
                    obstacle: x,
                    ..
                },
                Contact::Obstacle {
                    capsule: b,
                    obstacle: y,
                    ..
                },
            ) => a == b && x == y,
            _ => false,
        }
    }
}

/// A ready-to-use checker: model, cell and clearances.
#[derive(Debug, Clone)]
pub struct Checker {
    model: CollisionModel,
    pairs: Vec<(usize, usize)>,
    env: Environment,
    /// Required distance between robot capsules, metres.
    pub self_clearance: f64,
    /// Required distance to the table and obstacles, metres.
    pub clearance: f64,
}

impl Checker {
    /// A checker for a model in a cell.
    pub fn new(
        model: CollisionModel,
        env: Environment,
        clearance: f64,
        self_clearance: f64,
    ) -> Self {
        let pairs = model.checked_pairs();
        Self {
            model,
            pairs,
            env,
            self_clearance,
            clearance,
        }
    }

    /// The model checked.
    pub fn model(&self) -> &CollisionModel {
        &self.model
    }

    /// The cell checked.
    pub fn environment(&self) -> &Environment {
        &self.env
    }

    /// Checks a configuration given as `fk_all`'s frames (joint frames then flange).
    /// Returns the first contact found, or `None` if the configuration is clear.
    pub fn check(&self, frames: &[Pose]) -> Option<Contact> {
        self.check_except(frames, &[])
    }

    /// As [`Checker::check`], tolerating the contacts in `tolerated` (same kind and
    /// names, any distance): used to leave a configuration that already is in one.
    pub fn check_except(&self, frames: &[Pose], tolerated: &[Contact]) -> Option<Contact> {
        let found = |c: Contact| -> Option<Contact> {
            (!tolerated.iter().any(|t| t.same_place(&c))).then_some(c)
        };
        let world: Vec<Capsule> = self
            .model
            .capsules
            .iter()
            .map(|c| {
                let t = if c.frame == 0 {
                    Pose::identity()
                } else {
                    frames
                        .get(c.frame - 1)
                        .copied()
                        .unwrap_or_else(Pose::identity)
                };
                c.capsule.transformed(&t)
            })
            .collect();
        if let Some(z) = self.env.table_z {
            for (c, w) in self.model.capsules.iter().zip(&world) {
                if c.ignore_table {
                    continue;
                }
                let low = w.a[2].min(w.b[2]) - w.radius - z;
                if low < self.clearance
                    && let Some(c) = found(Contact::Table {
                        capsule: c.name.clone(),
                        distance_m: low,
                    })
                {
                    return Some(c);
                }
            }
        }
        for bx in &self.env.boxes {
            let reach = bx.half_extents.norm();
            for (c, w) in self.model.capsules.iter().zip(&world) {
                let (a, b) = w.ends();
                let mid = 0.5 * (a + b);
                let bound = 0.5 * (b - a).norm() + w.radius + reach + self.clearance;
                if (mid - bx.t_base_box.translation.vector).norm() > bound {
                    continue;
                }
                let d = segment_box_distance(&a, &b, bx) - w.radius;
                if d < self.clearance
                    && let Some(c) = found(Contact::Obstacle {
                        capsule: c.name.clone(),
                        obstacle: bx.name.clone(),
                        distance_m: d.max(0.0),
                    })
                {
                    return Some(c);
                }
            }
        }
        for &(i, j) in &self.pairs {
            let (a0, a1) = world[i].ends();
            let (b0, b1) = world[j].ends();
            let d =
                segment_segment_distance(&a0, &a1, &b0, &b1) - world[i].radius - world[j].radius;
            if d < self.self_clearance
                && let Some(c) = found(Contact::SelfCollision {
                    a: self.model.capsules[i].name.clone(),
                    b: self.model.capsules[j].name.clone(),
                    distance_m: d,
                })
            {
                return Some(c);
            }
        }
        None
    }
}

/// Distance between segments `p0-p1` and `q0-q1` (Ericson, Real-Time Collision
/// Detection, 5.1.9), metres.
pub fn segment_segment_distance(
    p0: &Vector3<f64>,
    p1: &Vector3<f64>,
    q0: &Vector3<f64>,
    q1: &Vector3<f64>,
) -> f64 {
    const EPS: f64 = 1e-12;
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t);
    if a <= EPS && e <= EPS {
        return r.norm();
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Distance from a point (base frame) to a box, 0 inside, metres.
pub fn point_box_distance(p: &Vector3<f64>, bx: &KeepOutBox) -> f64 {
    let local = bx.t_base_box.inverse_transform_point(&Point3::from(*p));
    let h = &bx.half_extents;
    let d = Vector3::new(
        (local.x.abs() - h.x).max(0.0),
        (local.y.abs() - h.y).max(0.0),
        (local.z.abs() - h.z).max(0.0),
    );
    d.norm()
}

/// Distance from segment `a-b` to a box: golden-section search of the convex
/// point-box distance along the segment, metres.
pub fn segment_box_distance(a: &Vector3<f64>, b: &Vector3<f64>, bx: &KeepOutBox) -> f64 {
    let f = |t: f64| point_box_distance(&(a + (b - a) * t), bx);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..30 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = f(x2);
        }
        if f1 == 0.0 || f2 == 0.0 {
            return 0.0;
        }
    }
    f(0.0).min(f(1.0)).min(f1).min(f2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::fk_all;
    use rand::{Rng, SeedableRng};

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn segment_distances() {
        // Crossing segments at height 1 apart.
        let d = segment_segment_distance(
            &v(-1., 0., 0.),
            &v(1., 0., 0.),
            &v(0., -1., 1.),
            &v(0., 1., 1.),
        );
        assert!((d - 1.0).abs() < 1e-12);
        // Parallel, offset.
        let d = segment_segment_distance(
            &v(0., 0., 0.),
            &v(1., 0., 0.),
            &v(0.5, 2., 0.),
            &v(3., 2., 0.),
        );
        assert!((d - 2.0).abs() < 1e-12);
        // End to end.
        let d = segment_segment_distance(
            &v(0., 0., 0.),
            &v(1., 0., 0.),
            &v(2., 0., 0.),
            &v(3., 0., 0.),
        );
        assert!((d - 1.0).abs() < 1e-12);
        // Degenerate (points).
        let d = segment_segment_distance(
            &v(0., 0., 0.),
            &v(0., 0., 0.),
            &v(0., 3., 4.),
            &v(0., 3., 4.),
        );
        assert!((d - 5.0).abs() < 1e-12);
        let bx = KeepOutBox {
            name: "b".into(),
            t_base_box: Pose::translation(0.0, 0.0, 0.0),
            half_extents: v(1.0, 1.0, 1.0),
        };
        assert!((segment_box_distance(&v(-5., 0., 3.), &v(5., 0., 3.), &bx) - 2.0).abs() < 1e-6);
        assert_eq!(
            segment_box_distance(&v(-5., 0., 0.), &v(5., 0., 0.), &bx),
            0.0
        );
        // Diagonal past a corner: closest to (1, 1, z) edge.
        let d = segment_box_distance(&v(3., 1., -4.), &v(1., 3., -4.), &bx);
        assert!((d - 11f64.sqrt()).abs() < 1e-6, "{d}");
    }

    #[test]
    fn builtin_models_load_and_homes_are_clear() {
        for name in ["panda", "ur5e", "ur10e"] {
            let m = RobotModel::load(name).unwrap();
            let c = CollisionModel::for_robot(&m, None).unwrap();
            assert!(c.capsules.len() >= 8, "{name}");
            let chk = Checker::new(
                c,
                Environment {
                    table_z: Some(0.0),
                    boxes: vec![],
                },
                0.0,
                0.0,
            );
            let frames = fk_all(&m.nominal, &m.home).unwrap();
            assert_eq!(chk.check(&frames), None, "{name} home");
        }
    }

    #[test]
    fn detects_self_and_table_contacts() {
        let m = RobotModel::load("panda").unwrap();
        let chk = Checker::new(
            CollisionModel::for_robot(&m, None).unwrap(),
            Environment {
                table_z: Some(0.0),
                boxes: vec![],
            },
            0.0,
            0.0,
        );
        // Elbow fully folded with the wrist turned in: the hand meets the upper arm.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (mut selfc, mut table, mut clear) = (0, 0, 0);
        for _ in 0..2000 {
            let q: Vec<f64> = m
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower..l.upper))
                .collect();
            match chk.check(&fk_all(&m.nominal, &q).unwrap()) {
                Some(c) if c.is_self() => selfc += 1,
                Some(_) => table += 1,
                None => clear += 1,
            }
        }
        // Random configurations: plenty of each outcome.
        assert!(
            selfc > 50 && table > 200 && clear > 200,
            "{selfc} {table} {clear}"
        );

        // Arm stretched straight down through the table.
        let down = vec![0.0, 1.7, 0.0, -0.1, 0.0, 1.6, 0.0];
        assert!(matches!(
            chk.check(&fk_all(&m.nominal, &down).unwrap()),
            Some(Contact::Table { .. })
        ));
        // A box around the home flange.
        let home = fk_all(&m.nominal, &m.home).unwrap();
        let env = Environment {
            table_z: None,
            boxes: vec![KeepOutBox {
                name: "fixture".into(),
                t_base_box: home[7],
                half_extents: v(0.05, 0.05, 0.05),
            }],
        };
        let chk2 = Checker::new(CollisionModel::for_robot(&m, None).unwrap(), env, 0.0, 0.0);
        assert!(
            matches!(chk2.check(&home), Some(Contact::Obstacle { obstacle, .. }) if obstacle == "fixture")
        );
    }

    #[test]
    fn bad_files_name_the_problem() {
        let e = CollisionModel::from_toml(
            "robot='x'\n[[capsule]]\nname='a'\nframe=9\na=[0,0,0]\nb=[0,0,1]\nradius=0.1\n",
            "x.collision.toml",
            6,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("frame 9 does not exist"), "{e}");
        let e = CollisionModel::from_toml("robot='x'\nallow=[['a','zz']]\n[[capsule]]\nname='a'\nframe=1\na=[0,0,0]\nb=[0,0,1]\nradius=0.1\n", "x", 6)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown capsule 'zz'"), "{e}");
        let m = RobotModel::load("panda").unwrap();
        let mut other = m.clone();
        other.name = "kuka".into();
        assert!(matches!(
            CollisionModel::for_robot(&other, None),
            Err(CollisionModelError::Unknown { .. })
        ));
    }
}
