//! The planning call: request, options, result and errors (algorithm in the module
//! header of [`crate::planner`]).
//!
//! Why one long file: preparing a request, sampling candidates and selecting among them
//! are the three steps of one call and share its request, rejection and result types;
//! about a quarter is unit tests.

use super::collision::{
    Capsule, Checker, CollisionModel, CollisionModelError, Contact, Environment, KeepOutBox,
    point_box_distance,
};
use super::observability::{InformationModel, PriorOptions, greedy_select};
use super::path::{order_poses, segment_clear, travel_time};
use super::view::{
    PredictedView, ViewFailure, ViewOptions, board_centre_normal, look_at, predict_view,
    random_in_cap,
};
use crate::camera_model::Intrinsics;
use crate::geometry::{Pose, rot_zyx};
use crate::kinematics::{IkOptions, KinematicsError, Mdh, RobotModel, fk_all, solve_ik};
use crate::target::{BoardSpec, ImageSize};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand::seq::SliceRandom;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// The current estimates the plan is made with (nominal values at first).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Kinematics used for IK, collision checks and prediction.
    pub mdh: Mdh,
    /// `t_ee_cam`.
    pub t_ee_cam: Pose,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl Estimate {
    /// Nominal kinematics and the default D435-like camera under the gripper (the
    /// simulator's nominal mounting and data-sheet intrinsics for 1920x1080).
    pub fn nominal_d435(model: &RobotModel) -> Self {
        Self {
            mdh: model.nominal.clone(),
            t_ee_cam: Isometry3::from_parts(
                Translation3::new(0.0, 0.06, 0.04),
                UnitQuaternion::from_rotation_matrix(&rot_zyx(
                    0.0,
                    0.0,
                    -std::f64::consts::FRAC_PI_2,
                )),
            ),
            intrinsics: Intrinsics::pinhole(1385.0, 1385.0, 959.5, 539.5),
        }
    }
}

/// How the poses are chosen from the feasible candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Greedy D-optimal (see [`super::observability`]).
    Observability,
    /// Uniformly at random (the baseline).
    Random,
}

/// Tunables of the planner. Lengths in metres, angles in radians.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOptions {
    /// What a view must look like.
    pub view: ViewOptions,
    /// Distance kept from every joint limit, radians.
    pub joint_margin: f64,
    /// Required distance from the table, keep-out boxes and the board, metres.
    pub clearance: f64,
    /// Required distance between non-neighbouring robot capsules, metres.
    pub self_clearance: f64,
    /// The camera's volume in the camera frame (added to the flange's capsules).
    pub camera_volume: Capsule,
    /// Border around the outer corners counted as board for collisions, metres.
    pub board_border: f64,
    /// Thickness of the board (and its backing) behind its face, metres.
    pub board_thickness: f64,
    /// Largest joint change between configurations checked along a path, radians.
    pub path_resolution: f64,
    /// Feasible candidates gathered per requested pose before selecting.
    pub pool_factor: usize,
    /// Viewpoints tried at most per requested pose (plus a fixed 200).
    pub samples_per_pose: usize,
    /// Random IK seeds per viewpoint (besides the start, home and the last solution).
    pub random_seeds: usize,
    /// Iterations per IK seed.
    pub ik_iterations: usize,
    /// Selection rule.
    pub selection: Selection,
    /// Prior and noise of the observability score.
    pub prior: PriorOptions,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            view: ViewOptions::default(),
            joint_margin: 0.1,
            clearance: 0.02,
            self_clearance: 0.01,
            camera_volume: Capsule {
                a: [-0.045, 0.0, -0.015],
                b: [0.045, 0.0, -0.015],
                radius: 0.02,
            },
            board_border: 0.03,
            board_thickness: 0.01,
            path_resolution: 0.02,
            pool_factor: 4,
            samples_per_pose: 150,
            random_seeds: 1,
            ik_iterations: 150,
            selection: Selection::Observability,
            prior: PriorOptions::default(),
        }
    }
}

/// Everything the planner needs.
#[derive(Debug, Clone)]
pub struct PlanRequest {
    /// Robot model: joint limits and speeds (kinematics come from `estimate`).
    pub model: RobotModel,
    /// The robot's capsules.
    pub collision: CollisionModel,
    /// Current estimates.
    pub estimate: Estimate,
    /// Image size.
    pub image: ImageSize,
    /// Board geometry.
    pub board: BoardSpec,
    /// Estimated `t_base_board`.
    pub t_base_board: Pose,
    /// Table and keep-out boxes (the board is added by the planner).
    pub environment: Environment,
    /// Current joints; `None`: the model's home.
    pub start: Option<Vec<f64>>,
    /// Joints already captured at this placement (their information counts).
    pub captured: Vec<Vec<f64>>,
    /// Poses wanted.
    pub count: usize,
    /// Tunables.
    pub options: PlanOptions,
}

impl PlanRequest {
    /// A request for a built-in robot with nominal estimates, a D435-like camera, the
    /// simulator's 7x5 board of 30 mm squares and a table at z = 0.
    pub fn nominal(robot: &str, t_base_board: Pose, count: usize) -> Result<Self, PlanError> {
        let model = RobotModel::load(robot)?;
        let collision = CollisionModel::for_robot(&model, None)?;
        Ok(Self {
            estimate: Estimate::nominal_d435(&model),
            model,
            collision,
            image: ImageSize {
                width: 1920,
                height: 1080,
            },
            board: BoardSpec {
                cols: 7,
                rows: 5,
                square_mm: 30.0,
            },
            t_base_board,
            environment: Environment {
                table_z: Some(0.0),
                boxes: vec![],
            },
            start: None,
            captured: vec![],
            count,
            options: PlanOptions::default(),
        })
    }
}

