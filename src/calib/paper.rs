//! The paper's pairwise objective (Lee & You 2025, eq. 9) with its Small, Medium and
//! Full presets, and a camera-only calibration (`calibrateCamera`-style) used to
//! initialise them.
//!
//! Objective: for every ordered pair (i, j) of training images, image j's board corners
//! in its camera frame `t_cam_board_j X` are lifted to the base through
//! `C_j = t_base_ee(q_j) t_ee_cam`, mapped onto image i's placement by `T_iβ` when the
//! placements differ, and projected into camera i: `r = π(K, C_i⁻¹ T_iβ C_j t_cam_board_j X) − x_i`.
//! `T_iβ` is the paper's "one-to-many" Umeyama transform: a rigid fit of all corners of
//! placement β's images onto image i's corners (corner k to corner k), recomputed at
//! every evaluation, so it is a function of the parameters, not a parameter.
//!
//! Exact Jacobian of `T_iβ`: with `H = Σ (b − b̄)(a − ā)ᵀ = P R` (left polar
//! decomposition, `P = H Rᵀ` symmetric), a perturbation `dR = [ω]x R` satisfies
//! `dH Rᵀ − R dHᵀ = [(tr P · I − P) ω]x`, so `ω = (tr P · I − P)⁻¹ vee(dH Rᵀ − R dHᵀ)`,
//! and `dt = db̄ − ω × (R ā) − R dā`. Everything else is chained as in
//! [`super::problem`].
//!
//! Presets (paper Table 4): Small = hand-eye 6 + the paper's 23 DH offsets; Medium =
//! Small + 9 intrinsics; Full = Medium + 6 per image. Intrinsics for Small and the
//! per-image poses for Small and Medium come from the camera-only calibration.
//!
//! About 700 lines of code; the rest of the file is its unit tests.

use super::covariance::Covariance;
use super::init::initialize;
use super::lm::{Linearization, minimize};
use super::method::{Method, Solution, SolveError, SolveOptions, Timings};
use super::problem::{DepthImage, Loss, Problem, ba_evaluate};
use super::state::{Blocks, Layout, State};
use crate::camera_model::Intrinsics;
use crate::geometry::{Pose, kabsch, perturb};
use crate::kinematics::{ParamKind, fk_with_jacobians};
use nalgebra::{DMatrix, DVector, Matrix3, Point3, Vector2, Vector3};
use rayon::prelude::*;
use std::time::Instant;

/// The paper's 23-parameter DH set: every offset of joints 2..N except joint N's zero
/// offset (4 (links - 1) - 1 for the Panda).
pub fn paper_dh_set(row: usize, kind: ParamKind, joints: usize) -> bool {
    row >= 1
        && row < joints
        && kind != ParamKind::Beta
        && !(row == joints - 1 && kind == ParamKind::Theta)
}

