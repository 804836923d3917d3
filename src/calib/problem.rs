//! Observations and the maximum-likelihood (bundle adjustment) residual.
//!
//! Residual of corner k of observation o at placement p:
//! `r = π(K, dist, t_ee_cam⁻¹ · t_base_ee(q; θ)⁻¹ · t_base_board[p] · X_k) − x_k` (pixels).
//! Its exact Jacobian is assembled from the spatial twists of the kinematic chain
//! (see [`crate::kinematics`]), the box-plus derivatives of the pose blocks and the
//! projection Jacobians of [`crate::camera_model`]; a unit test checks every column
//! against central finite differences.
//!
//! About 700 lines of code; the rest of the file is its unit tests.

use super::lm::Linearization;
use super::state::{Layout, State};
use crate::camera_model::Intrinsics;
use crate::geometry::Pose;
use crate::geometry::skew;
use crate::kinematics::gravity::{Payload, deflection, gravity_torques};
use crate::kinematics::{ParamKind, RobotModel, fk, fk_with_jacobians};
use crate::target::{BoardSpec, ImageSize};
use nalgebra::{
    DMatrix, DVector, Matrix3, Matrix6, Point3, SMatrix, SVector, Vector2, Vector3, Vector6,
};
use rayon::prelude::*;
use std::sync::Arc;

/// Training or held-out test capture.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Used by solvers.
    Train,
    /// Held out for evaluation.
    Test,
}

/// A capture that was left out, with the reason.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Skipped {
    /// Capture id.
    pub id: String,
    /// Why.
    pub reason: String,
}

/// One capture as the solver sees it.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Capture id.
    pub id: String,
    /// Placement index.
    pub placement: usize,
    /// Train or test.
    pub split: Split,
    /// Joint angles (radians), if known.
    pub joints: Option<Vec<f64>>,
    /// Controller-reported `t_base_ee`, for datasets without joints.
    pub flange_pose: Option<Pose>,
    /// Detected corners, OpenCV order, pixels.
    pub corners: Vec<[f64; 2]>,
    /// Aligned depth image (millimetres, 0 = no data), for the RGB-D method.
    pub depth: Option<Arc<DepthImage>>,
    /// Whether the corner order was reversed to match the placement's board frame.
    pub reversed: bool,
}

/// A calibration problem: the cell and its observations.
#[derive(Debug, Clone)]
pub struct Problem {
    /// Robot model (nominal kinematics, limits).
    pub model: RobotModel,
    /// Board geometry.
    pub board: BoardSpec,
    /// Image size.
    pub image: ImageSize,
    /// All usable captures (train and test).
    pub observations: Vec<Observation>,
    /// Number of placements.
    pub placements: usize,
    /// Board points in OpenCV order, metres.
    pub object_points: Vec<Point3<f64>>,
    /// Laser-tracker measurements, where the dataset has `tracker.csv`.
    pub tracker: Vec<TrackerMeasurement>,
    /// What the arm carries on its flange (the dataset's `"payload"`; none declared is
    /// a zero payload), for the gravity torques of the compliance model.
    pub payload: Payload,
}

/// A 16-bit depth image in millimetres aligned to the colour image.
pub type DepthImage = image::ImageBuffer<image::Luma<u16>, Vec<u16>>;

/// One laser-tracker measurement: joints and the marker position in the tracker frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerMeasurement {
    /// Joint angles, radians.
    pub joints: Vec<f64>,
    /// Marker position in the tracker frame, metres.
    pub position: Vector3<f64>,
}

impl Problem {
    /// Indices of the training observations.
    pub fn train(&self) -> Vec<usize> {
        self.observations
            .iter()
            .enumerate()
            .filter(|(_, o)| o.split == Split::Train)
            .map(|(i, _)| i)
            .collect()
    }
    /// Indices of the test observations.
    pub fn test(&self) -> Vec<usize> {
        self.observations
            .iter()
            .enumerate()
            .filter(|(_, o)| o.split == Split::Test)
            .map(|(i, _)| i)
            .collect()
    }
    /// Whether every observation has joint angles (needed to calibrate kinematics).
    pub fn has_joints(&self) -> bool {
        self.observations.iter().all(|o| o.joints.is_some())
    }
    /// `t_base_ee` of an observation under the kinematics (and joint compliance) of
    /// `state`.
    pub fn t_base_ee(&self, state: &State, o: usize) -> Pose {
        let obs = &self.observations[o];
        match (&obs.joints, &obs.flange_pose) {
            (Some(q), _) => fk(&state.mdh, &self.deflected_joints(q, &state.compliance))
                .unwrap_or_else(|_| Pose::identity()),
            (None, Some(p)) => *p,
            (None, None) => Pose::identity(),
        }
    }

    /// Static gravity torques at observation `o`'s reported joints (Nm, one per joint),
    /// from the model's link inertials and [`Problem::payload`], on the *nominal*
    /// kinematics: a fixed function of the reported joints, so the compliance model
    /// `q + c ⊙ τ(q)` is linear in the compliances `c` and its Jacobian exact. `None`
    /// without joints or without link inertials in the model.
    pub fn gravity_torques(&self, o: usize) -> Option<Vec<f64>> {
        self.gravity_torques_at(self.observations[o].joints.as_ref()?)
    }

