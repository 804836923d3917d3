//! Closed-form eye-in-hand calibration `A X = X B`.
//!
//! Inputs are, per capture i, the flange pose `t_base_ee[i]` and the board pose seen by
//! the camera `t_cam_board[i]`; the unknown is `X = t_ee_cam`. Motion pairs are formed
//! for every `i < j` (as OpenCV's `calibrateHandEye` does):
//! `A_ij = t_base_ee[j]^-1 t_base_ee[i]` (flange motion) and
//! `B_ij = t_cam_board[j] t_cam_board[i]^-1` (camera motion), so `A_ij X = X B_ij`.
//!
//! - Tsai-Lenz (1989): rotation from modified Rodrigues vectors `2 sin(θ/2) axis`,
//!   `skew(Pa + Pb) P' = Pb - Pa`, then translation from `(R_A - I) t = R t_B - t_A`.
//! - Park-Martin (1994): `M = Σ log(R_B) log(R_A)^T`, `R = (M^T M)^(-1/2) M^T`.
//! - Daniilidis (1999): dual quaternions; the solution spans the null space of a
//!   stacked `6K x 8` matrix, fixed by the unit-norm and orthogonality constraints.
//!
//! Every solver first checks that the motions can determine `X`: at least three poses,
//! enough rotation, and rotation axes that are not all parallel (Tsai-Lenz showed two
//! motions with non-parallel axes are needed).

use super::se3::{Pose, skew};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Quaternion, Rotation3, SymmetricEigen, Translation3,
    UnitQuaternion, Vector3, Vector4,
};

/// Closed-form hand-eye algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandEyeMethod {
    /// Tsai & Lenz 1989.
    Tsai,
    /// Park & Martin 1994 (the default: robust and simple).
    Park,
    /// Daniilidis 1999, dual quaternions.
    Daniilidis,
}

impl std::str::FromStr for HandEyeMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "tsai" => Ok(Self::Tsai),
            "park" => Ok(Self::Park),
            "daniilidis" => Ok(Self::Daniilidis),
            _ => Err(format!(
                "unknown hand-eye variant '{s}': use tsai, park or daniilidis"
            )),
        }
    }
}

/// Thresholds of the motion-diversity check.
#[derive(Debug, Clone, Copy)]
pub struct HandEyeOptions {
    /// Largest relative rotation must exceed this (radians).
    pub min_rotation: f64,
    /// Rotation axes must spread by at least this angle (radians).
    pub min_axis_spread: f64,
}

impl Default for HandEyeOptions {
    fn default() -> Self {
        Self {
            min_rotation: 5f64.to_radians(),
            min_axis_spread: 3f64.to_radians(),
        }
    }
}

/// Why a hand-eye problem cannot be solved.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HandEyeError {
    /// Input lists of different length or too short.
    #[error(
        "hand-eye needs at least 3 pose pairs with matching lists, got {ee} flange poses and {cam} board poses"
    )]
    TooFewPoses {
        /// Flange poses supplied.
        ee: usize,
        /// Board poses supplied.
        cam: usize,
    },
    /// The arm hardly rotated between captures.
    #[error(
        "degenerate motion: the largest rotation between any two captures is {max_deg:.2}° (need ≥ {min_deg:.1}°); rotate the wrist more between poses"
    )]
    InsufficientRotation {
        /// Largest relative rotation found, degrees.
        max_deg: f64,
        /// Required, degrees.
        min_deg: f64,
    },
    /// All rotation axes (nearly) parallel: the rotation about that axis is undetermined.
    #[error(
        "degenerate motion: the rotation axes between captures are nearly parallel (spread {spread_deg:.2}°, need ≥ {min_deg:.1}°); add poses that rotate about a different axis"
    )]
    NearParallelAxes {
        /// Spread of the rotation axes, degrees.
        spread_deg: f64,
        /// Required, degrees.
        min_deg: f64,
    },
    /// Numerical failure (should not happen on non-degenerate input).
    #[error("hand-eye solve failed numerically: {0}")]
    Numerical(String),
}

struct Motion {
    a: Pose,
    b: Pose,
}

fn motions(t_base_ee: &[Pose], t_cam_board: &[Pose]) -> Result<Vec<Motion>, HandEyeError> {
    motions_grouped(t_base_ee, t_cam_board, &vec![0; t_base_ee.len()])
}