/// A constraint a candidate can fail (names are stable: JSON and messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Constraint {
    /// Camera viewpoint below the table (plus clearance).
    ViewpointBelowTable,
    /// Camera viewpoint inside a keep-out box.
    ViewpointInObstacle,
    /// Camera-board distance.
    Distance,
    /// Angle between viewing ray and board normal.
    ViewAngle,
    /// Whole board in frame with the pixel margin.
    BoardInFrame,
    /// Minimum board size in pixels.
    BoardSize,
    /// IK within the joint limits and margin.
    Reach,
    /// Self collision.
    SelfCollision,
    /// Collision with the table, a keep-out box or the board.
    EnvironmentCollision,
    /// Collision-free joint-space path from the previous pose.
    Path,
    /// Spread of roll about the optical axis.
    RollSpread,
}

impl Constraint {
    /// Human name.
    pub fn describe(self) -> &'static str {
        match self {
            Constraint::ViewpointBelowTable => "camera viewpoint above the table",
            Constraint::ViewpointInObstacle => "camera viewpoint outside keep-out boxes",
            Constraint::Distance => "camera-board distance",
            Constraint::ViewAngle => "angle between viewing ray and board normal",
            Constraint::BoardInFrame => "whole board in frame with the pixel margin",
            Constraint::BoardSize => "minimum board size in pixels",
            Constraint::Reach => "reachability (IK within joint limits and margin)",
            Constraint::SelfCollision => "no self collision",
            Constraint::EnvironmentCollision => "no collision with table, boxes or board",
            Constraint::Path => "collision-free path from the previous pose",
            Constraint::RollSpread => "spread of roll about the optical axis",
        }
    }
}

/// How many candidates each constraint rejected.
pub type Rejections = BTreeMap<Constraint, usize>;

fn dominant(r: &Rejections) -> Constraint {
    r.iter()
        .max_by_key(|(_, n)| **n)
        .map(|(c, _)| *c)
        .unwrap_or(Constraint::Reach)
}

fn summary(r: &Rejections) -> String {
    let mut v: Vec<_> = r.iter().collect();
    v.sort_by(|a, b| b.1.cmp(a.1));
    v.iter()
        .map(|(c, n)| format!("{} {n}", c.describe()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Why no plan could be made.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Options that contradict each other or cannot hold.
    #[error("invalid planner option {option}: {reason}")]
    InvalidOption {
        /// The option (field name).
        option: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The robot model.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The collision model.
    #[error(transparent)]
    CollisionModel(#[from] CollisionModelError),
    /// Every admissible camera position is beyond the arm's reach.
    #[error(
        "board out of reach: the nearest admissible camera position is {nearest_m:.3} m from the shoulder, the arm reaches at most {reach_m:.3} m (constraint: {})",
        Constraint::Reach.describe()
    )]
    BoardOutOfReach {
        /// Nearest camera position to the shoulder, metres.
        nearest_m: f64,
        /// Upper bound of the camera's distance from the shoulder, metres.
        reach_m: f64,
    },
    /// The board centre is under the table top.
    #[error("board centre at z = {board_z_m:.3} m is below the table top at z = {table_z_m:.3} m")]
    BoardBelowTable {
        /// Board centre height, metres.
        board_z_m: f64,
        /// Table height, metres.
        table_z_m: f64,
    },
    /// All camera positions on the viewing cap are under the table (the board faces down).
    #[error(
        "every admissible camera position is below the table (board normal z = {normal_z:.2}; constraint: {})",
        Constraint::ViewpointBelowTable.describe()
    )]
    ViewsBelowTable {
        /// Vertical component of the board's outward normal.
        normal_z: f64,
    },
    /// The start configuration is not admissible.
    #[error("start configuration: {reason}")]
    BadStart {
        /// What is wrong.
        reason: String,
    },
    /// No candidate passed every constraint.
    #[error(
        "no feasible view found in {samples} sampled viewpoints; failing constraint: {} (rejections: {})",
        .dominant.describe(), summary(.rejections)
    )]
    NoFeasibleView {
        /// Viewpoints tried.
        samples: usize,
        /// The constraint that rejected most.
        dominant: Constraint,
        /// Rejections per constraint.
        rejections: Rejections,
    },
    /// Fewer feasible poses than requested.
    #[error(
        "only {found} of {requested} poses are feasible after {samples} sampled viewpoints; failing constraint: {} (rejections: {})",
        .dominant.describe(), summary(.rejections)
    )]
    TooFewViews {
        /// Poses asked for.
        requested: usize,
        /// Poses found.
        found: usize,
        /// Viewpoints tried.
        samples: usize,
        /// The constraint that rejected most.
        dominant: Constraint,
        /// Rejections per constraint.
        rejections: Rejections,
    },
}

/// One planned pose.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedPose {
    /// Joint targets, radians.
    pub joints: Vec<f64>,
    /// What the camera should see there (under the estimates).
    pub view: PredictedView,
    /// Observability gain when it was selected (log-det increase; 0 for random).
    pub information_gain: f64,
    /// Travel time from the previous pose (or the start), seconds.
    pub travel_s: f64,
    /// Whether to move through the start configuration first (the direct joint-space
    /// segment from the previous pose is blocked).
    pub via_start: bool,
}