    /// [`Problem::gravity_torques`] at any reported joints `q` (radians).
    pub fn gravity_torques_at(&self, q: &[f64]) -> Option<Vec<f64>> {
        let links = self.model.inertials.as_ref()?;
        gravity_torques(&self.model.nominal, links, q, &self.payload).ok()
    }

    /// The joints the arm really stands at under compliance `c` (rad/Nm per joint;
    /// empty is a rigid arm) where its encoders read `q`: `q + c ⊙ τ(q)`.
    pub fn deflected_joints(&self, q: &[f64], compliance: &[f64]) -> Vec<f64> {
        if compliance.iter().all(|c| *c == 0.0) {
            return q.to_vec();
        }
        match self.gravity_torques_at(q) {
            Some(tau) => q
                .iter()
                .zip(deflection(compliance, &tau))
                .map(|(q, d)| q + d)
                .collect(),
            None => q.to_vec(),
        }
    }

    /// `t_base_ee` at reported joints `q` under the kinematics and compliance of
    /// `state` and, with `jacobian`, the spatial twist (base frame, `(ω, v)`) it gets
    /// from a unit step of each free kinematic and compliance column of `layout`, as
    /// `(column, twist)`. A compliance moves joint j by `τ_j` per unit, as its zero
    /// offset `theta` moves it by one, so its twist is that of `theta` times `τ_j`.
    pub fn flange_and_twists(
        &self,
        state: &State,
        layout: &Layout,
        q: &[f64],
        jacobian: bool,
    ) -> Option<FlangeAndTwists> {
        // The torques once: for the deflection and for the compliance columns.
        let columns_wanted = jacobian && layout.compliance_cols.iter().any(Option::is_some);
        let tau = if columns_wanted || state.compliance.iter().any(|c| *c != 0.0) {
            self.gravity_torques_at(q)
        } else {
            None
        };
        let q_arm: Vec<f64> = match &tau {
            Some(t) => q
                .iter()
                .zip(deflection(&state.compliance, t))
                .map(|(q, d)| q + d)
                .collect(),
            None => q.to_vec(),
        };
        if !jacobian {
            return Some((fk(&state.mdh, &q_arm).ok()?, Vec::new()));
        }
        let chain = fk_with_jacobians(&state.mdh, &q_arm).ok()?;
        let mut columns: Vec<(usize, Vector6<f64>)> = layout
            .kin_cols
            .iter()
            .zip(&chain.params)
            .filter_map(|(c, t)| Some(((*c)?, *t)))
            .collect();
        if columns_wanted && let Some(tau) = &tau {
            for (j, c) in layout.compliance_cols.iter().enumerate() {
                let theta = layout
                    .kin_params
                    .iter()
                    .position(|p| *p == (j, ParamKind::Theta))
                    .and_then(|i| chain.params.get(i));
                if let (Some(c), Some(t), Some(tau)) = (c, theta, tau.get(j)) {
                    columns.push((*c, *t * *tau));
                }
            }
        }
        Some((chain.t_base_ee, columns))
    }
}

/// What [`Problem::flange_and_twists`] returns: `t_base_ee` and, per free kinematic or
/// compliance column, `(column, spatial twist)` (base frame, `(ω, v)`).
pub type FlangeAndTwists = (Pose, Vec<(usize, Vector6<f64>)>);

/// Robust loss on the squared pixel residual of a corner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind", content = "scale_px")]
pub enum Loss {
    /// Plain least squares.
    None,
    /// Huber with threshold (px).
    Huber(f64),
    /// Cauchy with scale (px).
    Cauchy(f64),
}

impl Loss {
    /// `(ρ(s), ρ'(s))` for `s = |r|²`.
    pub fn eval(&self, s: f64) -> (f64, f64) {
        match *self {
            Loss::None => (s, 1.0),
            Loss::Huber(d) => {
                if s <= d * d {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * d * r - d * d, d / r)
                }
            }
            Loss::Cauchy(c) => {
                let c2 = c * c;
                (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
            }
        }
    }
}

/// Residuals of one evaluation: per observation, per corner (pixels); `None` where a
/// corner is masked out or behind the camera.
pub type Residuals = Vec<Vec<Option<Vector2<f64>>>>;

/// Bundle-adjustment evaluation over the given observations; `mask[o][k]` excludes
/// corners. With `jacobian` it returns normal equations, otherwise only the cost.
/// Robot poses are taken as exact (no pose-error prior): [`ba_evaluate_with`] with
/// `None`.
pub fn ba_evaluate(
    problem: &Problem,
    obs: &[usize],
    state: &State,
    layout: &Layout,
    loss: Loss,
    mask: &[Vec<bool>],
    jacobian: bool,
) -> (Linearization, Residuals) {
    let e = ba_evaluate_with(problem, obs, state, layout, loss, mask, jacobian, None);
    (e.lin, e.residuals)
}

