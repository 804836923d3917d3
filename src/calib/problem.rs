//! Observations and the maximum-likelihood (bundle adjustment) residual.
//!
//! Residual of corner k of observation o at placement p:
//! `r = π(K, dist, t_ee_cam⁻¹ · t_base_ee(q; θ)⁻¹ · t_base_board[p] · X_k) − x_k` (pixels).
//! Its exact Jacobian is assembled from the spatial twists of the kinematic chain
//! (see [`crate::kinematics`]), the box-plus derivatives of the pose blocks and the
//! projection Jacobians of [`crate::camera_model`]; a unit test checks every column
//! against central finite differences.

use super::init::Skipped;
use super::lm::Linearization;
use super::state::{Layout, State};
use crate::camera_model::Intrinsics;
use crate::dataset::{BoardSpec, Dataset, ImageSize, Split};
use crate::geometry::Pose;
use crate::kinematics::{RobotModel, fk, fk_with_jacobians};
use nalgebra::{DMatrix, DVector, Matrix3, Point3, Vector2, Vector3};
use rayon::prelude::*;
use std::sync::Arc;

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
    /// Builds a problem from a dataset and per-capture corners (`None`: no board
    /// found). Captures that cannot be used are listed with the reason, never
    /// silently dropped; placements are renumbered densely.
    pub fn from_dataset(
        ds: &Dataset,
        model: RobotModel,
        corners: Vec<Option<Vec<[f64; 2]>>>,
    ) -> (Self, Vec<Skipped>) {
        let mut skipped = Vec::new();
        let mut observations = Vec::new();
        let n = ds.board.corner_count();
        for (c, corners) in ds.captures.iter().zip(corners) {
            let skip = |reason: String| Skipped {
                id: c.id.clone(),
                reason,
            };
            let Some(corners) = corners else {
                skipped.push(skip("no complete board detected".into()));
                continue;
            };
            if corners.len() != n {
                skipped.push(skip(format!(
                    "{} corners detected, the board has {n}",
                    corners.len()
                )));
                continue;
            }
            if let Some(q) = &c.joints
                && let Err(e) = model.check_joints(q)
            {
                skipped.push(skip(e.to_string()));
                continue;
            }
            let flange_pose = match &c.flange_pose {
                Some(m) => match crate::geometry::pose_from_rows(m) {
                    Ok(p) => Some(p),
                    Err(e) => {
                        skipped.push(skip(format!("flange_pose: {e}")));
                        continue;
                    }
                },
                None => None,
            };
            observations.push(Observation {
                id: c.id.clone(),
                placement: c.placement,
                split: c.split,
                joints: c.joints.clone(),
                flange_pose,
                corners,
                depth: None,
                reversed: false,
            });
        }
        // Placements need two training captures to tie the board to the arm's motion.
        let max_p = observations
            .iter()
            .map(|o| o.placement + 1)
            .max()
            .unwrap_or(0);
        let mut train_count = vec![0usize; max_p];
        for o in &observations {
            if o.split == Split::Train {
                train_count[o.placement] += 1;
            }
        }
        let mut remap = vec![None; max_p];
        let mut next = 0;
        for (p, count) in train_count.iter().enumerate() {
            if *count >= 2 {
                remap[p] = Some(next);
                next += 1;
            }
        }
        observations.retain_mut(|o| match remap[o.placement] {
            Some(p) => {
                o.placement = p;
                true
            }
            None => {
                skipped.push(Skipped {
                    id: o.id.clone(),
                    reason: format!(
                        "placement {} has fewer than 2 usable training captures",
                        o.placement
                    ),
                });
                false
            }
        });
        let problem = Problem {
            model,
            board: ds.board,
            image: ds.camera,
            observations,
            placements: next,
            object_points: ds.board.object_points(),
            tracker: Vec::new(),
        };
        (problem, skipped)
    }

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
    /// `t_base_ee` of an observation under the kinematics of `state`.
    pub fn t_base_ee(&self, state: &State, o: usize) -> Pose {
        let obs = &self.observations[o];
        match (&obs.joints, &obs.flange_pose) {
            (Some(q), _) => fk(&state.mdh, q).unwrap_or_else(|_| Pose::identity()),
            (None, Some(p)) => *p,
            (None, None) => Pose::identity(),
        }
    }
}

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