/// Camera-only calibration: intrinsics and one board pose per image, by LM on the
/// reprojection error. Returns the refined intrinsics, poses and RMS (px).
pub fn calibrate_camera(
    object: &[Point3<f64>],
    corners: &[Vec<[f64; 2]>],
    intrinsics: Intrinsics,
    poses: Vec<Pose>,
    fix: &[bool; 9],
) -> (Intrinsics, Vec<Pose>, f64) {
    #[derive(Clone)]
    struct S {
        k: Intrinsics,
        poses: Vec<Pose>,
    }
    let free_k: Vec<usize> = (0..9).filter(|i| !fix[*i]).collect();
    let nk = free_k.len();
    let n = nk + 6 * poses.len();
    let eval = |s: &S, jac: bool| -> Linearization {
        let mut jtj = DMatrix::zeros(if jac { n } else { 0 }, if jac { n } else { 0 });
        let mut jtr = DVector::zeros(if jac { n } else { 0 });
        let mut cost = 0.0;
        for (o, (pose, px)) in s.poses.iter().zip(corners).enumerate() {
            for (x, obs) in object.iter().zip(px) {
                let rx = pose.rotation * x.coords;
                let pc = rx + pose.translation.vector;
                let Ok(p) = s.k.project_with_jacobians(&pc) else {
                    continue;
                };
                let r = p.pixel - Vector2::new(obs[0], obs[1]);
                cost += 0.5 * r.norm_squared();
                if !jac {
                    continue;
                }
                let mut cols: Vec<(usize, Vector2<f64>)> = Vec::with_capacity(nk + 6);
                for (c, &ki) in free_k.iter().enumerate() {
                    cols.push((c, p.d_intrinsics.column(ki).into_owned()));
                }
                for a in 0..3 {
                    let mut e = Vector3::zeros();
                    e[a] = 1.0;
                    cols.push((nk + 6 * o + a, p.d_point * e.cross(&rx)));
                    cols.push((nk + 6 * o + 3 + a, p.d_point.column(a).into_owned()));
                }
                for (ci, ji) in &cols {
                    jtr[*ci] += ji.dot(&r);
                    for (cj, jj) in &cols {
                        jtj[(*ci, *cj)] += ji.dot(jj);
                    }
                }
            }
        }
        Linearization { jtj, jtr, cost }
    };
    let apply = |s: &S, d: &DVector<f64>| {
        let mut a = s.k.to_array();
        for (c, &ki) in free_k.iter().enumerate() {
            a[ki] += d[c];
        }
        let poses = s
            .poses
            .iter()
            .enumerate()
            .map(|(o, p)| {
                let b = nk + 6 * o;
                perturb(
                    p,
                    &Vector3::new(d[b], d[b + 1], d[b + 2]),
                    &Vector3::new(d[b + 3], d[b + 4], d[b + 5]),
                )
            })
            .collect();
        S {
            k: Intrinsics::from_array(&a),
            poses,
        }
    };
    let (s, rep) = minimize(
        S {
            k: intrinsics,
            poses,
        },
        &|s| eval(s, true),
        &|s| eval(s, false).cost,
        &apply,
        &Default::default(),
        &mut |_, _| {},
    );
    let count: usize = corners.iter().map(|c| c.len()).sum();
    (
        s.k,
        s.poses,
        (2.0 * rep.final_cost / (2 * count).max(1) as f64).sqrt(),
    )
}

/// Per image: the camera pose, its base-frame corners and the spatial twists of the
/// camera pose for each "global" parameter (kinematics and hand-eye).
/// Normal-equation contributions `(JᵀJ, Jᵀr)` over all free columns.
type NormalBlock = (DMatrix<f64>, DVector<f64>);

/// A spatial twist `(omega, v)` in the base frame.
type Twist3 = (Vector3<f64>, Vector3<f64>);

struct ImageFrame {
    cam: Pose,
    corners_base: Vec<Vector3<f64>>,
    twists: Vec<Twist3>,
}

struct PaperEval<'a> {
    problem: &'a Problem,
    layout: &'a Layout,
    train: &'a [usize],
    /// Global columns (kinematics, hand-eye) in twist order.
    global_cols: Vec<usize>,
    /// RGB-D: each training image's corners in its camera frame from depth, used
    /// instead of `t_cam_board X` (indexed like `train`).
    points_cam: Option<Vec<Vec<Vector3<f64>>>>,
}

/// Lifts corners to 3D camera-frame points with an aligned depth image (mm): the depth
/// at the corner's pixel (bilinear over valid neighbours) along the undistorted ray.
/// `None` if any corner has no valid depth.
pub fn lift_depth(
    k: &Intrinsics,
    depth: &DepthImage,
    corners: &[[f64; 2]],
) -> Option<Vec<Vector3<f64>>> {
    corners
        .iter()
        .map(|c| {
            let (x0, y0) = (c[0].floor(), c[1].floor());
            let (fx, fy) = (c[0] - x0, c[1] - y0);
            let mut sum = 0.0;
            let mut wsum = 0.0;
            for (dx, dy, w) in [
                (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
                (1.0, 0.0, fx * (1.0 - fy)),
                (0.0, 1.0, (1.0 - fx) * fy),
                (1.0, 1.0, fx * fy),
            ] {
                let (px, py) = (x0 + dx, y0 + dy);
                if px < 0.0 || py < 0.0 || px >= depth.width() as f64 || py >= depth.height() as f64
                {
                    continue;
                }
                let v = depth.get_pixel(px as u32, py as u32)[0];
                if v > 0 {
                    sum += w * v as f64;
                    wsum += w;
                }
            }
            if wsum < 0.5 {
                return None;
            }
            let z = sum / wsum * 1e-3;
            let n = k.undistort_point(c[0], c[1]).ok()?;
            Some(Vector3::new(n.x * z, n.y * z, z))
        })
        .collect()
}

fn unit(i: usize) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    v[i] = 1.0;
    v
}