/// One evaluation of the bundle-adjustment objective.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Normal equations of the global parameters (the pose errors eliminated) and the
    /// whole cost, pixel part plus pose-error prior.
    pub lin: Linearization,
    /// Pixel residuals per observation and corner.
    pub residuals: Residuals,
    /// The pose-error prior's part of the cost, `½ Σ ξᵀ P ξ`.
    pub prior_cost: f64,
    /// Per observation with a pose error (and a Jacobian): what back-substitution and
    /// the noise estimate need.
    pub schur: Vec<ObsSchur>,
}

/// The eliminated pose-error block of one observation at a linearisation: the local
/// system is `[A_ll A_lξ; A_ξl H] [δ_l; δξ] = −[b_l; g]`, so `δξ = −H⁻¹ (g + A_ξl δ_l)`.
#[derive(Debug, Clone)]
pub struct ObsSchur {
    /// Observation index.
    pub observation: usize,
    /// `H⁻¹ = (A_ξξ + P)⁻¹`.
    pub h_inv: Matrix6<f64>,
    /// `A_ξl` in the reduced space (6 x 27).
    a_xr: SMatrix<f64, 6, RED>,
    /// `g = A_ξ r + P ξ` (gradient of the cost in ξ).
    pub g: Vector6<f64>,
    /// Free kinematic columns with their twists, and direct columns with their reduced
    /// index, to map a global step into the reduced space.
    kin: Vec<(usize, Vector6<f64>)>,
    direct: Vec<(usize, usize)>,
}

impl ObsSchur {
    /// Reduced-space image of a global step.
    fn reduced(&self, delta: &DVector<f64>) -> SVector<f64, RED> {
        let mut d = SVector::<f64, RED>::zeros();
        for (c, t) in &self.kin {
            let x = delta[*c];
            for i in 0..6 {
                d[i] += t[i] * x;
            }
        }
        for (c, r) in &self.direct {
            d[*r] += delta[*c];
        }
        d
    }
    /// The pose-error step that goes with a global step `delta` (Gauss-Newton in ξ
    /// given the global step).
    pub fn step(&self, delta: &DVector<f64>) -> Vector6<f64> {
        -(self.h_inv * (self.g + self.a_xr * self.reduced(delta)))
    }
    /// `A_ξl` over the layout's free columns (6 x n_free), for covariances.
    pub fn coupling(&self, n_free: usize) -> DMatrix<f64> {
        let mut out = DMatrix::zeros(6, n_free);
        for (c, t) in &self.kin {
            let col = self.a_xr.fixed_view::<6, 6>(0, 0) * t;
            for i in 0..6 {
                out[(i, *c)] += col[i];
            }
        }
        for (c, r) in &self.direct {
            for i in 0..6 {
                out[(i, *c)] += self.a_xr[(i, *r)];
            }
        }
        out
    }
}

/// [`ba_evaluate`] with an optional pose-error prior `P = σ_px² Σ_robot⁻¹`
/// ([`super::pose_error::prior_weight`]): observations whose state carries a pose
/// error then add `½ ξᵀ P ξ` to the cost, and with `jacobian` their error is
/// eliminated from the normal equations by a 6x6 Schur complement per observation.
#[allow(clippy::too_many_arguments)]
pub fn ba_evaluate_with(
    problem: &Problem,
    obs: &[usize],
    state: &State,
    layout: &Layout,
    loss: Loss,
    mask: &[Vec<bool>],
    jacobian: bool,
    prior: Option<&Matrix6<f64>>,
) -> Evaluation {
    let n = layout.n_free;
    let parts: Vec<ObsPart> = obs
        .par_iter()
        .map(|&o| ba_observation(problem, o, state, layout, loss, &mask[o], jacobian, prior))
        .collect();
    let mut jtj = DMatrix::zeros(if jacobian { n } else { 0 }, if jacobian { n } else { 0 });
    let mut jtr = DVector::zeros(if jacobian { n } else { 0 });
    let mut cost = 0.0;
    let mut prior_cost = 0.0;
    let mut residuals = vec![Vec::new(); problem.observations.len()];
    let mut schur = Vec::new();
    for (&o, part) in obs.iter().zip(parts) {
        cost += part.cost;
        prior_cost += part.prior_cost;
        if let Some((cols, a, b)) = part.normal {
            for (i, &ci) in cols.iter().enumerate() {
                jtr[ci] += b[i];
                for (j, &cj) in cols.iter().enumerate() {
                    jtj[(ci, cj)] += a[(i, j)];
                }
            }
        }
        if let Some(s) = part.schur {
            schur.push(s);
        }
        residuals[o] = part.residuals;
    }
    Evaluation {
        lin: Linearization {
            jtj,
            jtr,
            cost: cost + prior_cost,
        },
        residuals,
        prior_cost,
        schur,
    }
}

/// What one observation adds to an evaluation.
struct ObsPart {
    /// Pixel part of the (robust) cost.
    cost: f64,
    /// Pose-error prior part of the cost.
    prior_cost: f64,
    /// Local columns and their normal equations (pose error eliminated).
    normal: Option<(Vec<usize>, DMatrix<f64>, DVector<f64>)>,
    residuals: Vec<Option<Vector2<f64>>>,
    schur: Option<ObsSchur>,
}