/// Derivative of `p_cam` with respect to one free column.
#[derive(Clone, Copy)]
enum Deriv {
    /// Spatial twist of `t_base_ee` (kinematic parameter).
    Twist(Vector3<f64>, Vector3<f64>),
    /// Hand-eye rotation / translation component.
    HeRot(usize),
    HeTrans(usize),
    /// Board rotation / translation component.
    BoardRot(usize),
    BoardTrans(usize),
    /// Intrinsic parameter.
    Intr(usize),
}

/// Bundle-adjustment evaluation over the given observations; `mask[o][k]` excludes
/// corners. With `jacobian` it returns normal equations, otherwise only the cost.
pub fn ba_evaluate(
    problem: &Problem,
    obs: &[usize],
    state: &State,
    layout: &Layout,
    loss: Loss,
    mask: &[Vec<bool>],
    jacobian: bool,
) -> (Linearization, Residuals) {
    let n = layout.n_free;
    let parts: Vec<ObsPart> = obs
        .par_iter()
        .map(|&o| ba_observation(problem, o, state, layout, loss, &mask[o], jacobian))
        .collect();
    let mut jtj = DMatrix::zeros(if jacobian { n } else { 0 }, if jacobian { n } else { 0 });
    let mut jtr = DVector::zeros(if jacobian { n } else { 0 });
    let mut cost = 0.0;
    let mut residuals = vec![Vec::new(); problem.observations.len()];
    for (&o, (c, lin, res)) in obs.iter().zip(parts) {
        cost += c;
        if let Some((cols, a, b)) = lin {
            for (i, &ci) in cols.iter().enumerate() {
                jtr[ci] += b[i];
                for (j, &cj) in cols.iter().enumerate() {
                    jtj[(ci, cj)] += a[(i, j)];
                }
            }
        }
        residuals[o] = res;
    }
    (Linearization { jtj, jtr, cost }, residuals)
}

type ObsPart = (
    f64,
    Option<(Vec<usize>, DMatrix<f64>, DVector<f64>)>,
    Vec<Option<Vector2<f64>>>,
);