/// Statistics of a planning run.
#[derive(Debug, Clone, Serialize)]
pub struct PlanStats {
    /// Viewpoints sampled.
    pub samples: usize,
    /// Feasible candidates gathered.
    pub candidates: usize,
    /// Rejections per constraint (path rejections included).
    pub rejections: Rejections,
    /// Joint-space segments checked while ordering.
    pub segments_checked: usize,
    /// Total travel time, seconds.
    pub travel_s: f64,
    /// Log-det gain of the whole plan over the prior (and captured poses).
    pub information_gain: f64,
    /// Wall time, milliseconds.
    pub elapsed_ms: f64,
}

/// A plan: poses in visiting order from `start`.
#[derive(Debug, Clone, Serialize)]
pub struct Plan {
    /// Robot name.
    pub robot: String,
    /// Start configuration, radians.
    pub start: Vec<f64>,
    /// Poses in visiting order.
    pub poses: Vec<PlannedPose>,
    /// Statistics.
    pub stats: PlanStats,
}

/// A feasible candidate.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// Joints, radians.
    pub joints: Vec<f64>,
    /// Predicted view.
    pub view: PredictedView,
}

/// Everything derived from a validated request.
pub struct Prepared<'a> {
    req: &'a PlanRequest,
    /// Collision checker with the board and camera added.
    pub checker: Checker,
    start: Vec<f64>,
    centre: Point3<f64>,
    normal: Vector3<f64>,
    ik: IkOptions,
}

impl Prepared<'_> {
    /// Whether a configuration is collision-free under the estimate.
    pub fn clear(&self, q: &[f64]) -> bool {
        self.contact(q).is_none()
    }
    fn contact(&self, q: &[f64]) -> Option<Contact> {
        match fk_all(&self.req.estimate.mdh, q) {
            Ok(frames) => self.checker.check(&frames),
            Err(_) => Some(Contact::Table {
                capsule: "invalid joints".into(),
                distance_m: f64::NAN,
            }),
        }
    }
}

fn invalid(option: &'static str, reason: String) -> PlanError {
    PlanError::InvalidOption { option, reason }
}

/// The board as an obstacle: a box over the corner area plus the border, extending
/// `thickness` behind the face.
pub fn board_box(
    board: &BoardSpec,
    t_base_board: &Pose,
    border: f64,
    thickness: f64,
) -> KeepOutBox {
    let s = board.square_mm * 1e-3;
    let w = board.cols.saturating_sub(1) as f64 * s;
    let h = board.rows.saturating_sub(1) as f64 * s;
    KeepOutBox {
        name: "board".into(),
        t_base_box: t_base_board * Isometry3::translation(w / 2.0, h / 2.0, thickness / 2.0),
        half_extents: Vector3::new(w / 2.0 + border, h / 2.0 + border, thickness / 2.0),
    }
}

/// Upper bound of the camera's distance from the shoulder (joint 2's frame origin).
fn reach_bound(mdh: &Mdh, t_ee_cam: &Pose) -> f64 {
    let arm: f64 = mdh
        .rows
        .iter()
        .enumerate()
        .skip(1)
        .map(|(i, r)| {
            if mdh.has_beta[i] && r.beta != 0.0 {
                r.a.abs() + r.d.abs()
            } else {
                r.a.hypot(r.d)
            }
        })
        .sum();
    arm + t_ee_cam.translation.vector.norm()
}