impl PaperEval<'_> {
    fn frames(&self, s: &State, jac: bool) -> Vec<ImageFrame> {
        self.train
            .iter()
            .map(|&o| {
                let q = self.problem.observations[o]
                    .joints
                    .as_deref()
                    .unwrap_or(&[]);
                let chain = fk_with_jacobians(&s.mdh, q).ok();
                let t_be = chain
                    .as_ref()
                    .map(|c| c.t_base_ee)
                    .unwrap_or_else(Pose::identity);
                let cam = t_be * s.t_ee_cam;
                let pose = s.image_poses[o];
                let corners_base = match &self.points_cam {
                    Some(pts) => {
                        let a = self.train.iter().position(|&t| t == o).unwrap_or(0);
                        pts[a]
                            .iter()
                            .map(|p| (cam * Point3::from(*p)).coords)
                            .collect()
                    }
                    None => self
                        .problem
                        .object_points
                        .iter()
                        .map(|x| (cam * (pose * x)).coords)
                        .collect(),
                };
                let mut twists = Vec::new();
                if jac {
                    for (i, c) in self.layout.kin_cols.iter().enumerate() {
                        if c.is_some()
                            && let Some(t) = chain.as_ref().and_then(|ch| ch.params.get(i))
                        {
                            twists.push((
                                Vector3::new(t[0], t[1], t[2]),
                                Vector3::new(t[3], t[4], t[5]),
                            ));
                        }
                    }
                    // Hand-eye box-plus in the flange frame, carried to the base by t_base_ee.
                    let r = t_be.rotation;
                    let t_ec = s.t_ee_cam.translation.vector;
                    for k in 0..6 {
                        if self.layout.he_cols[k].is_none() {
                            continue;
                        }
                        let (w_ee, v_ee) = if k < 3 {
                            (unit(k), t_ec.cross(&unit(k)))
                        } else {
                            (Vector3::zeros(), unit(k - 3))
                        };
                        let w = r * w_ee;
                        let v = r * v_ee + t_be.translation.vector.cross(&w);
                        twists.push((w, v));
                    }
                }
                ImageFrame {
                    cam,
                    corners_base,
                    twists,
                }
            })
            .collect()
    }

    /// Evaluates the objective; with `jac` also the normal equations.
    fn evaluate(&self, s: &State, jac: bool) -> Linearization {
        let n = self.layout.n_free;
        let frames = self.frames(s, jac);
        let m = self.train.len();
        let placements: Vec<usize> = self
            .train
            .iter()
            .map(|&o| self.problem.observations[o].placement)
            .collect();
        let nk = self.problem.object_points.len();
        let ng = self.global_cols.len();
        // Per (i, β ≠ placement(i)): the Umeyama transform and, with jac, its twists for
        // every global parameter and for the pose parameters of i and of β's images.
        struct Fit {
            t: Pose,
            global: Vec<Twist3>,
            poses: Vec<(usize, Twist3)>, // (column, twist)
        }
        let members: Vec<Vec<usize>> = (0..self.problem.placements)
            .map(|p| (0..m).filter(|&a| placements[a] == p).collect())
            .collect();
        let fits: Vec<Vec<Option<Fit>>> = (0..m)
            .into_par_iter()
            .map(|i| {
                (0..self.problem.placements)
                    .map(|beta| {
                        if beta == placements[i] || members[beta].is_empty() {
                            return None;
                        }
                        let mut src = Vec::new();
                        let mut dst = Vec::new();
                        for &j in &members[beta] {
                            for k in 0..nk {
                                src.push(Point3::from(frames[j].corners_base[k]));
                                dst.push(Point3::from(frames[i].corners_base[k]));
                            }
                        }
                        let t = kabsch(&src, &dst).ok()?;
                        if !jac {
                            return Some(Fit {
                                t,
                                global: vec![],
                                poses: vec![],
                            });
                        }
                        let cnt = src.len() as f64;
                        let a_bar = src.iter().map(|p| p.coords).sum::<Vector3<f64>>() / cnt;
                        let b_bar = dst.iter().map(|p| p.coords).sum::<Vector3<f64>>() / cnt;
                        let r = t.rotation.to_rotation_matrix().into_inner();
                        let mut h = Matrix3::zeros();
                        for (a, b) in src.iter().zip(&dst) {
                            h += (b.coords - b_bar) * (a.coords - a_bar).transpose();
                        }
                        let pm = h * r.transpose();
                        let pm = 0.5 * (pm + pm.transpose());
                        let g = Matrix3::identity() * pm.trace() - pm;
                        let g_inv = g.try_inverse().unwrap_or_else(Matrix3::zeros);
                        let twist_of = |da: &dyn Fn(usize, usize) -> Vector3<f64>,
                                        db: &dyn Fn(usize) -> Vector3<f64>,
                                        js: &[usize]| {
                            // dH = Σ db (a − ā)ᵀ + (b − b̄) daᵀ; sums of da/db for the means.
                            let mut dh = Matrix3::zeros();
                            let mut sum_da = Vector3::zeros();
                            let mut sum_db = Vector3::zeros();
                            for &j in js {
                                for k in 0..nk {
                                    let a = frames[j].corners_base[k] - a_bar;
                                    let b = frames[i].corners_base[k] - b_bar;
                                    let dak = da(j, k);
                                    let dbk = db(k);
                                    dh += dbk * a.transpose() + b * dak.transpose();
                                    sum_da += dak;
                                    sum_db += dbk;
                                }
                            }
                            let asym = dh * r.transpose() - r * dh.transpose();
                            let w = g_inv * Vector3::new(asym[(2, 1)], asym[(0, 2)], asym[(1, 0)]);
                            let dt = sum_db / cnt - w.cross(&(r * a_bar)) - r * (sum_da / cnt);
                            (w, dt - w.cross(&t.translation.vector))
                        };
                        let js = &members[beta];
                        let mut global = Vec::with_capacity(ng);
                        for gi in 0..ng {
                            let da = |j: usize, k: usize| {
                                let (w, v) = frames[j].twists[gi];
                                w.cross(&frames[j].corners_base[k]) + v
                            };
                            let db = |k: usize| {
                                let (w, v) = frames[i].twists[gi];
                                w.cross(&frames[i].corners_base[k]) + v
                            };
                            global.push(twist_of(&da, &db, js));
                        }
                        let mut poses = Vec::new();
                        let pose_d = |o: usize, c: usize, k: usize| -> Vector3<f64> {
                            // d p_base of corner k of image o for pose component c.
                            let img = self.train[o];
                            let pose = s.image_poses[img];
                            let dpc = if c < 3 {
                                unit(c)
                                    .cross(&(pose.rotation * self.problem.object_points[k].coords))
                            } else {
                                unit(c - 3)
                            };
                            frames[o].cam.rotation * dpc
                        };
                        for c in 0..6 {
                            if let Some(col) = self.layout.image_cols[self.train[i]][c] {
                                let tw =
                                    twist_of(&|_, _| Vector3::zeros(), &|k| pose_d(i, c, k), js);
                                poses.push((col, tw));
                            }
                            for &j in js {
                                if let Some(col) = self.layout.image_cols[self.train[j]][c] {
                                    // Only image j's points move; the fit still runs over all of β.
                                    let tw = twist_of(
                                        &|jj, k| {
                                            if jj == j {
                                                pose_d(j, c, k)
                                            } else {
                                                Vector3::zeros()
                                            }
                                        },
                                        &|_| Vector3::zeros(),
                                        js,
                                    );
                                    poses.push((col, tw));
                                }
                            }
                        }
                        Some(Fit { t, global, poses })
                    })
                    .collect()
            })
            .collect();
        // Residuals per ordered pair.
        let parts: Vec<(f64, Option<NormalBlock>)> = (0..m)
            .into_par_iter()
            .map(|i| {
                let oi = self.train[i];
                let corners_i = &self.problem.observations[oi].corners;
                let cam_i_inv = frames[i].cam.inverse();
                let r_ci_t = frames[i].cam.rotation.inverse();
                let mut cost = 0.0;
                let mut block =
                    jac.then(|| (DMatrix::<f64>::zeros(n, n), DVector::<f64>::zeros(n)));
                for j in 0..m {
                    if i == j {
                        continue;
                    }
                    let fit = if placements[j] == placements[i] {
                        None
                    } else {
                        fits[i][placements[j]].as_ref()
                    };
                    if placements[j] != placements[i] && fit.is_none() {
                        continue;
                    }
                    let t = fit.map(|f| f.t).unwrap_or_else(Pose::identity);
                    // Local columns: globals, intrinsics, then pose columns that matter.
                    let mut cols: Vec<usize> = self.global_cols.clone();
                    let intr_start = cols.len();
                    let intr: Vec<(usize, usize)> = (0..9)
                        .filter_map(|k| self.layout.intr_cols[k].map(|c| (k, c)))
                        .collect();
                    cols.extend(intr.iter().map(|(_, c)| *c));
                    let pose_start = cols.len();
                    let pj: Vec<(usize, usize)> = (0..6)
                        .filter_map(|c| {
                            self.layout.image_cols[self.train[j]][c].map(|col| (c, col))
                        })
                        .collect();
                    cols.extend(pj.iter().map(|(_, col)| *col));
                    let fit_start = cols.len();
                    if let Some(f) = fit {
                        cols.extend(f.poses.iter().map(|(c, _)| *c));
                    }
                    let mut jl = if jac {
                        DMatrix::zeros(2 * nk, cols.len())
                    } else {
                        DMatrix::zeros(0, 0)
                    };
                    let mut rl = DVector::zeros(2 * nk);
                    for k in 0..nk {
                        let pb = frames[j].corners_base[k];
                        let q = t * Point3::from(pb);
                        let pt = cam_i_inv * q;
                        let Ok(proj) = s.intrinsics.project_with_jacobians(&pt.coords) else {
                            continue;
                        };
                        let r = proj.pixel - Vector2::new(corners_i[k][0], corners_i[k][1]);
                        cost += 0.5 * r.norm_squared();
                        rl[2 * k] = r.x;
                        rl[2 * k + 1] = r.y;
                        if !jac {
                            continue;
                        }
                        let dp = proj.d_point * r_ci_t.to_rotation_matrix().into_inner();
                        let rt = t.rotation;
                        for gi in 0..ng {
                            let (wj, vj) = frames[j].twists[gi];
                            let (wi, vi) = frames[i].twists[gi];
                            let mut dq = rt * (wj.cross(&pb) + vj);
                            if let Some(f) = fit {
                                let (wt, vt) = f.global[gi];
                                dq += wt.cross(&q.coords) + vt;
                            }
                            let d = dp * (dq - (wi.cross(&q.coords) + vi));
                            jl[(2 * k, gi)] = d.x;
                            jl[(2 * k + 1, gi)] = d.y;
                        }
                        for (n_i, (ki, _)) in intr.iter().enumerate() {
                            jl[(2 * k, intr_start + n_i)] = proj.d_intrinsics[(0, *ki)];
                            jl[(2 * k + 1, intr_start + n_i)] = proj.d_intrinsics[(1, *ki)];
                        }
                        let pose_j = s.image_poses[self.train[j]];
                        for (n_p, (c, _)) in pj.iter().enumerate() {
                            let dpc = if *c < 3 {
                                unit(*c).cross(
                                    &(pose_j.rotation * self.problem.object_points[k].coords),
                                )
                            } else {
                                unit(c - 3)
                            };
                            let d = dp * (rt * (frames[j].cam.rotation * dpc));
                            jl[(2 * k, pose_start + n_p)] = d.x;
                            jl[(2 * k + 1, pose_start + n_p)] = d.y;
                        }
                        if let Some(f) = fit {
                            for (n_f, (_, (wt, vt))) in f.poses.iter().enumerate() {
                                let d = dp * (wt.cross(&q.coords) + vt);
                                jl[(2 * k, fit_start + n_f)] += d.x;
                                jl[(2 * k + 1, fit_start + n_f)] += d.y;
                            }
                        }
                    }
                    if let Some((a, b)) = block.as_mut() {
                        let jtj = jl.tr_mul(&jl);
                        let jtr = jl.tr_mul(&rl);
                        for (x, &cx) in cols.iter().enumerate() {
                            b[cx] += jtr[x];
                            for (y, &cy) in cols.iter().enumerate() {
                                a[(cx, cy)] += jtj[(x, y)];
                            }
                        }
                    }
                }
                (cost, block)
            })
            .collect();
        let mut jtj = DMatrix::zeros(if jac { n } else { 0 }, if jac { n } else { 0 });
        let mut jtr = DVector::zeros(if jac { n } else { 0 });
        let mut cost = 0.0;
        for (c, a) in parts {
            cost += c;
            if let Some((a, b)) = a {
                jtj += a;
                jtr += b;
            }
        }
        Linearization { jtj, jtr, cost }
    }
}