/// Size of the reduced per-corner parameter space. A corner's pixel depends on the free
/// columns only through 27 numbers: the spatial twist of `t_base_ee` (ω, v), the
/// hand-eye rotation and translation, the board rotation and translation (box-plus
/// increments) and the 9 intrinsics. Every free column is a fixed linear map of these
/// (a kinematic column is its twist, every other column picks one of them), so the
/// normal equations are accumulated per corner in this 27-dimensional space and
/// mapped to the layout's columns once per observation: about 2.5x fewer operations
/// than accumulating over all ~50 columns an observation touches, in fixed-size
/// arrays the compiler vectorises.
const RED: usize = 27;
/// Offsets of the blocks in the reduced space.
const RED_HAND_EYE: usize = 6;
const RED_BOARD: usize = 12;
const RED_INTRINSICS: usize = 18;
/// `d pixel / d reduced` of one corner.
type ReducedRow = SMatrix<f64, 2, RED>;

/// Per-observation quantities shared by all its corners.
struct ObsFrame {
    /// Free kinematic columns with their spatial twists `(ω, v)` of `t_base_ee`.
    kin: Vec<(usize, Vector6<f64>)>,
    /// Free hand-eye, board and intrinsic columns with their reduced index.
    direct: Vec<(usize, usize)>,
    r_ec_t: Matrix3<f64>,
    chain: Matrix3<f64>,
    t_ec: Vector3<f64>,
    t_ee_base: Pose,
    board: Pose,
    /// With a pose error: `ξ` and the map from `δξ` to the spatial twist of the
    /// (perturbed) flange pose.
    pose_error: Option<(Vector6<f64>, Matrix6<f64>)>,
}

impl ObsFrame {
    /// Number of free columns the observation touches.
    fn width(&self) -> usize {
        self.kin.len() + self.direct.len()
    }
    /// Layout column of local index `i` (kinematic columns first).
    fn column(&self, i: usize) -> usize {
        match self.kin.get(i) {
            Some((c, _)) => *c,
            None => self.direct[i - self.kin.len()].0,
        }
    }
}

fn obs_frame(
    problem: &Problem,
    o: usize,
    state: &State,
    layout: &Layout,
    jacobian: bool,
) -> Option<ObsFrame> {
    let ob = &problem.observations[o];
    let p = ob.placement;
    let (t_base_ee, kin) = match (&ob.joints, &ob.flange_pose) {
        (Some(q), _) => problem.flange_and_twists(state, layout, q, jacobian)?,
        (None, Some(f)) => (*f, Vec::new()),
        (None, None) => return None,
    };
    // The flange pose with the observation's pose error, where the state has one. The
    // kinematic twists are left perturbations of fk(q), so they apply unchanged to
    // fk(q)·E(ξ).
    let (t_base_ee, pose_error) = match state.pose_errors.get(o) {
        Some(xi) => {
            let (t, m) = super::pose_error::perturbed_pose(&t_base_ee, xi);
            (t, Some((*xi, m)))
        }
        None => (t_base_ee, None),
    };
    let mut direct = Vec::new();
    if jacobian {
        for k in 0..6 {
            if let Some(c) = layout.he_cols[k] {
                direct.push((c, RED_HAND_EYE + k));
            }
            if let Some(c) = layout.board_cols[p][k] {
                direct.push((c, RED_BOARD + k));
            }
        }
        for k in 0..9 {
            if let Some(c) = layout.intr_cols[k] {
                direct.push((c, RED_INTRINSICS + k));
            }
        }
    }
    let r_be_t = t_base_ee
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .transpose();
    let r_ec_t = state
        .t_ee_cam
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .transpose();
    Some(ObsFrame {
        kin,
        direct,
        r_ec_t,
        chain: r_ec_t * r_be_t,
        t_ec: state.t_ee_cam.translation.vector,
        t_ee_base: t_base_ee.inverse(),
        board: state.boards[p],
        pose_error,
    })
}

/// Residual of one corner and, if `jred` is given, its Jacobian in the reduced space.
/// `None` if the point is behind the camera.
fn corner_terms(
    f: &ObsFrame,
    k: &Intrinsics,
    x: &Point3<f64>,
    obs_px: &[f64; 2],
    jred: Option<&mut ReducedRow>,
) -> Option<Vector2<f64>> {
    let rx = f.board.rotation * x.coords;
    let p_base = rx + f.board.translation.vector;
    let p_ee = f.t_ee_base * Point3::from(p_base);
    let y = p_ee.coords - f.t_ec;
    let p_cam = f.r_ec_t * y;
    let proj = k.project_with_jacobians(&p_cam).ok()?;
    let r = proj.pixel - Vector2::new(obs_px[0], obs_px[1]);
    if let Some(j) = jred {
        // p_cam = R_ec⁻¹ (R_be⁻¹ (R_b X + t_b - t_be) - t_ec); perturbations:
        // t_base_ee by a spatial twist (ω, v): δp_cam = -chain (ω × p_base + v);
        // hand-eye rotation δθ (right): δp_cam = R_ec⁻¹ (y × δθ), translation: -R_ec⁻¹ δt;
        // board rotation δφ (left): δp_cam = chain (δφ × R_b X), translation: chain δt.
        let d_chain = proj.d_point * f.chain;
        let d_ec = proj.d_point * f.r_ec_t;
        j.fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(d_chain * skew(&p_base)));
        j.fixed_view_mut::<2, 3>(0, 3).copy_from(&(-d_chain));
        j.fixed_view_mut::<2, 3>(0, RED_HAND_EYE)
            .copy_from(&(d_ec * skew(&y)));
        j.fixed_view_mut::<2, 3>(0, RED_HAND_EYE + 3)
            .copy_from(&(-d_ec));
        j.fixed_view_mut::<2, 3>(0, RED_BOARD)
            .copy_from(&(-(d_chain * skew(&rx))));
        j.fixed_view_mut::<2, 3>(0, RED_BOARD + 3)
            .copy_from(&d_chain);
        j.fixed_view_mut::<2, 9>(0, RED_INTRINSICS)
            .copy_from(&proj.d_intrinsics);
    }
    Some(r)
}