/// Validates a request and sets up the checker (fails fast on impossible requests).
pub fn prepare(req: &PlanRequest) -> Result<Prepared<'_>, PlanError> {
    let o = &req.options;
    let v = &o.view;
    if req.count == 0 {
        return Err(invalid(
            "count",
            "at least one pose must be requested".into(),
        ));
    }
    if !(v.min_distance > 0.0) || !v.max_distance.is_finite() {
        return Err(invalid(
            "view.min_distance",
            format!(
                "distances must be positive and finite (min {} m, max {} m)",
                v.min_distance, v.max_distance
            ),
        ));
    }
    if !(v.min_distance <= v.max_distance) {
        return Err(invalid(
            "view.min_distance",
            format!(
                "min distance {:.3} m exceeds max distance {:.3} m",
                v.min_distance, v.max_distance
            ),
        ));
    }
    if !(v.max_view_angle > 0.0 && v.max_view_angle < std::f64::consts::FRAC_PI_2) {
        return Err(invalid(
            "view.max_view_angle",
            format!(
                "must be in (0°, 90°), got {:.1}°",
                v.max_view_angle.to_degrees()
            ),
        ));
    }
    let (w, h) = (req.image.width as f64, req.image.height as f64);
    if !(v.image_margin_px >= 0.0 && 2.0 * v.image_margin_px < w.min(h)) {
        return Err(invalid(
            "view.image_margin_px",
            format!(
                "{} px leaves no room in a {}x{} image",
                v.image_margin_px, req.image.width, req.image.height
            ),
        ));
    }
    if !(v.roll_range >= 0.0) || !(v.min_roll_spread >= 0.0) {
        return Err(invalid(
            "view.roll_range",
            "roll range and spread must be non-negative".into(),
        ));
    }
    if req.count >= 2 && v.min_roll_spread > 2.0 * v.roll_range {
        return Err(invalid(
            "view.min_roll_spread",
            format!(
                "a roll spread of {:.0}° cannot come from rolls within ±{:.0}°",
                v.min_roll_spread.to_degrees(),
                v.roll_range.to_degrees()
            ),
        ));
    }
    if req.board.cols < 2 || req.board.rows < 2 || !(req.board.square_mm > 0.0) {
        return Err(invalid(
            "board",
            "needs at least 2x2 corners and a positive square size".into(),
        ));
    }
    req.estimate
        .intrinsics
        .validate()
        .map_err(|e| invalid("estimate.intrinsics", e.to_string()))?;
    let s = req.board.square_mm * 1e-3;
    let short = (req.board.cols.min(req.board.rows) - 1) as f64 * s;
    let long = (req.board.cols.max(req.board.rows) - 1) as f64 * s;
    let f = req.estimate.intrinsics.fx.max(req.estimate.intrinsics.fy);
    let largest_px = f * short / v.min_distance;
    if v.min_board_px > largest_px {
        return Err(invalid(
            "view.min_board_px",
            format!(
                "{:.0} px is more than the board's short edge can span even at the min distance {:.2} m ({largest_px:.0} px)",
                v.min_board_px, v.min_distance
            ),
        ));
    }
    let f_min = req.estimate.intrinsics.fx.min(req.estimate.intrinsics.fy);
    let smallest_long = f_min * long / v.max_distance;
    if smallest_long > w.min(h) - 2.0 * v.image_margin_px
        && smallest_long > w.max(h) - 2.0 * v.image_margin_px
    {
        return Err(invalid(
            "view.max_distance",
            format!(
                "the board ({long:.2} m) does not fit in the image with the margin even at the max distance {:.2} m",
                v.max_distance
            ),
        ));
    }
    let n = req.model.joints();
    if req.estimate.mdh.joints() != n {
        return Err(invalid(
            "estimate.mdh",
            format!("has {} joints, the robot {n}", req.estimate.mdh.joints()),
        ));
    }
    if req.collision.joints != n {
        return Err(invalid(
            "collision",
            format!(
                "made for {} joints, the robot has {n}",
                req.collision.joints
            ),
        ));
    }
    if let Some((i, l)) = req
        .model
        .limits
        .iter()
        .enumerate()
        .find(|(_, l)| !(2.0 * o.joint_margin < l.upper - l.lower) || !(o.joint_margin >= 0.0))
    {
        return Err(invalid(
            "joint_margin",
            format!(
                "a margin of {:.3} rad leaves no range for joint {} ({:.3}..{:.3} rad)",
                o.joint_margin,
                i + 1,
                l.lower,
                l.upper
            ),
        ));
    }
    if !(o.clearance >= 0.0) || !(o.self_clearance >= 0.0) || !(o.path_resolution > 0.0) {
        return Err(invalid(
            "clearance",
            "clearances must be non-negative and the path resolution positive".into(),
        ));
    }
    let (centre, normal) = board_centre_normal(&req.board, &req.t_base_board);
    if let Some(z) = req.environment.table_z
        && centre.z < z
    {
        return Err(PlanError::BoardBelowTable {
            board_z_m: centre.z,
            table_z_m: z,
        });
    }
    // Coarse sweep of the viewing cap: reach and table.
    let frame1 = fk_all(&req.estimate.mdh, &vec![0.0; n])?[0];
    let shoulder = Point3::from(frame1.translation.vector);
    let reach = reach_bound(&req.estimate.mdh, &req.estimate.t_ee_cam);
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), &normal).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let mut nearest = f64::INFINITY;
    let mut above = false;
    for i in 0..=8 {
        let theta = v.max_view_angle * i as f64 / 8.0;
        for j in 0..36 {
            let phi = std::f64::consts::TAU * j as f64 / 36.0;
            let dir = rot
                * Vector3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
            for k in 0..=4 {
                let d = v.min_distance + (v.max_distance - v.min_distance) * k as f64 / 4.0;
                let eye = centre + dir * d;
                nearest = nearest.min((eye - shoulder).norm());
                if req
                    .environment
                    .table_z
                    .is_none_or(|z| eye.z > z + o.clearance)
                {
                    above = true;
                }
            }
        }
    }
    if nearest > reach {
        return Err(PlanError::BoardOutOfReach {
            nearest_m: nearest,
            reach_m: reach,
        });
    }
    if !above {
        return Err(PlanError::ViewsBelowTable { normal_z: normal.z });
    }
    let mut env = req.environment.clone();
    env.boxes.push(board_box(
        &req.board,
        &req.t_base_board,
        o.board_border,
        o.board_thickness,
    ));
    let camera = o.camera_volume.transformed(&req.estimate.t_ee_cam);
    let checker = Checker::new(
        req.collision.clone().with_flange_capsule("camera", camera),
        env,
        o.clearance,
        o.self_clearance,
    );
    let start = req.start.clone().unwrap_or_else(|| req.model.home.clone());
    req.model.check_joints(&start)?;
    if !req.model.within_limits(&start, 0.0) {
        return Err(PlanError::BadStart {
            reason: "outside the joint limits".into(),
        });
    }
    let prepared = Prepared {
        req,
        checker,
        start,
        centre,
        normal,
        ik: IkOptions {
            max_iterations: o.ik_iterations,
            position_tolerance: 1e-6,
            rotation_tolerance: 1e-6,
            limit_margin: o.joint_margin,
            ..IkOptions::default()
        },
    };
    if let Some(c) = prepared.contact(&prepared.start) {
        return Err(PlanError::BadStart {
            reason: format!(
                "in collision: {}",
                serde_json::to_string(&c).unwrap_or_default()
            ),
        });
    }
    Ok(prepared)
}