/// Motion pairs `i < j` within each group (captures of one board placement).
fn motions_grouped(
    t_base_ee: &[Pose],
    t_cam_board: &[Pose],
    groups: &[usize],
) -> Result<Vec<Motion>, HandEyeError> {
    if t_base_ee.len() != t_cam_board.len()
        || t_base_ee.len() < 3
        || groups.len() != t_base_ee.len()
    {
        return Err(HandEyeError::TooFewPoses {
            ee: t_base_ee.len(),
            cam: t_cam_board.len(),
        });
    }
    let n = t_base_ee.len();
    let mut out = Vec::with_capacity(n * (n - 1) / 2);
    for i in 0..n {
        for j in i + 1..n {
            if groups[i] != groups[j] {
                continue;
            }
            out.push(Motion {
                a: t_base_ee[j].inverse() * t_base_ee[i],
                b: t_cam_board[j] * t_cam_board[i].inverse(),
            });
        }
    }
    Ok(out)
}

/// Checks that the flange motions can determine a hand-eye transform.
pub fn check_motion_diversity(
    t_base_ee: &[Pose],
    t_cam_board: &[Pose],
    opts: &HandEyeOptions,
) -> Result<(), HandEyeError> {
    check(&motions(t_base_ee, t_cam_board)?, opts)
}

fn check(ms: &[Motion], opts: &HandEyeOptions) -> Result<(), HandEyeError> {
    let max_angle = ms.iter().map(|m| m.a.rotation.angle()).fold(0.0, f64::max);
    if max_angle < opts.min_rotation {
        return Err(HandEyeError::InsufficientRotation {
            max_deg: max_angle.to_degrees(),
            min_deg: opts.min_rotation.to_degrees(),
        });
    }
    // Scatter of the axes of the significant rotations (sign-free through a a^T); the
    // second eigenvalue is about sin²(spread) when the axes fan out by `spread`.
    let mut scatter = Matrix3::zeros();
    let mut count = 0.0;
    for m in ms {
        if m.a.rotation.angle() < opts.min_rotation * 0.5 {
            continue;
        }
        if let Some(axis) = m.a.rotation.axis() {
            scatter += axis.into_inner() * axis.into_inner().transpose();
            count += 1.0;
        }
    }
    scatter /= count;
    let mut ev: Vec<f64> = SymmetricEigen::new(scatter)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    let spread = ev[1].max(0.0).sqrt().min(1.0).asin();
    if spread < opts.min_axis_spread {
        return Err(HandEyeError::NearParallelAxes {
            spread_deg: spread.to_degrees(),
            min_deg: opts.min_axis_spread.to_degrees(),
        });
    }
    Ok(())
}

/// Solves `A X = X B` for `X = t_ee_cam` with the chosen closed form.
pub fn solve_hand_eye(
    t_base_ee: &[Pose],
    t_cam_board: &[Pose],
    method: HandEyeMethod,
    opts: &HandEyeOptions,
) -> Result<Pose, HandEyeError> {
    solve_hand_eye_grouped(
        t_base_ee,
        t_cam_board,
        &vec![0; t_base_ee.len()],
        method,
        opts,
    )
}

/// Like [`solve_hand_eye`] for captures of several boards: `groups[i]` names the board
/// seen in capture i, and motion pairs are formed only within a group.
pub fn solve_hand_eye_grouped(
    t_base_ee: &[Pose],
    t_cam_board: &[Pose],
    groups: &[usize],
    method: HandEyeMethod,
    opts: &HandEyeOptions,
) -> Result<Pose, HandEyeError> {
    let ms = motions_grouped(t_base_ee, t_cam_board, groups)?;
    if ms.is_empty() {
        return Err(HandEyeError::TooFewPoses {
            ee: t_base_ee.len(),
            cam: t_cam_board.len(),
        });
    }
    check(&ms, opts)?;
    match method {
        HandEyeMethod::Tsai => tsai(&ms),
        HandEyeMethod::Park => park(&ms),
        HandEyeMethod::Daniilidis => daniilidis(&ms),
    }
}

/// Unit quaternion with non-negative scalar part (the canonical sign).
fn canonical_quat(r: &UnitQuaternion<f64>) -> Quaternion<f64> {
    let q = r.into_inner();
    if q.w < 0.0 { -q } else { q }
}

fn lstsq(a: DMatrix<f64>, b: DVector<f64>) -> Result<DVector<f64>, HandEyeError> {
    a.svd(true, true)
        .solve(&b, 1e-12)
        .map_err(|e| HandEyeError::Numerical(e.to_string()))
}