/// Maps reduced normal equations (`a` symmetric, 27 x 27; `b`) of one observation to
/// its local columns ([`ObsFrame::column`] order).
fn local_normal_equations(
    f: &ObsFrame,
    a: &SMatrix<f64, RED, RED>,
    b: &SVector<f64, RED>,
) -> (DMatrix<f64>, DVector<f64>) {
    let (nk, m) = (f.kin.len(), f.width());
    // Kinematic columns: J_c = J_twist t_c, so (JᵀJ)_cd = t_cᵀ A_tt t_d, (JᵀJ)_ce = t_cᵀ A_te.
    let a_tt = a.fixed_view::<6, 6>(0, 0);
    let a_tt_t: Vec<Vector6<f64>> = f.kin.iter().map(|(_, t)| a_tt * t).collect();
    let mut out = DMatrix::zeros(m, m);
    let mut rhs = DVector::zeros(m);
    for (i, (_, ti)) in f.kin.iter().enumerate() {
        rhs[i] = ti.dot(&b.fixed_rows::<6>(0));
        for (j, atj) in a_tt_t.iter().enumerate().skip(i) {
            let v = ti.dot(atj);
            out[(i, j)] = v;
            out[(j, i)] = v;
        }
        for (j, (_, rj)) in f.direct.iter().enumerate() {
            let v = ti.dot(&a.fixed_view::<6, 1>(0, *rj));
            out[(i, nk + j)] = v;
            out[(nk + j, i)] = v;
        }
    }
    for (i, (_, ri)) in f.direct.iter().enumerate() {
        rhs[nk + i] = b[*ri];
        for (j, (_, rj)) in f.direct.iter().enumerate() {
            out[(nk + i, nk + j)] = a[(*ri, *rj)];
        }
    }
    (out, rhs)
}

#[allow(clippy::too_many_arguments)]
fn ba_observation(
    problem: &Problem,
    o: usize,
    state: &State,
    layout: &Layout,
    loss: Loss,
    mask: &[bool],
    jacobian: bool,
    prior: Option<&Matrix6<f64>>,
) -> ObsPart {
    let ob = &problem.observations[o];
    let Some(f) = obs_frame(problem, o, state, layout, jacobian) else {
        return ObsPart {
            cost: 0.0,
            prior_cost: 0.0,
            normal: None,
            residuals: vec![None; ob.corners.len()],
            schur: None,
        };
    };
    // The pose-error prior applies where the observation has an error and a weight.
    let error = prior.zip(f.pose_error.as_ref());
    let prior_cost = error.map_or(0.0, |(w, (xi, _))| 0.5 * xi.dot(&(w * xi)));
    // Upper triangle of Σ w JᵀJ and Σ w Jᵀr in the reduced space.
    let mut a = SMatrix::<f64, RED, RED>::zeros();
    let mut b = SVector::<f64, RED>::zeros();
    let mut cost = 0.0;
    let mut residuals = Vec::with_capacity(ob.corners.len());
    let mut jred = ReducedRow::zeros();
    for (k, (x, obs_px)) in problem.object_points.iter().zip(&ob.corners).enumerate() {
        if !mask.get(k).copied().unwrap_or(false) {
            residuals.push(None);
            continue;
        }
        let Some(r) = corner_terms(
            &f,
            &state.intrinsics,
            x,
            obs_px,
            jacobian.then_some(&mut jred),
        ) else {
            residuals.push(None);
            continue;
        };
        let (rho, w) = loss.eval(r.norm_squared());
        cost += 0.5 * rho;
        residuals.push(Some(r));
        if !jacobian {
            continue;
        }
        let (row0, row1): ([f64; RED], [f64; RED]) = (
            std::array::from_fn(|i| jred[(0, i)]),
            std::array::from_fn(|i| jred[(1, i)]),
        );
        for j in 0..RED {
            let (c0, c1) = (w * row0[j], w * row1[j]);
            b[j] += c0 * r.x + c1 * r.y;
            let col = &mut a.as_mut_slice()[j * RED..j * RED + j + 1];
            for (i, v) in col.iter_mut().enumerate() {
                *v += row0[i] * c0 + row1[i] * c1;
            }
        }
    }
    if !jacobian {
        return ObsPart {
            cost,
            prior_cost,
            normal: None,
            residuals,
            schur: None,
        };
    }
    a.fill_lower_triangle_with_upper_triangle();
    let mut schur = None;
    if let Some((w, (xi, m))) = error {
        // J_ξ = J_red M_ξ with M_ξ = [m; 0]: eliminate ξ in the reduced space, so the
        // mapping to the layout's columns below stays as it is.
        let a_rx: SMatrix<f64, RED, 6> = a.fixed_view::<RED, 6>(0, 0) * m;
        let h = m.transpose() * a_rx.fixed_view::<6, 6>(0, 0) + w;
        let g = m.transpose() * b.fixed_rows::<6>(0) + w * xi;
        // H is positive definite: P is, and A is positive semidefinite.
        let h_inv = h
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(Matrix6::zeros);
        let k = a_rx * h_inv;
        a -= k * a_rx.transpose();
        b -= k * g;
        schur = Some(ObsSchur {
            observation: o,
            h_inv,
            a_xr: a_rx.transpose(),
            g,
            kin: f.kin.clone(),
            direct: f.direct.clone(),
        });
    }
    let (a_local, b_local) = local_normal_equations(&f, &a, &b);
    let cols = (0..f.width()).map(|i| f.column(i)).collect();
    ObsPart {
        cost,
        prior_cost,
        normal: Some((cols, a_local, b_local)),
        residuals,
        schur,
    }
}