/// Samples feasible candidates until `want` are found or the sample budget is spent.
/// Returns the candidates, samples used and rejections.
pub fn sample_candidates(
    p: &Prepared<'_>,
    want: usize,
    max_samples: usize,
    rng: &mut impl Rng,
) -> (Vec<Candidate>, usize, Rejections) {
    let req = p.req;
    let v = &req.options.view;
    let mut out: Vec<Candidate> = Vec::new();
    let mut rej = Rejections::new();
    let bx = req.t_base_board.rotation * Vector3::x();
    let by = req.t_base_board.rotation * Vector3::y();
    let t_cam_ee = req.estimate.t_ee_cam.inverse();
    let strata = 8usize;
    let mut samples = 0;
    while out.len() < want && samples < max_samples {
        samples += 1;
        let mut reject = |c: Constraint| *rej.entry(c).or_insert(0) += 1;
        let dist = if v.max_distance > v.min_distance {
            rng.random_range(v.min_distance..v.max_distance)
        } else {
            v.min_distance
        };
        let dir = random_in_cap(&p.normal, v.max_view_angle, rng);
        let eye = p.centre + dir * dist;
        if let Some(z) = req.environment.table_z
            && eye.z < z + req.options.clearance + req.options.camera_volume.radius
        {
            reject(Constraint::ViewpointBelowTable);
            continue;
        }
        if req
            .environment
            .boxes
            .iter()
            .any(|b| point_box_distance(&eye.coords, b) < req.options.clearance)
        {
            reject(Constraint::ViewpointInObstacle);
            continue;
        }
        let jitter = if v.aim_jitter > 0.0 {
            bx * rng.random_range(-v.aim_jitter..v.aim_jitter)
                + by * rng.random_range(-v.aim_jitter..v.aim_jitter)
        } else {
            Vector3::zeros()
        };
        // Stratified roll: the k-th sample lands in stratum k mod 8 of the range.
        let u = ((samples % strata) as f64 + rng.random_range(0.0..1.0)) / strata as f64;
        let roll = v.roll_range * (2.0 * u - 1.0);
        let Some(t_base_cam) = look_at(&eye, &(p.centre + jitter), &bx, &by, roll) else {
            reject(Constraint::ViewAngle);
            continue;
        };
        let view = match predict_view(
            &req.estimate.intrinsics,
            req.image,
            &req.board,
            &req.t_base_board,
            &t_base_cam,
            v,
        ) {
            Ok(view) => view,
            Err(f) => {
                reject(match f {
                    ViewFailure::NotInFrame => Constraint::BoardInFrame,
                    ViewFailure::TooSmall => Constraint::BoardSize,
                    ViewFailure::Distance => Constraint::Distance,
                    ViewFailure::Angle => Constraint::ViewAngle,
                });
                continue;
            }
        };
        let target = t_base_cam * t_cam_ee;
        let mut seeds = Vec::with_capacity(3 + req.options.random_seeds);
        if let Some(last) = out.last() {
            seeds.push(last.joints.clone());
        }
        seeds.push(p.start.clone());
        if req.model.home != p.start {
            seeds.push(req.model.home.clone());
        }
        for _ in 0..req.options.random_seeds {
            seeds.push(
                req.model
                    .limits
                    .iter()
                    .map(|l| {
                        let (mid, half) = (0.5 * (l.lower + l.upper), 0.5 * (l.upper - l.lower));
                        rng.random_range(mid - 0.7 * half..mid + 0.7 * half)
                    })
                    .collect(),
            );
        }
        let Ok(q) = solve_ik(&req.model, &req.estimate.mdh, &target, &seeds, &p.ik) else {
            reject(Constraint::Reach);
            continue;
        };
        if !req.model.within_limits(&q, req.options.joint_margin - 1e-9) {
            reject(Constraint::Reach);
            continue;
        }
        let q = wrap_near(&req.model, &q, &p.start, req.options.joint_margin);
        if let Some(c) = p.contact(&q) {
            reject(if c.is_self() {
                Constraint::SelfCollision
            } else {
                Constraint::EnvironmentCollision
            });
            continue;
        }
        let clear = |x: &[f64]| p.clear(x);
        if !segment_clear(&p.start, &q, req.options.path_resolution, &clear) {
            reject(Constraint::Path);
            continue;
        }
        out.push(Candidate { joints: q, view });
    }
    (out, samples, rej)
}

/// The same configuration with every joint moved by whole turns as near to `near` as
/// the limits (shrunk by `margin`) allow.
fn wrap_near(model: &RobotModel, q: &[f64], near: &[f64], margin: f64) -> Vec<f64> {
    let tau = std::f64::consts::TAU;
    q.iter()
        .zip(near)
        .zip(&model.limits)
        .map(|((&v, &n), l)| {
            let k = ((n - v) / tau).round();
            let moved = v + k * tau;
            if moved >= l.lower + margin && moved <= l.upper - margin {
                moved
            } else {
                v
            }
        })
        .collect()
}

fn roll_spread(rolls: impl Iterator<Item = f64>) -> f64 {
    let (lo, hi) = rolls.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
        (a.min(r), b.max(r))
    });
    if hi >= lo { hi - lo } else { 0.0 }
}