/// Solves with the paper's method and preset.
pub fn solve_paper(
    mut problem: Problem,
    method: Method,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Solution, SolveError> {
    let t0 = Instant::now();
    let mut depth_skipped = Vec::new();
    if method == Method::Rgbd {
        // Training images need depth at every corner.
        problem.observations.retain(|o| {
            if o.split != super::problem::Split::Train {
                return true;
            }
            let ok = o.depth.as_ref().is_some_and(|d| {
                o.corners.iter().all(|c| {
                    let (x, y) = (c[0].round(), c[1].round());
                    x >= 0.0
                        && y >= 0.0
                        && x < d.width() as f64
                        && y < d.height() as f64
                        && d.get_pixel(x as u32, y as u32)[0] > 0
                })
            });
            if !ok {
                depth_skipped.push(super::problem::Skipped {
                    id: o.id.clone(),
                    reason: "no depth at every corner (rgbd needs a depth image)".into(),
                });
            }
            ok
        });
        if problem.train().is_empty() {
            return Err(SolveError::Unsupported("method 'rgbd' needs depth images: simulate with --depth or capture with a depth camera".into()));
        }
    }
    let (mut state, mut skipped) = initialize(
        &mut problem,
        opts.nominal_intrinsics,
        opts.nominal_hand_eye,
        opts.kinematics.as_ref(),
    )?;
    skipped.extend(depth_skipped);
    let train = problem.train();
    // Camera-only calibration on the training images: the intrinsics a user of the
    // paper's method would have from OpenCV, and the per-image poses under them.
    let corners: Vec<Vec<[f64; 2]>> = train
        .iter()
        .map(|&o| problem.observations[o].corners.clone())
        .collect();
    let poses: Vec<Pose> = train.iter().map(|&o| state.image_poses[o]).collect();
    let (k, poses, _) = calibrate_camera(
        &problem.object_points,
        &corners,
        state.intrinsics,
        poses,
        &[false; 9],
    );
    state.intrinsics = k;
    for (&o, p) in train.iter().zip(poses) {
        state.image_poses[o] = p;
    }
    let init_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let joints = problem.model.joints();
    let blocks = Blocks {
        kinematics: true,
        hand_eye: true,
        intrinsics: !matches!(method, Method::PaperSmall | Method::Rgbd),
        boards: false,
        image_poses: method == Method::PaperFull,
        compliance: false,
    };
    let mut layout = Layout::new(
        &state.mdh,
        problem.placements,
        problem.observations.len(),
        blocks,
        &|id| match id {
            super::state::ParamId::Kin(row, kind) if !paper_dh_set(row, kind, joints) => {
                Some("not in the paper's 23-parameter DH set".into())
            }
            _ => None,
        },
    );
    // Image poses exist only for training images in this objective.
    for p in &mut layout.params {
        if let super::state::ParamId::Image(o, _) = p.id
            && problem.observations[o].split != super::problem::Split::Train
        {
            p.fixed_reason = Some("test image".into());
        }
    }
    layout.reindex();
    let mut global_cols: Vec<usize> = layout.kin_cols.iter().flatten().copied().collect();
    global_cols.extend(layout.he_cols.iter().flatten().copied());
    let points_cam = (method == Method::Rgbd).then(|| {
        train
            .iter()
            .map(|&o| {
                let ob = &problem.observations[o];
                ob.depth
                    .as_ref()
                    .and_then(|d| lift_depth(&state.intrinsics, d, &ob.corners))
                    .unwrap_or_else(|| {
                        problem
                            .object_points
                            .iter()
                            .map(|x| (state.image_poses[o] * x).coords)
                            .collect()
                    })
            })
            .collect()
    });
    let eval = PaperEval {
        problem: &problem,
        layout: &layout,
        train: &train,
        global_cols,
        points_cam,
    };
    let initial = eval.evaluate(&state, false).cost;
    let n_res = train.len() * (train.len() - 1) * problem.object_points.len() * 2;
    let rms0 = (2.0 * initial / n_res as f64).sqrt();
    let (s, rep) = minimize(
        state,
        &|s| eval.evaluate(s, true),
        &|s| eval.evaluate(s, false).cost,
        &|s, d| layout.apply(s, d),
        &opts.lm,
        progress,
    );
    state = s;
    if !rep.final_cost.is_finite() {
        return Err(SolveError::Diverged(format!("cost {}", rep.final_cost)));
    }
    let lin = eval.evaluate(&state, true);
    let covariance = Covariance::new(&lin.jtj, 2.0 * lin.cost, n_res);
    let rms1 = (2.0 * rep.final_cost / n_res as f64).sqrt();
    // Board poses are not part of this objective; report them as the mean over images.
    for p in 0..problem.placements {
        let est: Vec<Pose> = train
            .iter()
            .filter(|&&o| problem.observations[o].placement == p)
            .map(|&o| problem.t_base_ee(&state, o) * state.t_ee_cam * state.image_poses[o])
            .collect();
        state.boards[p] = super::init::mean_pose(&est);
    }
    let n_corners = problem.object_points.len();
    let mask = vec![vec![true; n_corners]; problem.observations.len()];
    let _ = ba_evaluate(&problem, &train, &state, &layout, Loss::None, &mask, false);
    let correlations = covariance
        .as_ref()
        .map(|c| c.strongest(&layout, 5))
        .unwrap_or_default();
    drop(eval);
    Ok(Solution {
        method,
        state,
        layout,
        problem,
        mask,
        skipped,
        outliers: vec![],
        unidentifiable: vec![],
        covariance,
        rms_px: (rms0, rms1),
        lm: Some(rep),
        timings: Timings {
            init_ms,
            solve_ms: t1.elapsed().as_secs_f64() * 1e3,
        },
        correlations,
        noise: None,
        noise_estimated: false,
        model_check: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::WorldOptions;
    use rand::{Rng, SeedableRng};

    /// Gradient `Jᵀr` of the paper objective against central differences of the cost,
    /// at a perturbed state (non-zero residuals), for every preset's parameter blocks.
    #[test]
    fn paper_gradient_matches_central_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let opts = WorldOptions {
            placements: 2,
            ..Default::default()
        };
        // Noise-free corners: the simulator's corner-level session builder.
        let (world, problem) = crate::experiments::corner_problem(&opts, 4, 3, 0, 0.0).unwrap();
        let train = problem.train();
        let mut state = State {
            mdh: world.true_mdh.clone(),
            t_ee_cam: world.t_ee_cam,
            intrinsics: world.intrinsics,
            boards: world.boards.clone(),
            image_poses: train
                .iter()
                .map(|&o| {
                    let q = problem.observations[o].joints.as_ref().unwrap();
                    world.t_base_cam(q).unwrap().inverse()
                        * world.boards[problem.observations[o].placement]
                })
                .collect(),
            pose_errors: Vec::new(),
            compliance: Vec::new(),
        };
        // Move away from the optimum.
        state.t_ee_cam = perturb(
            &state.t_ee_cam,
            &Vector3::new(0.002, -0.001, 0.003),
            &Vector3::new(0.001, 0.002, -0.001),
        );
        for p in &mut state.image_poses {
            *p = perturb(
                p,
                &Vector3::new(rng.random_range(-0.003..0.003), 0.002, -0.001),
                &Vector3::new(0.001, -0.002, 0.0015),
            );
        }
        state.intrinsics.fx += 3.0;
        let joints = problem.model.joints();
        let blocks = Blocks {
            kinematics: true,
            hand_eye: true,
            intrinsics: true,
            boards: false,
            image_poses: true,
            compliance: false,
        };
        let layout = Layout::new(
            &state.mdh,
            2,
            problem.observations.len(),
            blocks,
            &|id| match id {
                super::super::state::ParamId::Kin(row, kind)
                    if !paper_dh_set(row, kind, joints) =>
                {
                    Some("preset".into())
                }
                _ => None,
            },
        );
        let mut global_cols: Vec<usize> = layout.kin_cols.iter().flatten().copied().collect();
        global_cols.extend(layout.he_cols.iter().flatten().copied());
        let eval = PaperEval {
            problem: &problem,
            layout: &layout,
            train: &train,
            global_cols,
            points_cam: None,
        };
        let lin = eval.evaluate(&state, true);
        assert!(lin.cost > 1.0);
        for c in 0..layout.n_free {
            let h = 1e-7;
            let mut d = DVector::zeros(layout.n_free);
            d[c] = h;
            let plus = eval.evaluate(&layout.apply(&state, &d), false).cost;
            d[c] = -h;
            let minus = eval.evaluate(&layout.apply(&state, &d), false).cost;
            let fd = (plus - minus) / (2.0 * h);
            let an = lin.jtr[c];
            assert!(
                (fd - an).abs() < 1e-4 * (1.0 + an.abs()),
                "{}: fd {fd} analytic {an}",
                layout.column_name(c)
            );
        }
    }
}
