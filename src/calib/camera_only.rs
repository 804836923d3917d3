//! Camera-only calibration: OpenCV's `calibrateCamera` objective, from the images alone.
//!
//! Unknowns: the 9 intrinsics (any of them can be held) and one `t_cam_board` per view;
//! cost: `½ Σ |π(K, dist, t_cam_board X) − x|²` over every corner of every view. No
//! robot pose enters, so the intrinsics it gives cannot absorb the arm's errors; the
//! solvers start from them.
//!
//! Each view's pose touches only its own corners, so every Levenberg-Marquardt step
//! eliminates the poses per view (6x6 Schur complements) and solves for the
//! intrinsics alone; the pose steps follow by back-substitution. Time and memory grow
//! linearly with the number of views.
//!
//! Pose steps are box-plus in the camera frame ([`crate::geometry::perturb`]):
//! `R' = Exp(ω) R`, `t' = t + v`, so `δp_cam = ω × (R X) + v`.

use super::lm::{Linearization, LmOptions, minimize};
use crate::camera_model::Intrinsics;
use crate::geometry::{Pose, perturb, skew};
use nalgebra::{DMatrix, DVector, Matrix6, Point3, SMatrix, Vector2, Vector3, Vector6};
use rayon::prelude::*;
use std::cell::RefCell;

/// The result of a camera-only calibration.
#[derive(Debug, Clone)]
pub struct CameraOnly {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// `t_cam_board` per view, in the order given.
    pub poses: Vec<Pose>,
    /// RMS reprojection error per image axis, px (OpenCV's "rms" divides by the number
    /// of corners instead: multiply by √2 to compare).
    pub rms_px: f64,
    /// Optimiser iterations.
    pub iterations: usize,
}

#[derive(Clone)]
struct S {
    k: Intrinsics,
    poses: Vec<Pose>,
}

/// One view's eliminated pose block: `δp = −A_pp⁻¹ (b_p + A_pk δk)`.
struct ViewBlock {
    a_pp_inv: Matrix6<f64>,
    a_pk: SMatrix<f64, 6, 9>,
    b_p: Vector6<f64>,
}

/// One view's cost and normal-equation blocks over (9 intrinsics, 6 pose): `A_kk`,
/// `A_kp`, `A_pp`, `b_k`, `b_p`.
type ViewTerms = (
    f64,
    SMatrix<f64, 9, 9>,
    SMatrix<f64, 9, 6>,
    Matrix6<f64>,
    SMatrix<f64, 9, 1>,
    Vector6<f64>,
);

/// Normal equations of one view over (all 9 intrinsics, its pose), and its cost.
fn view_terms(
    k: &Intrinsics,
    pose: &Pose,
    object: &[Point3<f64>],
    corners: &[[f64; 2]],
    jacobian: bool,
) -> ViewTerms {
    let mut a_kk = SMatrix::<f64, 9, 9>::zeros();
    let mut a_kp = SMatrix::<f64, 9, 6>::zeros();
    let mut a_pp = Matrix6::zeros();
    let mut b_k = SMatrix::<f64, 9, 1>::zeros();
    let mut b_p = Vector6::zeros();
    let mut cost = 0.0;
    for (x, obs) in object.iter().zip(corners) {
        let rx = pose.rotation * x.coords;
        let pc = rx + pose.translation.vector;
        let Ok(p) = k.project_with_jacobians(&pc) else {
            continue;
        };
        let r = p.pixel - Vector2::new(obs[0], obs[1]);
        cost += 0.5 * r.norm_squared();
        if !jacobian {
            continue;
        }
        let jk = p.d_intrinsics;
        let mut jp = SMatrix::<f64, 2, 6>::zeros();
        jp.fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(-(p.d_point * skew(&rx))));
        jp.fixed_view_mut::<2, 3>(0, 3).copy_from(&p.d_point);
        a_kk += jk.transpose() * jk;
        a_kp += jk.transpose() * jp;
        a_pp += jp.transpose() * jp;
        b_k += jk.transpose() * r;
        b_p += jp.transpose() * r;
    }
    (cost, a_kk, a_kp, a_pp, b_k, b_p)
}