/// Picks `count` of the candidates (indices with gains) by the request's selection rule;
/// `infos` are the candidates' information matrices (observability only).
fn select(
    req: &PlanRequest,
    pool: &[Candidate],
    excluded: &[usize],
    infos: &[nalgebra::DMatrix<f64>],
    base: Option<&nalgebra::DMatrix<f64>>,
    rng: &mut impl Rng,
) -> Vec<(usize, f64)> {
    let count = req.count;
    let need = if count >= 2 {
        req.options.view.min_roll_spread
    } else {
        0.0
    };
    let admissible = |chosen: &[usize], c: usize| -> bool {
        if excluded.contains(&c) {
            return false;
        }
        if chosen.len() + 1 == count && need > 0.0 {
            let spread = roll_spread(chosen.iter().chain([&c]).map(|&i| pool[i].view.roll_rad));
            return spread >= need;
        }
        true
    };
    match req.options.selection {
        Selection::Observability => greedy_select(infos, base, count, &admissible),
        Selection::Random => {
            let mut idx: Vec<usize> = (0..pool.len()).collect();
            idx.shuffle(rng);
            let mut chosen: Vec<usize> = Vec::new();
            for &c in &idx {
                if chosen.len() < count && admissible(&chosen, c) {
                    chosen.push(c);
                }
            }
            chosen.into_iter().map(|c| (c, 0.0)).collect()
        }
    }
}