/// Translation from `(R_A - I) t = R t_B - t_A` stacked over all motions.
fn translation(ms: &[Motion], r: &Rotation3<f64>) -> Result<Vector3<f64>, HandEyeError> {
    let k = ms.len();
    let mut a = DMatrix::zeros(3 * k, 3);
    let mut b = DVector::zeros(3 * k);
    for (idx, m) in ms.iter().enumerate() {
        let ra = m.a.rotation.to_rotation_matrix().into_inner() - Matrix3::identity();
        a.view_mut((3 * idx, 0), (3, 3)).copy_from(&ra);
        let rhs = r * m.b.translation.vector - m.a.translation.vector;
        b.rows_mut(3 * idx, 3).copy_from(&rhs);
    }
    let t = lstsq(a, b)?;
    Ok(Vector3::new(t[0], t[1], t[2]))
}

fn pose(r: Rotation3<f64>, t: Vector3<f64>) -> Pose {
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn tsai(ms: &[Motion]) -> Result<Pose, HandEyeError> {
    let k = ms.len();
    let mut a = DMatrix::zeros(3 * k, 3);
    let mut b = DVector::zeros(3 * k);
    for (idx, m) in ms.iter().enumerate() {
        let pa = 2.0 * canonical_quat(&m.a.rotation).imag();
        let pb = 2.0 * canonical_quat(&m.b.rotation).imag();
        a.view_mut((3 * idx, 0), (3, 3))
            .copy_from(&skew(&(pa + pb)));
        b.rows_mut(3 * idx, 3).copy_from(&(pb - pa));
    }
    let p = lstsq(a, b)?;
    let p = Vector3::new(p[0], p[1], p[2]);
    // Eq. 14: scale back to the modified Rodrigues vector 2 sin(θ/2) axis.
    let p_cg = 2.0 * p / (1.0 + p.norm_squared()).sqrt();
    let q_imag = p_cg / 2.0;
    let w = (1.0 - q_imag.norm_squared()).max(0.0).sqrt();
    let q = UnitQuaternion::from_quaternion(Quaternion::from_parts(w, q_imag));
    let r = q.to_rotation_matrix();
    let t = translation(ms, &r)?;
    Ok(pose(r, t))
}

fn park(ms: &[Motion]) -> Result<Pose, HandEyeError> {
    let mut m = Matrix3::zeros();
    for mo in ms {
        let a = mo.a.rotation.scaled_axis();
        let b = mo.b.rotation.scaled_axis();
        m += b * a.transpose();
    }
    let mtm = m.transpose() * m;
    let eig = SymmetricEigen::new(mtm);
    let mut inv_sqrt = Matrix3::zeros();
    for i in 0..3 {
        let l = eig.eigenvalues[i];
        if l <= 0.0 {
            return Err(HandEyeError::Numerical(
                "rotation axes do not span 3D (M^T M singular)".into(),
            ));
        }
        inv_sqrt += eig.eigenvectors.column(i) * eig.eigenvectors.column(i).transpose() / l.sqrt();
    }
    let r = Rotation3::from_matrix_eps(
        &(inv_sqrt * m.transpose()),
        1e-12,
        100,
        Rotation3::identity(),
    );
    let t = translation(ms, &r)?;
    Ok(pose(r, t))
}

/// Dual quaternion `(q, q')` of a pose, `q' = ½ (0, t) q`, with `q.w ≥ 0`.
fn dual_quat(p: &Pose) -> (Quaternion<f64>, Quaternion<f64>) {
    let q = canonical_quat(&p.rotation);
    let t = Quaternion::from_parts(0.0, p.translation.vector);
    (q, (t * q) * 0.5)
}

fn daniilidis(ms: &[Motion]) -> Result<Pose, HandEyeError> {
    let k = ms.len();
    let mut t = DMatrix::zeros(6 * k, 8);
    for (idx, m) in ms.iter().enumerate() {
        let (qa, qa_d) = dual_quat(&m.a);
        let (qb, qb_d) = dual_quat(&m.b);
        let (a, b) = (qa.imag(), qb.imag());
        let (ad, bd) = (qa_d.imag(), qb_d.imag());
        let r = 6 * idx;
        t.view_mut((r, 0), (3, 1)).copy_from(&(a - b));
        t.view_mut((r, 1), (3, 3)).copy_from(&skew(&(a + b)));
        t.view_mut((r + 3, 0), (3, 1)).copy_from(&(ad - bd));
        t.view_mut((r + 3, 1), (3, 3)).copy_from(&skew(&(ad + bd)));
        t.view_mut((r + 3, 4), (3, 1)).copy_from(&(a - b));
        t.view_mut((r + 3, 5), (3, 3)).copy_from(&skew(&(a + b)));
    }
    let svd = t.svd(false, true);
    let v_t = svd
        .v_t
        .ok_or_else(|| HandEyeError::Numerical("SVD without V".into()))?;
    // The two right singular vectors of the smallest singular values span the solution.
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    if order.len() < 8 {
        return Err(HandEyeError::Numerical("too few equations".into()));
    }
    let v7 = v_t.row(order[6]).transpose();
    let v8 = v_t.row(order[7]).transpose();
    let u1 = Vector4::new(v7[0], v7[1], v7[2], v7[3]);
    let w1 = Vector4::new(v7[4], v7[5], v7[6], v7[7]);
    let u2 = Vector4::new(v8[0], v8[1], v8[2], v8[3]);
    let w2 = Vector4::new(v8[4], v8[5], v8[6], v8[7]);
    // q = λ1 v7 + λ2 v8 with q·q' = 0 (quadratic in s = λ1/λ2) and |q| = 1.
    let qa = u1.dot(&w1);
    let qb = u1.dot(&w2) + u2.dot(&w1);
    let qc = u2.dot(&w2);
    let disc = qb * qb - 4.0 * qa * qc;
    if disc < 0.0 || qa.abs() < 1e-300 {
        return Err(HandEyeError::Numerical(
            "no real solution for the dual-quaternion constraint".into(),
        ));
    }
    let s1 = (-qb + disc.sqrt()) / (2.0 * qa);
    let s2 = (-qb - disc.sqrt()) / (2.0 * qa);
    let val = |s: f64| s * s * u1.dot(&u1) + 2.0 * s * u1.dot(&u2) + u2.dot(&u2);
    let (s, v) = if val(s1) > val(s2) {
        (s1, val(s1))
    } else {
        (s2, val(s2))
    };
    let l2 = (1.0 / v).sqrt();
    let l1 = s * l2;
    let dq = v7 * l1 + v8 * l2;
    let q = Quaternion::new(dq[0], dq[1], dq[2], dq[3]);
    let qd = Quaternion::new(dq[4], dq[5], dq[6], dq[7]);
    let tq = (qd * q.conjugate()) * 2.0;
    let rot = UnitQuaternion::from_quaternion(q);
    Ok(Isometry3::from_parts(Translation3::from(tq.imag()), rot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_pose(rng: &mut impl Rng, rot: f64, trans: f64) -> Pose {
        Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-trans..trans),
                rng.random_range(-trans..trans),
                rng.random_range(-trans..trans),
            ),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-rot..rot),
                rng.random_range(-rot..rot),
                rng.random_range(-rot..rot),
            )),
        )
    }

    fn synthetic(n: usize) -> (Pose, Vec<Pose>, Vec<Pose>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let x = random_pose(&mut rng, 1.0, 0.1);
        let t_base_board = random_pose(&mut rng, 3.0, 1.0);
        let mut ee = vec![];
        let mut cam = vec![];
        for _ in 0..n {
            let t_base_ee = random_pose(&mut rng, 1.2, 0.5);
            let t_cam_board = (t_base_ee * x).inverse() * t_base_board;
            ee.push(t_base_ee);
            cam.push(t_cam_board);
        }
        (x, ee, cam)
    }

    #[test]
    fn all_methods_recover_exact_transform() {
        let (x, ee, cam) = synthetic(8);
        for m in [
            HandEyeMethod::Tsai,
            HandEyeMethod::Park,
            HandEyeMethod::Daniilidis,
        ] {
            let got = solve_hand_eye(&ee, &cam, m, &HandEyeOptions::default()).unwrap();
            let err = (got.to_homogeneous() - x.to_homogeneous()).abs().max();
            assert!(err < 1e-9, "{m:?}: {err}");
        }
    }

    #[test]
    fn detects_degenerate_motion() {
        let (_, ee, cam) = synthetic(2);
        assert!(matches!(
            solve_hand_eye(&ee, &cam, HandEyeMethod::Park, &HandEyeOptions::default()),
            Err(HandEyeError::TooFewPoses { .. })
        ));
        // Pure translations.
        let ee: Vec<Pose> = (0..5)
            .map(|i| Isometry3::translation(i as f64 * 0.1, 0.0, 0.0))
            .collect();
        let cam = ee.clone();
        assert!(matches!(
            solve_hand_eye(&ee, &cam, HandEyeMethod::Tsai, &HandEyeOptions::default()),
            Err(HandEyeError::InsufficientRotation { .. })
        ));
        // Rotations about one axis only.
        let ee: Vec<Pose> = (0..5)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(0.0, i as f64 * 0.1, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), i as f64 * 0.3),
                )
            })
            .collect();
        assert!(matches!(
            solve_hand_eye(
                &ee,
                &cam,
                HandEyeMethod::Daniilidis,
                &HandEyeOptions::default()
            ),
            Err(HandEyeError::NearParallelAxes { .. })
        ));
    }
}