/// Calibrates intrinsics and per-view poses from the views' corners (`object[k]` seen
/// at `views[v][k]`), starting from `initial` and `poses`; `fix[i]` holds intrinsic
/// `i` ([`crate::camera_model::INTRINSIC_NAMES`] order) at its start value.
pub fn calibrate_camera_only(
    object: &[Point3<f64>],
    views: &[Vec<[f64; 2]>],
    initial: Intrinsics,
    poses: Vec<Pose>,
    fix: &[bool; 9],
    lm: &LmOptions,
) -> CameraOnly {
    let free: Vec<usize> = (0..9).filter(|i| !fix[*i]).collect();
    let blocks: RefCell<Vec<ViewBlock>> = RefCell::new(Vec::new());
    let evaluate = |s: &S, jacobian: bool| -> (Linearization, Vec<ViewBlock>) {
        let parts: Vec<_> = s
            .poses
            .par_iter()
            .zip(views)
            .map(|(pose, c)| view_terms(&s.k, pose, object, c, jacobian))
            .collect();
        let n = free.len();
        let mut jtj = DMatrix::zeros(n, n);
        let mut jtr = DVector::zeros(n);
        let mut cost = 0.0;
        let mut out = Vec::with_capacity(parts.len());
        for (c, a_kk, a_kp, a_pp, b_k, b_p) in parts {
            cost += c;
            if !jacobian {
                continue;
            }
            // A view with a degenerate pose block contributes nothing but its cost.
            let reg = 1e-12 * a_pp.trace().max(1e-300);
            let a_pp_inv = (a_pp + Matrix6::identity() * reg)
                .cholesky()
                .map(|ch| ch.inverse())
                .unwrap_or_else(Matrix6::zeros);
            let red = a_kk - a_kp * a_pp_inv * a_kp.transpose();
            let rhs = b_k - a_kp * a_pp_inv * b_p;
            for (i, &fi) in free.iter().enumerate() {
                jtr[i] += rhs[fi];
                for (j, &fj) in free.iter().enumerate() {
                    jtj[(i, j)] += red[(fi, fj)];
                }
            }
            out.push(ViewBlock {
                a_pp_inv,
                a_pk: a_kp.transpose(),
                b_p,
            });
        }
        (Linearization { jtj, jtr, cost }, out)
    };
    let linearize = |s: &S| {
        let (lin, b) = evaluate(s, true);
        *blocks.borrow_mut() = b;
        lin
    };
    let cost = |s: &S| evaluate(s, false).0.cost;
    let apply = |s: &S, d: &DVector<f64>| {
        let mut a = s.k.to_array();
        let mut dk = SMatrix::<f64, 9, 1>::zeros();
        for (i, &fi) in free.iter().enumerate() {
            a[fi] += d[i];
            dk[fi] = d[i];
        }
        let b = blocks.borrow();
        let poses = s
            .poses
            .iter()
            .zip(b.iter())
            .map(|(p, v)| {
                let dp = -(v.a_pp_inv * (v.b_p + v.a_pk * dk));
                perturb(
                    p,
                    &Vector3::new(dp[0], dp[1], dp[2]),
                    &Vector3::new(dp[3], dp[4], dp[5]),
                )
            })
            .collect();
        S {
            k: Intrinsics::from_array(&a),
            poses,
        }
    };
    let (s, rep) = minimize(
        S { k: initial, poses },
        &linearize,
        &cost,
        &apply,
        lm,
        &mut |_, _| {},
    );
    let coords: usize = views.iter().map(|v| 2 * v.len()).sum();
    CameraOnly {
        intrinsics: s.k,
        poses: s.poses,
        rms_px: (2.0 * rep.final_cost / coords.max(1) as f64).sqrt(),
        iterations: rep.iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{PnpOptions, solve_pnp, zhang_intrinsics};

    /// Zhang + PnP starting values for a set of views.
    fn start(object: &[Point3<f64>], views: &[Vec<[f64; 2]>]) -> (Intrinsics, Vec<Pose>) {
        let plane: Vec<[f64; 2]> = object.iter().map(|p| [p.x, p.y]).collect();
        let pairs: Vec<_> = views.iter().map(|v| (plane.clone(), v.clone())).collect();
        let k = zhang_intrinsics(&pairs).unwrap();
        let poses = views
            .iter()
            .map(|v| {
                solve_pnp(&k, object, v, &PnpOptions::default())
                    .unwrap()
                    .pose
            })
            .collect();
        (k, poses)
    }

    #[test]
    fn agrees_with_the_dense_camera_calibration_of_the_paper_methods() {
        // Two implementations of the same objective (this one eliminates the poses,
        // the paper methods' one solves the dense system) reach the same optimum.
        let (_, problem) =
            crate::experiments::corner_problem(&crate::sim::WorldOptions::default(), 5, 6, 0, 0.3)
                .unwrap();
        let views: Vec<Vec<[f64; 2]>> = problem
            .observations
            .iter()
            .map(|o| o.corners.clone())
            .collect();
        let (k0, poses) = start(&problem.object_points, &views);
        let ours = calibrate_camera_only(
            &problem.object_points,
            &views,
            k0,
            poses.clone(),
            &[false; 9],
            &LmOptions::default(),
        );
        let (dense, _, rms) =
            crate::calib::calibrate_camera(&problem.object_points, &views, k0, poses, &[false; 9]);
        let a = ours.intrinsics.to_array();
        let b = dense.to_array();
        for i in 0..9 {
            assert!(
                (a[i] - b[i]).abs() <= 1e-6 * (1.0 + b[i].abs()),
                "intrinsic {i}: {} vs {}",
                a[i],
                b[i]
            );
        }
        assert!((ours.rms_px - rms).abs() < 1e-9, "{} vs {rms}", ours.rms_px);
    }

    #[test]
    fn reproduces_opencv_calibrate_camera_on_real_photos() {
        // OpenCV 5.1's calibrateCamera on its own detections of 13 real 640x480 photos
        // (tests/data/opencv_left): the same objective from the same corners must land
        // on the same optimum, well inside OpenCV's own standard deviations.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/opencv_left");
        let read = |name: &str| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
        };
        let corners = read("opencv_corners.json");
        let reference = &read("reference.json")["calibrateCamera"];
        let object: Vec<Point3<f64>> = (0..6)
            .flat_map(|r| (0..9).map(move |c| Point3::new(c as f64 * 0.025, r as f64 * 0.025, 0.0)))
            .collect();
        let mut names: Vec<&String> = corners["images"].as_object().unwrap().keys().collect();
        names.sort();
        let views: Vec<Vec<[f64; 2]>> = names
            .iter()
            .map(|n| {
                corners["images"][n.as_str()]["corners"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
                    .collect()
            })
            .collect();
        let (k0, poses) = start(&object, &views);
        let ours = calibrate_camera_only(
            &object,
            &views,
            k0,
            poses,
            &[false; 9],
            &LmOptions::default(),
        );
        let cv = |k: &str| reference[k].as_f64().unwrap();
        let d = reference["dist_k1_k2_p1_p2_k3"].as_array().unwrap();
        let d = |i: usize| d[i].as_f64().unwrap();
        let std = reference["std_intrinsics_fx_fy_cx_cy_k1_k2_p1_p2_k3"]
            .as_array()
            .unwrap();
        // INTRINSIC_NAMES order: fx fy cx cy k1 k2 p1 p2 k3; OpenCV's the same.
        let want = [
            cv("fx"),
            cv("fy"),
            cv("cx"),
            cv("cy"),
            d(0),
            d(1),
            d(2),
            d(3),
            d(4),
        ];
        let got = ours.intrinsics.to_array();
        for i in 0..9 {
            let s = std[i].as_f64().unwrap();
            assert!(
                (got[i] - want[i]).abs() < 0.05 * s,
                "intrinsic {i}: ours {} OpenCV {} (OpenCV std {s})",
                got[i],
                want[i]
            );
        }
        // OpenCV's rms is per corner: √2 times the per-axis figure.
        let cv_rms = cv("rms_px");
        assert!(
            (ours.rms_px * 2f64.sqrt() - cv_rms).abs() < 1e-4,
            "{} vs {cv_rms}",
            ours.rms_px * 2f64.sqrt()
        );
    }
}