/// Plans `request.count` poses (see [`crate::planner`] for the algorithm).
pub fn plan(request: &PlanRequest, rng: &mut impl Rng) -> Result<Plan, PlanError> {
    let t0 = Instant::now();
    let p = prepare(request)?;
    let o = &request.options;
    let want = (request.count * o.pool_factor.max(1)).max(request.count + 4);
    let max_samples = o.samples_per_pose * request.count + 200;
    let (pool, samples, mut rejections) = sample_candidates(&p, want, max_samples, rng);
    if pool.is_empty() {
        return Err(PlanError::NoFeasibleView {
            samples,
            dominant: dominant(&rejections),
            rejections,
        });
    }
    if pool.len() < request.count {
        return Err(PlanError::TooFewViews {
            requested: request.count,
            found: pool.len(),
            samples,
            dominant: dominant(&rejections),
            rejections,
        });
    }
    let (infos, base) = if o.selection == Selection::Observability {
        let im = InformationModel::new(
            &request.model,
            &request.estimate.mdh,
            &request.estimate.t_ee_cam,
            &request.estimate.intrinsics,
            request.board,
            request.image,
            &request.t_base_board,
            &o.prior,
        );
        let views: Vec<_> = pool
            .iter()
            .map(|c| (c.joints.clone(), c.view.corners_px.clone()))
            .collect();
        let infos = im.information(&views);
        let captured: Vec<_> = request
            .captured
            .iter()
            .filter_map(|q| {
                let cam = crate::kinematics::fk(&request.estimate.mdh, q).ok()?
                    * request.estimate.t_ee_cam;
                let t_cam_board = cam.inverse() * request.t_base_board;
                let px = request
                    .board
                    .object_points()
                    .iter()
                    .map(|x| {
                        request
                            .estimate
                            .intrinsics
                            .project(&(t_cam_board * x).coords)
                            .ok()
                            .map(|v| [v.x, v.y])
                    })
                    .collect::<Option<Vec<_>>>()?;
                Some((q.clone(), px))
            })
            .collect();
        let base = if captured.is_empty() {
            None
        } else {
            im.information(&captured).into_iter().reduce(|a, b| a + b)
        };
        (infos, base)
    } else {
        (Vec::new(), None)
    };
    let mut excluded: Vec<usize> = Vec::new();
    let clear = |q: &[f64]| p.clear(q);
    let mut segments_checked = 0;
    loop {
        let chosen = select(request, &pool, &excluded, &infos, base.as_ref(), rng);
        if chosen.len() < request.count {
            let constraint = if excluded.is_empty() {
                Constraint::RollSpread
            } else {
                Constraint::Path
            };
            *rejections.entry(constraint).or_insert(0) += 1;
            return Err(PlanError::TooFewViews {
                requested: request.count,
                found: chosen.len(),
                samples,
                dominant: constraint,
                rejections,
            });
        }
        let joints: Vec<Vec<f64>> = chosen
            .iter()
            .map(|(c, _)| pool[*c].joints.clone())
            .collect();
        let tour = order_poses(
            &request.model.limits,
            &p.start,
            &joints,
            o.path_resolution,
            &clear,
        );
        segments_checked += tour.segments_checked;
        if !tour.dropped.is_empty() {
            for d in &tour.dropped {
                excluded.push(chosen[*d].0);
                *rejections.entry(Constraint::Path).or_insert(0) += 1;
            }
            continue;
        }
        let mut prev = p.start.clone();
        let mut poses = Vec::with_capacity(tour.order.len());
        for (&i, &via) in tour.order.iter().zip(&tour.via_start) {
            let (c, gain) = chosen[i];
            let cand = &pool[c];
            let lim = &request.model.limits;
            poses.push(PlannedPose {
                joints: cand.joints.clone(),
                view: cand.view.clone(),
                information_gain: gain,
                travel_s: if via {
                    travel_time(lim, &prev, &p.start) + travel_time(lim, &p.start, &cand.joints)
                } else {
                    travel_time(lim, &prev, &cand.joints)
                },
                via_start: via,
            });
            prev = cand.joints.clone();
        }
        let information_gain = chosen.iter().map(|c| c.1).sum();
        return Ok(Plan {
            robot: request.model.name.clone(),
            start: p.start.clone(),
            poses,
            stats: PlanStats {
                samples,
                candidates: pool.len(),
                rejections,
                segments_checked,
                travel_s: tour.travel_s,
                information_gain,
                elapsed_ms: t0.elapsed().as_secs_f64() * 1e3,
            },
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::collision::Contact;
    use crate::planner::experiment::request_for_world;
    use crate::planner::observability::log_det;
    use crate::planner::path::segment_clear;
    use crate::sim::{World, WorldOptions};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn flat_board(x: f64, y: f64, z: f64) -> Pose {
        crate::planner::cli::parse_placement(
            &format!("{x},{y},{z}"),
            &BoardSpec {
                cols: 7,
                rows: 5,
                square_mm: 30.0,
            },
        )
        .unwrap()
    }

    /// The acceptance test: over many simulated cells, every planned pose is clear of
    /// collisions and sees the whole board under the TRUE kinematics, hand-eye and
    /// intrinsics, and every move between poses is clear.
    #[test]
    fn planned_poses_are_safe_and_see_the_board_in_simulation() {
        let mut checked = 0;
        for robot in ["panda", "ur5e", "ur10e"] {
            for seed in 0..8u64 {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
                let world = World::new(
                    &WorldOptions {
                        robot: robot.into(),
                        placements: 2,
                        ..WorldOptions::default()
                    },
                    &mut rng,
                )
                .unwrap();
                for placement in 0..2 {
                    let mut req = request_for_world(&world, placement, 6).unwrap();
                    // A fixture next to the board the arm must keep out of.
                    let (centre, _) = board_centre_normal(&req.board, &req.t_base_board);
                    req.environment.boxes.push(KeepOutBox {
                        name: "fixture".into(),
                        t_base_box: Isometry3::translation(centre.x, centre.y + 0.3, 0.1),
                        half_extents: Vector3::new(0.08, 0.05, 0.1),
                    });
                    let plan = plan(&req, &mut rng).unwrap_or_else(|e| {
                        panic!("{robot} seed {seed} placement {placement}: {e}")
                    });
                    assert_eq!(plan.poses.len(), 6);
                    // The truth: true kinematics and camera mount, no clearance.
                    let mut env = req.environment.clone();
                    env.boxes
                        .push(board_box(&req.board, &world.boards[placement], 0.0, 0.005));
                    let camera = req.options.camera_volume.transformed(&world.t_ee_cam);
                    let truth = Checker::new(
                        req.collision.clone().with_flange_capsule("camera", camera),
                        env,
                        0.0,
                        0.0,
                    );
                    let clear =
                        |q: &[f64]| truth.check(&fk_all(&world.true_mdh, q).unwrap()).is_none();
                    let (w, h) = (world.image.width as f64, world.image.height as f64);
                    let mut prev = plan.start.clone();
                    for pose in &plan.poses {
                        let q = &pose.joints;
                        assert!(
                            world
                                .model
                                .within_limits(q, req.options.joint_margin - 1e-9)
                        );
                        let contact: Option<Contact> =
                            truth.check(&fk_all(&world.true_mdh, q).unwrap());
                        assert!(contact.is_none(), "{robot} seed {seed}: {contact:?}");
                        let px = world
                            .project_corners(q, placement)
                            .unwrap()
                            .expect("board in front");
                        assert!(
                            px.iter().all(|p| p[0] >= 0.0
                                && p[0] <= w - 1.0
                                && p[1] >= 0.0
                                && p[1] <= h - 1.0),
                            "{robot} seed {seed}: a true corner leaves the image"
                        );
                        // The prediction is near the truth (estimates err by mm and 1°;
                        // the pixel margin absorbs it).
                        let worst = px
                            .iter()
                            .zip(&pose.view.corners_px)
                            .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                            .fold(0.0, f64::max);
                        assert!(worst < 100.0, "prediction off by {worst:.1} px");
                        let v = &pose.view;
                        assert!(v.distance_m >= 0.3 && v.distance_m <= 1.0);
                        assert!(v.view_angle_rad <= 45f64.to_radians() + 1e-9);
                        let res = req.options.path_resolution;
                        if pose.via_start {
                            assert!(segment_clear(&prev, &plan.start, res, &clear));
                            assert!(segment_clear(&plan.start, q, res, &clear));
                        } else {
                            assert!(
                                segment_clear(&prev, q, res, &clear),
                                "{robot} seed {seed}: path"
                            );
                        }
                        prev = q.clone();
                        checked += 1;
                    }
                    let rolls: Vec<f64> = plan.poses.iter().map(|p| p.view.roll_rad).collect();
                    assert!(
                        roll_spread(rolls.into_iter()) >= req.options.view.min_roll_spread - 1e-9
                    );
                }
            }
        }
        assert_eq!(checked, 3 * 8 * 2 * 6);
    }

    #[test]
    fn impossible_requests_name_the_constraint() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let ok = PlanRequest::nominal("panda", flat_board(0.5, 0.0, 0.0), 5).unwrap();
        // Contradictory limits.
        let mut r = ok.clone();
        r.options.view.min_distance = 1.2;
        let e = plan(&r, &mut rng).unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::InvalidOption {
                    option: "view.min_distance",
                    ..
                }
            ),
            "{e}"
        );
        let mut r = ok.clone();
        r.options.view.min_board_px = 5000.0;
        assert!(matches!(
            plan(&r, &mut rng).unwrap_err(),
            PlanError::InvalidOption {
                option: "view.min_board_px",
                ..
            }
        ));
        let mut r = ok.clone();
        r.options.view.max_view_angle = 100f64.to_radians();
        assert!(matches!(
            plan(&r, &mut rng).unwrap_err(),
            PlanError::InvalidOption {
                option: "view.max_view_angle",
                ..
            }
        ));
        let mut r = ok.clone();
        r.options.joint_margin = 2.0;
        assert!(matches!(
            plan(&r, &mut rng).unwrap_err(),
            PlanError::InvalidOption {
                option: "joint_margin",
                ..
            }
        ));
        let mut r = ok.clone();
        r.count = 0;
        assert!(matches!(
            plan(&r, &mut rng).unwrap_err(),
            PlanError::InvalidOption {
                option: "count",
                ..
            }
        ));
        // Out of reach.
        let r = PlanRequest::nominal("panda", flat_board(2.5, 0.0, 0.0), 5).unwrap();
        let e = plan(&r, &mut rng).unwrap_err();
        assert!(matches!(e, PlanError::BoardOutOfReach { .. }), "{e}");
        assert!(e.to_string().contains("board out of reach"), "{e}");
        // Behind the robot, facing away from it, against a wall-like keep-out box at its
        // back: no viewpoint survives; the error names the constraint that failed most.
        let away = Isometry3::from_parts(
            Translation3::new(-0.55, 0.12, 0.3),
            UnitQuaternion::from_rotation_matrix(&rot_zyx(0.0, std::f64::consts::FRAC_PI_2, 0.0)),
        );
        let mut r = PlanRequest::nominal("panda", away, 5).unwrap();
        r.environment.boxes.push(KeepOutBox {
            name: "wall".into(),
            t_base_box: Isometry3::translation(-1.2, 0.0, 1.0),
            half_extents: Vector3::new(0.6, 2.0, 1.0),
        });
        let e = plan(&r, &mut rng).unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::NoFeasibleView {
                    dominant: Constraint::ViewpointInObstacle,
                    ..
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string()
                .contains("failing constraint: camera viewpoint outside keep-out boxes"),
            "{e}"
        );
        // Face down on the table: every viewpoint is under it.
        let down = Isometry3::translation(0.4, 0.0, 0.01);
        let e = plan(&PlanRequest::nominal("panda", down, 5).unwrap(), &mut rng).unwrap_err();
        assert!(matches!(e, PlanError::ViewsBelowTable { .. }), "{e}");
        let e = plan(
            &PlanRequest::nominal("panda", flat_board(0.4, 0.0, -0.2), 5).unwrap(),
            &mut rng,
        )
        .unwrap_err();
        assert!(matches!(e, PlanError::BoardBelowTable { .. }), "{e}");
        // A start inside the table.
        let mut r = ok.clone();
        r.start = Some(vec![0.0, 1.7, 0.0, -0.1, 0.0, 1.6, 0.0]);
        assert!(matches!(
            plan(&r, &mut rng).unwrap_err(),
            PlanError::BadStart { .. }
        ));
        // More poses than the sampling budget (200 viewpoints) can find.
        let mut r = ok.clone();
        r.count = 150;
        r.options.samples_per_pose = 0;
        let e = plan(&r, &mut rng).unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::TooFewViews {
                    requested: 150,
                    samples: 200,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("failing constraint: "), "{e}");
    }

    #[test]
    fn observability_beats_random_and_plans_repeat() {
        let req = PlanRequest::nominal("panda", flat_board(0.45, -0.1, 0.05), 8).unwrap();
        let a = plan(&req, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
        let b = plan(&req, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
        let joints = |p: &Plan| p.poses.iter().map(|x| x.joints.clone()).collect::<Vec<_>>();
        assert_eq!(joints(&a), joints(&b), "same seed, same plan");
        let mut rr = req.clone();
        rr.options.selection = Selection::Random;
        let r = plan(&rr, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
        let im = InformationModel::new(
            &req.model,
            &req.estimate.mdh,
            &req.estimate.t_ee_cam,
            &req.estimate.intrinsics,
            req.board,
            req.image,
            &req.t_base_board,
            &req.options.prior,
        );
        let score = |p: &Plan| {
            let views: Vec<_> = p
                .poses
                .iter()
                .map(|x| (x.joints.clone(), x.view.corners_px.clone()))
                .collect();
            let n = im.dim();
            let total = im
                .information(&views)
                .into_iter()
                .fold(nalgebra::DMatrix::identity(n, n), |acc, m| acc + m);
            log_det(&total).unwrap()
        };
        let (so, sr) = (score(&a), score(&r));
        assert!(
            (so - a.stats.information_gain).abs() < 1e-6 * so.abs().max(1.0),
            "{so} vs {}",
            a.stats.information_gain
        );
        assert!(so > sr, "observability {so} vs random {sr}");
        // Travel: the tour is no longer than visiting in selection order.
        let lim = &req.model.limits;
        let mut by_gain = a.poses.clone();
        by_gain.sort_by(|x, y| y.information_gain.total_cmp(&x.information_gain));
        let mut prev = a.start.clone();
        let mut naive = 0.0;
        for p in &by_gain {
            naive += travel_time(lim, &prev, &p.joints);
            prev = p.joints.clone();
        }
        assert!(
            a.stats.travel_s <= naive + 1e-9,
            "{} vs {naive}",
            a.stats.travel_s
        );
    }
}