/// Per-observation quantities shared by all its corners.
struct ObsFrame {
    derivs: Vec<(usize, Deriv)>,
    r_ec_t: Matrix3<f64>,
    chain: Matrix3<f64>,
    t_ec: Vector3<f64>,
    t_ee_base: Pose,
    board: Pose,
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
    let (t_base_ee, twists) = match (&ob.joints, &ob.flange_pose) {
        (Some(q), _) => {
            let j = fk_with_jacobians(&state.mdh, q).ok()?;
            (j.t_base_ee, j.params)
        }
        (None, Some(f)) => (*f, Vec::new()),
        (None, None) => return None,
    };
    let mut derivs: Vec<(usize, Deriv)> = Vec::new();
    if jacobian {
        for (i, c) in layout.kin_cols.iter().enumerate() {
            if let (Some(c), Some(t)) = (c, twists.get(i)) {
                derivs.push((
                    *c,
                    Deriv::Twist(
                        Vector3::new(t[0], t[1], t[2]),
                        Vector3::new(t[3], t[4], t[5]),
                    ),
                ));
            }
        }
        for k in 0..6 {
            if let Some(c) = layout.he_cols[k] {
                derivs.push((
                    c,
                    if k < 3 {
                        Deriv::HeRot(k)
                    } else {
                        Deriv::HeTrans(k - 3)
                    },
                ));
            }
            if let Some(c) = layout.board_cols[p][k] {
                derivs.push((
                    c,
                    if k < 3 {
                        Deriv::BoardRot(k)
                    } else {
                        Deriv::BoardTrans(k - 3)
                    },
                ));
            }
        }
        for k in 0..9 {
            if let Some(c) = layout.intr_cols[k] {
                derivs.push((c, Deriv::Intr(k)));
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
        derivs,
        r_ec_t,
        chain: r_ec_t * r_be_t,
        t_ec: state.t_ee_cam.translation.vector,
        t_ee_base: t_base_ee.inverse(),
        board: state.boards[p],
    })
}

/// Residual of one corner and, if `jrow` is given, its Jacobian row pair over the
/// frame's derivative list. `None` if the point is behind the camera.
fn corner_terms(
    f: &ObsFrame,
    k: &Intrinsics,
    x: &Point3<f64>,
    obs_px: &[f64; 2],
    jrow: Option<&mut DMatrix<f64>>,
) -> Option<Vector2<f64>> {
    let rx = f.board.rotation * x.coords;
    let p_base = rx + f.board.translation.vector;
    let p_ee = f.t_ee_base * Point3::from(p_base);
    let y = p_ee.coords - f.t_ec;
    let p_cam = f.r_ec_t * y;
    let proj = k.project_with_jacobians(&p_cam).ok()?;
    let r = proj.pixel - Vector2::new(obs_px[0], obs_px[1]);
    if let Some(jrow) = jrow {
        for (col, (_, d)) in f.derivs.iter().enumerate() {
            let j2 = match *d {
                Deriv::Twist(om, v) => proj.d_point * (-(f.chain * (om.cross(&p_base) + v))),
                Deriv::HeRot(i) => proj.d_point * (f.r_ec_t * y.cross(&unit(i))),
                Deriv::HeTrans(i) => proj.d_point * (-(f.r_ec_t.column(i).into_owned())),
                Deriv::BoardRot(i) => proj.d_point * (f.chain * unit(i).cross(&rx)),
                Deriv::BoardTrans(i) => proj.d_point * f.chain.column(i).into_owned(),
                Deriv::Intr(i) => proj.d_intrinsics.column(i).into_owned(),
            };
            jrow[(0, col)] = j2[0];
            jrow[(1, col)] = j2[1];
        }
    }
    Some(r)
}

fn ba_observation(
    problem: &Problem,
    o: usize,
    state: &State,
    layout: &Layout,
    loss: Loss,
    mask: &[bool],
    jacobian: bool,
) -> ObsPart {
    let ob = &problem.observations[o];
    let Some(f) = obs_frame(problem, o, state, layout, jacobian) else {
        return (0.0, None, vec![None; ob.corners.len()]);
    };
    let m = f.derivs.len();
    let dim = if jacobian { m } else { 0 };
    let mut a = DMatrix::zeros(dim, dim);
    let mut b = DVector::zeros(dim);
    let mut cost = 0.0;
    let mut residuals = Vec::with_capacity(ob.corners.len());
    let mut jrow = DMatrix::zeros(2, m);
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
            jacobian.then_some(&mut jrow),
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
        // Accumulate w Jᵀ J (upper triangle) and w Jᵀ r for this corner.
        for i in 0..m {
            let (ji0, ji1) = (jrow[(0, i)], jrow[(1, i)]);
            b[i] += w * (ji0 * r.x + ji1 * r.y);
            for j in i..m {
                a[(i, j)] += w * (ji0 * jrow[(0, j)] + ji1 * jrow[(1, j)]);
            }
        }
    }
    if !jacobian {
        return (cost, None, residuals);
    }
    for i in 0..m {
        for j in 0..i {
            a[(i, j)] = a[(j, i)];
        }
    }
    let cols = f.derivs.iter().map(|(c, _)| *c).collect();
    (cost, Some((cols, a, b)), residuals)
}

fn unit(i: usize) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    v[i] = 1.0;
    v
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
    let mut jrow = DMatrix::zeros(2, f.derivs.len());
    let r = corner_terms(
        &f,
        &state.intrinsics,
        &problem.object_points[k],
        &problem.observations[o].corners[k],
        Some(&mut jrow),
    )?;
    let mut dense = DMatrix::zeros(2, layout.n_free);
    for (i, (c, _)) in f.derivs.iter().enumerate() {
        dense[(0, *c)] += jrow[(0, i)];
        dense[(1, *c)] += jrow[(1, i)];
    }
    Some((r, dense))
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
        };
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
                kinematics: true,
                hand_eye: true,
                intrinsics: true,
                boards: true,
                image_poses: false,
            };
            let layout = Layout::new(&state.mdh, 2, 0, all, &|_| None);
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
}