/// Residual and dense Jacobian rows (2 x free parameters, unweighted) of one corner.
pub fn ba_corner_jacobian(
    problem: &Problem,
    o: usize,
    k: usize,
    state: &State,
    layout: &Layout,
) -> Option<(Vector2<f64>, DMatrix<f64>)> {
    let f = obs_frame(problem, o, state, layout, true)?;
    let mut jred = ReducedRow::zeros();
    let r = corner_terms(
        &f,
        &state.intrinsics,
        &problem.object_points[k],
        &problem.observations[o].corners[k],
        Some(&mut jred),
    )?;
    let mut dense = DMatrix::zeros(2, layout.n_free);
    for row in 0..2 {
        let twist_part = jred.fixed_view::<1, 6>(row, 0);
        for (c, t) in &f.kin {
            dense[(row, *c)] += (twist_part * t)[0];
        }
        for (c, ri) in &f.direct {
            dense[(row, *c)] += jred[(row, *ri)];
        }
    }
    Some((r, dense))
}

/// Residual of one corner and its Jacobian with respect to the observation's pose
/// error `ξ = (ρ, φ)` (2 x 6, unweighted), or `None` without a pose error in the state.
pub fn ba_corner_pose_error_jacobian(
    problem: &Problem,
    o: usize,
    k: usize,
    state: &State,
    layout: &Layout,
) -> Option<(Vector2<f64>, SMatrix<f64, 2, 6>)> {
    let f = obs_frame(problem, o, state, layout, true)?;
    let (_, m) = f.pose_error?;
    let mut jred = ReducedRow::zeros();
    let r = corner_terms(
        &f,
        &state.intrinsics,
        &problem.object_points[k],
        &problem.observations[o].corners[k],
        Some(&mut jred),
    )?;
    Some((r, jred.fixed_view::<2, 6>(0, 0) * m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::state::{Blocks, Layout};
    use crate::kinematics::RobotModel;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};

    /// A small random problem with a non-trivial state (all blocks away from zero).
    fn random_problem(robot: &str) -> (Problem, State) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let model = RobotModel::load(robot).unwrap();
        let board = BoardSpec {
            cols: 4,
            rows: 3,
            square_mm: 40.0,
        };
        let mut mdh = model.nominal.clone();
        for (row, kind) in mdh.parameters() {
            *mdh.rows[row].get_mut(kind) += rng.random_range(-0.01..0.01);
        }
        let observations = (0..3)
            .map(|i| Observation {
                id: format!("o{i}"),
                placement: i % 2,
                split: Split::Train,
                joints: Some(
                    model
                        .home
                        .iter()
                        .map(|q| q + rng.random_range(-0.3..0.3))
                        .collect(),
                ),
                flange_pose: None,
                corners: (0..12)
                    .map(|_| [rng.random_range(0.0..100.0), rng.random_range(0.0..100.0)])
                    .collect(),
                depth: None,
                reversed: false,
            })
            .collect::<Vec<_>>();
        let mut state = State {
            mdh,
            t_ee_cam: Isometry3::from_parts(
                Translation3::new(0.05, 0.02, 0.1),
                UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
            ),
            intrinsics: Intrinsics {
                fx: 900.0,
                fy: 905.0,
                cx: 320.0,
                cy: 240.0,
                k1: 0.1,
                k2: -0.05,
                p1: 0.002,
                p2: -0.001,
                k3: 0.01,
            },
            boards: vec![Pose::identity(); 2],
            image_poses: vec![],
            pose_errors: vec![],
            // A light arm's joints: 2e3-2e4 Nm/rad.
            compliance: (0..7).map(|_| rng.random_range(5e-5..5e-4)).collect(),
        };
        state.compliance.truncate(model.nominal.joints());
        let problem = Problem {
            model,
            board,
            image: ImageSize {
                width: 640,
                height: 480,
            },
            observations,
            placements: 2,
            object_points: board.object_points(),
            tracker: Vec::new(),
            payload: Payload {
                mass_kg: 1.2,
                com_m: [0.01, -0.02, 0.05],
            },
        };
        // Put each board 0.5 m in front of the first camera that sees it.
        for p in 0..2 {
            let o = problem
                .observations
                .iter()
                .position(|o| o.placement == p)
                .unwrap();
            let cam = problem.t_base_ee(&state, o) * state.t_ee_cam;
            state.boards[p] = cam
                * Isometry3::from_parts(
                    Translation3::new(-0.05, -0.04, 0.5),
                    UnitQuaternion::from_euler_angles(0.2, 0.1, -0.3),
                );
        }
        (problem, state)
    }

    #[test]
    fn ba_jacobian_matches_central_differences() {
        for robot in ["panda", "ur5e"] {
            let (problem, state) = random_problem(robot);
            let all = Blocks {
                compliance: true,
                ..Blocks::BA
            };
            let layout = Layout::new(&state.mdh, 2, 0, all, &|_| None);
            assert!(layout.compliance_cols.iter().any(Option::is_some));
            let h = 1e-6;
            for o in 0..problem.observations.len() {
                for k in [0, 5, 11] {
                    let (_, j) = ba_corner_jacobian(&problem, o, k, &state, &layout).unwrap();
                    for c in 0..layout.n_free {
                        let mut d = nalgebra::DVector::zeros(layout.n_free);
                        d[c] = h;
                        let plus =
                            ba_corner_jacobian(&problem, o, k, &layout.apply(&state, &d), &layout)
                                .unwrap()
                                .0;
                        d[c] = -h;
                        let minus =
                            ba_corner_jacobian(&problem, o, k, &layout.apply(&state, &d), &layout)
                                .unwrap()
                                .0;
                        let fd = (plus - minus) / (2.0 * h);
                        let an = nalgebra::Vector2::new(j[(0, c)], j[(1, c)]);
                        let tol = 1e-5 * (1.0 + fd.norm());
                        assert!(
                            (fd - an).norm() < tol,
                            "{robot} {} obs {o} corner {k}: fd {fd:?} analytic {an:?}",
                            layout.column_name(c)
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn normal_equations_equal_the_sum_over_corner_jacobians() {
        // The reduced-space accumulation must give exactly Σ w JᵀJ and Σ w Jᵀr over
        // the dense corner Jacobians (whose columns the test above checks).
        for (robot, loss) in [("panda", Loss::Huber(1.0)), ("ur5e", Loss::Cauchy(2.0))] {
            let (problem, state) = random_problem(robot);
            let all = Blocks {
                compliance: true,
                ..Blocks::BA
            };
            let mut layout = Layout::new(&state.mdh, 2, 0, all, &|_| None);
            // Some fixed columns in every block, as identifiability leaves them.
            for name in [
                "joint2.d",
                "hand_eye.ty",
                "intrinsics.k3",
                "board1.rz",
                "joint3.compliance",
            ] {
                let idx = layout.params.iter().position(|p| p.name == name).unwrap();
                layout.fix(idx, "test".into());
            }
            layout.reindex();
            let obs: Vec<usize> = (0..problem.observations.len()).collect();
            let mask = vec![vec![true; 12]; obs.len()];
            let (lin, _) = ba_evaluate(&problem, &obs, &state, &layout, loss, &mask, true);
            let n = layout.n_free;
            let mut jtj = DMatrix::zeros(n, n);
            let mut jtr = DVector::zeros(n);
            for &o in &obs {
                for k in 0..12 {
                    let (r, j) = ba_corner_jacobian(&problem, o, k, &state, &layout).unwrap();
                    let w = loss.eval(r.norm_squared()).1;
                    jtj += w * j.transpose() * &j;
                    jtr += w * j.transpose() * DVector::from_column_slice(r.as_slice());
                }
            }
            let scale = jtj.amax();
            assert!(
                (&lin.jtj - &jtj).amax() < 1e-9 * scale,
                "{robot}: JᵀJ differs by {}",
                (&lin.jtj - &jtj).amax()
            );
            assert!(
                (&lin.jtr - &jtr).amax() < 1e-9 * jtr.amax().max(1.0),
                "{robot}: Jᵀr differs by {}",
                (&lin.jtr - &jtr).amax()
            );
        }
    }

    /// `random_problem` with a pose error on every observation.
    fn with_pose_errors(state: &mut State, n: usize) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        state.pose_errors = (0..n)
            .map(|_| {
                Vector6::from_fn(|i, _| {
                    if i < 3 {
                        rng.random_range(-2e-3..2e-3)
                    } else {
                        rng.random_range(-5e-3..5e-3)
                    }
                })
            })
            .collect();
    }

    #[test]
    fn pose_error_jacobian_matches_central_differences() {
        for robot in ["panda", "ur5e"] {
            let (problem, mut state) = random_problem(robot);
            with_pose_errors(&mut state, problem.observations.len());
            let layout = Layout::new(&state.mdh, 2, 0, Blocks::BA, &|_| None);
            let h = 1e-7;
            for o in 0..problem.observations.len() {
                for k in [0, 5, 11] {
                    let (_, j) =
                        ba_corner_pose_error_jacobian(&problem, o, k, &state, &layout).unwrap();
                    for c in 0..6 {
                        let mut s = state.clone();
                        s.pose_errors[o][c] += h;
                        let plus = ba_corner_jacobian(&problem, o, k, &s, &layout).unwrap().0;
                        s.pose_errors[o][c] -= 2.0 * h;
                        let minus = ba_corner_jacobian(&problem, o, k, &s, &layout).unwrap().0;
                        let fd = (plus - minus) / (2.0 * h);
                        let an = nalgebra::Vector2::new(j[(0, c)], j[(1, c)]);
                        assert!(
                            (fd - an).norm() < 1e-5 * (1.0 + fd.norm()),
                            "{robot} obs {o} corner {k} xi{c}: fd {fd:?} analytic {an:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn eliminated_pose_errors_are_the_schur_complement_of_the_full_system() {
        // The full system over [global columns, 6 per observation] built from the dense
        // corner Jacobians and the prior, reduced by explicit dense algebra, must equal
        // what ba_evaluate_with accumulates; and back-substitution must give the full
        // system's pose-error step.
        let (problem, mut state) = random_problem("panda");
        let n_obs = problem.observations.len();
        with_pose_errors(&mut state, n_obs);
        let mut layout = Layout::new(&state.mdh, 2, 0, Blocks::BA, &|_| None);
        for name in ["joint2.d", "hand_eye.ty", "intrinsics.k3"] {
            let idx = layout.params.iter().position(|p| p.name == name).unwrap();
            layout.fix(idx, "test".into());
        }
        layout.reindex();
        let loss = Loss::Huber(30.0);
        let w = crate::calib::prior_weight(&crate::calib::RobotSigma::from_mm_deg(0.5, 0.05), 0.3);
        let obs: Vec<usize> = (0..n_obs).collect();
        let mask = vec![vec![true; 12]; n_obs];
        let e = ba_evaluate_with(&problem, &obs, &state, &layout, loss, &mask, true, Some(&w));
        let ng = layout.n_free;
        let nt = ng + 6 * n_obs;
        let mut full = DMatrix::zeros(nt, nt);
        let mut grad = DVector::zeros(nt);
        let mut cost = 0.0;
        for &o in &obs {
            let xi = state.pose_errors[o];
            let px = ng + 6 * o;
            for k in 0..12 {
                let (r, jg) = ba_corner_jacobian(&problem, o, k, &state, &layout).unwrap();
                let (_, jx) =
                    ba_corner_pose_error_jacobian(&problem, o, k, &state, &layout).unwrap();
                let (rho, wt) = loss.eval(r.norm_squared());
                cost += 0.5 * rho;
                let mut j = DMatrix::zeros(2, nt);
                j.view_mut((0, 0), (2, ng)).copy_from(&jg);
                j.view_mut((0, px), (2, 6)).copy_from(&jx);
                full += wt * j.transpose() * &j;
                grad += wt * j.transpose() * DVector::from_column_slice(r.as_slice());
            }
            for i in 0..6 {
                for j in 0..6 {
                    full[(px + i, px + j)] += w[(i, j)];
                }
            }
            let gx = w * xi;
            for i in 0..6 {
                grad[px + i] += gx[i];
            }
            cost += 0.5 * xi.dot(&(w * xi));
        }
        assert!(
            (e.lin.cost - cost).abs() < 1e-9 * cost,
            "cost {} vs {cost}",
            e.lin.cost
        );
        // Explicit Schur complement.
        let mut red = full.view((0, 0), (ng, ng)).clone_owned();
        let mut rred = grad.rows(0, ng).clone_owned();
        for o in 0..n_obs {
            let px = ng + 6 * o;
            let hinv = full
                .view((px, px), (6, 6))
                .clone_owned()
                .cholesky()
                .unwrap()
                .inverse();
            let ngx = full.view((0, px), (ng, 6)).clone_owned();
            red -= &ngx * &hinv * ngx.transpose();
            rred -= &ngx * &hinv * grad.rows(px, 6);
        }
        let scale = red.amax();
        assert!(
            (&e.lin.jtj - &red).amax() < 1e-9 * scale,
            "reduced JtJ differs by {}",
            (&e.lin.jtj - &red).amax()
        );
        assert!((&e.lin.jtr - &rred).amax() < 1e-9 * rred.amax().max(1.0));
        // Back-substitution against the full solve (with a little damping so the
        // rank-deficient global block is invertible, the same in both).
        let mut damped = e.lin.jtj.clone();
        for i in 0..ng {
            let d = 1e-3 * full[(i, i)];
            full[(i, i)] += d;
            damped[(i, i)] += d;
        }
        let step_full = full.clone().lu().solve(&(-&grad)).unwrap();
        let step_g = damped.lu().solve(&(-&e.lin.jtr)).unwrap();
        assert!((step_g.clone() - step_full.rows(0, ng)).amax() < 1e-6 * step_g.amax().max(1e-12));
        for s in &e.schur {
            let dx = s.step(&step_g);
            let want = step_full.rows(ng + 6 * s.observation, 6);
            assert!(
                (dx - want).amax() < 1e-6 * want.amax().max(1e-12),
                "obs {}: {dx:?} vs {want:?}",
                s.observation
            );
        }
    }
}
