//! The robot's pose error as a measurement error (errors in variables).
//!
//! A real arm's flange is not exactly where forward kinematics of the reported joints
//! puts it (compliance, backlash, encoder resolution, timing, heat). Each training
//! capture `i` therefore gets a small unknown error `ξ_i = (ρ_i, φ_i)` in the flange
//! frame: the true flange pose is `t_base_ee(q_i) · E(ξ_i)` with `E(ξ) = [R(φ) | ρ]`,
//! `ρ` a translation (metres) and `φ` a rotation vector (radians, Rodrigues), and the
//! prior `ξ_i ~ N(0, diag(σ_t² I₃, σ_r² I₃))`. In the solver's pixel-unit cost the
//! prior adds `½ σ_px² (|ρ|²/σ_t² + |φ|²/σ_r²)` per capture.
//!
//! A pose error touches only its own capture's corners, so the solver eliminates it per
//! capture (a 6x6 Schur complement, like a board pose in bundle adjustment) and the
//! normal matrix of the global parameters keeps its size; see
//! [`super::problem::ba_evaluate_with`].

use crate::geometry::{Pose, skew};
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// Standard deviations of the per-capture pose error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RobotSigma {
    /// Translation of the flange, metres (per axis).
    pub translation_m: f64,
    /// Rotation of the flange, radians (per axis).
    pub rotation_rad: f64,
}

impl RobotSigma {
    /// From millimetres and degrees, the units people quote.
    pub fn from_mm_deg(mm: f64, deg: f64) -> Self {
        RobotSigma {
            translation_m: mm * 1e-3,
            rotation_rad: deg.to_radians(),
        }
    }
    /// Millimetres.
    pub fn mm(&self) -> f64 {
        self.translation_m * 1e3
    }
    /// Degrees.
    pub fn deg(&self) -> f64 {
        self.rotation_rad.to_degrees()
    }
}

/// How a solve treats the robot's reported poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobotNoise {
    /// Exact poses: only the pixels carry noise (the classic objective).
    Exact,
    /// A pose error per capture with these standard deviations.
    Fixed(RobotSigma),
    /// A pose error per capture whose standard deviations (and the pixel noise) are
    /// estimated from the data by variance-component estimation, never below `floor`.
    Estimate {
        /// Smallest standard deviations an estimate may take: poses known better than
        /// this count as exact (it keeps the estimate away from a zero variance, where
        /// the iteration would crawl).
        floor: RobotSigma,
    },
}

impl RobotNoise {
    /// Default floor of [`RobotNoise::Estimate`]: 1 µm and 0.1 millidegree, far below
    /// any arm's error and the image's resolution at calibration distances.
    pub const DEFAULT_FLOOR: RobotSigma = RobotSigma {
        translation_m: 1e-6,
        rotation_rad: 1.7453292519943295e-6,
    };
    /// Estimate the noise levels with the default floor.
    pub fn estimate() -> Self {
        RobotNoise::Estimate {
            floor: Self::DEFAULT_FLOOR,
        }
    }
    /// Whether captures carry a pose error.
    pub fn models_pose_error(&self) -> bool {
        !matches!(self, RobotNoise::Exact)
    }

    /// Parses the CLI and config form: `estimate`, `exact` (or `0`), or `MM,DEG`
    /// (standard deviations of the translation in millimetres and the rotation in
    /// degrees, both positive and finite).
    pub fn parse(text: &str) -> Result<Self, String> {
        let t = text.trim();
        match t {
            "estimate" => return Ok(Self::estimate()),
            "exact" | "0" | "0,0" => return Ok(RobotNoise::Exact),
            _ => {}
        }
        let parts: Vec<&str> = t.split(',').map(str::trim).collect();
        let [mm, deg] = parts.as_slice() else {
            return Err(format!(
                "robot sigma '{text}': use estimate, exact, or MM,DEG (e.g. 0.3,0.03)"
            ));
        };
        let num = |s: &str, what: &str| -> Result<f64, String> {
            let v: f64 = s
                .parse()
                .map_err(|_| format!("robot sigma '{text}': {what} '{s}' is not a number"))?;
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(format!(
                    "robot sigma '{text}': {what} must be positive (use exact for exact poses)"
                ))
            }
        };
        Ok(RobotNoise::Fixed(RobotSigma::from_mm_deg(
            num(mm, "millimetres")?,
            num(deg, "degrees")?,
        )))
    }
}

/// The prior weight of a pose error in the pixel-unit cost: `σ_px² Σ_robot⁻¹`
/// (diagonal, translation first).
pub fn prior_weight(sigma: &RobotSigma, pixel_sigma_px: f64) -> Matrix6<f64> {
    let s2 = pixel_sigma_px * pixel_sigma_px;
    let wt = s2 / (sigma.translation_m * sigma.translation_m);
    let wr = s2 / (sigma.rotation_rad * sigma.rotation_rad);
    Matrix6::from_diagonal(&Vector6::new(wt, wt, wt, wr, wr, wr))
}

/// Rotation of a rotation vector (Rodrigues).
pub fn rotation(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*phi)
}

/// `E(ξ) = [R(φ) | ρ]` for `ξ = (ρ, φ)`.
pub fn error_pose(xi: &Vector6<f64>) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xi[0], xi[1], xi[2]),
        rotation(&Vector3::new(xi[3], xi[4], xi[5])),
    )
}

/// Right Jacobian of SO(3): `R(φ + δ) ≈ R(φ) Exp(J_r(φ) δ)`.
pub fn so3_right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let k = skew(phi);
    if t < 1e-6 {
        // Series to second order; exact to rounding for the angles a pose error has.
        return Matrix3::identity() - 0.5 * k + k * k / 6.0;
    }
    let t2 = t * t;
    Matrix3::identity() - (1.0 - t.cos()) / t2 * k + (t - t.sin()) / (t2 * t) * k * k
}

/// The flange pose with its error, `t_base_ee · E(ξ)`, and the 6x6 map from a change
/// `δξ` to the spatial twist `(ω, v)` (base frame, see [`crate::kinematics::Twist`])
/// of that pose: `ω = R_true J_r(φ) δφ`, `v = R_fk δρ + p_true × ω`.
pub fn perturbed_pose(t_base_ee: &Pose, xi: &Vector6<f64>) -> (Pose, Matrix6<f64>) {
    let t_true = t_base_ee * error_pose(xi);
    let r_fk = t_base_ee.rotation.to_rotation_matrix().into_inner();
    let r_true = t_true.rotation.to_rotation_matrix().into_inner();
    let w_of_phi = r_true * so3_right_jacobian(&Vector3::new(xi[3], xi[4], xi[5]));
    let p = skew(&t_true.translation.vector);
    let mut m = Matrix6::zeros();
    // Rows 0..3: ω; rows 3..6: v. Columns 0..3: ρ; columns 3..6: φ.
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&w_of_phi);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&r_fk);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&(p * w_of_phi));
    (t_true, m)
}

/// The noise levels of a solve: what the pixels and the robot's poses are off by
/// beyond what the model explains.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseLevels {
    /// Corner noise, px (per image axis).
    pub pixel_px: f64,
    /// Robot pose error per capture, where modelled.
    pub robot: Option<RobotSigma>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twist_map_matches_finite_differences() {
        let t = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 0.5),
            UnitQuaternion::from_euler_angles(0.4, -0.7, 1.1),
        );
        let xi = Vector6::new(1e-3, -2e-3, 0.5e-3, 0.02, -0.01, 0.03);
        let (t0, m) = perturbed_pose(&t, &xi);
        let h = 1e-7;
        for c in 0..6 {
            let mut d = xi;
            d[c] += h;
            let (tp, _) = perturbed_pose(&t, &d);
            d[c] -= 2.0 * h;
            let (tm, _) = perturbed_pose(&t, &d);
            // The predicted twist moves t0 to tp (first order): compare on two points.
            let col = m.column(c);
            let w = Vector3::new(col[0], col[1], col[2]);
            let v = Vector3::new(col[3], col[4], col[5]);
            for x in [Vector3::zeros(), Vector3::new(0.1, 0.2, -0.3)] {
                let fd = ((tp * nalgebra::Point3::from(x)) - (tm * nalgebra::Point3::from(x)))
                    / (2.0 * h);
                let pt = (t0 * nalgebra::Point3::from(x)).coords;
                let an = w.cross(&pt) + v;
                assert!(
                    (fd - an).norm() < 1e-6,
                    "column {c}: fd {fd:?} analytic {an:?}"
                );
            }
        }
    }

    #[test]
    fn robot_noise_parses_its_three_forms_and_refuses_the_rest() {
        assert_eq!(RobotNoise::parse("estimate"), Ok(RobotNoise::estimate()));
        assert_eq!(RobotNoise::parse("exact"), Ok(RobotNoise::Exact));
        assert_eq!(RobotNoise::parse("0"), Ok(RobotNoise::Exact));
        assert_eq!(
            RobotNoise::parse(" 0.5, 0.05 "),
            Ok(RobotNoise::Fixed(RobotSigma::from_mm_deg(0.5, 0.05)))
        );
        for bad in ["", "0.5", "a,b", "-1,0.1", "0.5,0", "inf,1", "1,2,3"] {
            assert!(RobotNoise::parse(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn right_jacobian_matches_finite_differences_and_its_series() {
        for phi in [
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(1e-7, 2e-7, -1e-7),
            Vector3::new(0.0, 0.0, 0.0),
        ] {
            let jr = so3_right_jacobian(&phi);
            let h = 1e-7;
            for c in 0..3 {
                let mut d = Vector3::zeros();
                d[c] = h;
                let a = rotation(&(phi + d));
                let b = rotation(&(phi - d));
                let fd = (rotation(&phi).inverse() * a).scaled_axis()
                    - (rotation(&phi).inverse() * b).scaled_axis();
                let fd = fd / (2.0 * h);
                assert!((fd - jr.column(c)).norm() < 1e-7, "{phi:?} column {c}");
            }
        }
    }

    /// A corner-level session of the default cell whose true flange poses carry a
    /// random error of the given size (the reported joints stay as commanded), and the
    /// true errors.
    pub(crate) fn session_with_pose_errors(
        seed: u64,
        poses: usize,
        noise_px: f64,
        sigma: RobotSigma,
    ) -> (crate::sim::World, crate::calib::Problem, Vec<Vector6<f64>>) {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let opts = crate::sim::WorldOptions::default();
        let (world, mut problem) =
            crate::experiments::corner_problem(&opts, seed, poses, 3, 0.0).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1000);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut truth = Vec::new();
        for ob in &mut problem.observations {
            let xi = Vector6::from_fn(|i, _| {
                unit.sample(&mut rng)
                    * if i < 3 {
                        sigma.translation_m
                    } else {
                        sigma.rotation_rad
                    }
            });
            let q = ob.joints.as_ref().unwrap();
            let flange = crate::kinematics::fk(&world.true_mdh, q).unwrap() * error_pose(&xi);
            let cam_base = (flange * world.t_ee_cam).inverse();
            let board = world.boards[ob.placement];
            ob.corners = problem
                .object_points
                .iter()
                .map(|x| {
                    let p = cam_base * (board * x);
                    let px = world.intrinsics.project(&p.coords).unwrap();
                    [
                        px.x + noise_px * unit.sample(&mut rng),
                        px.y + noise_px * unit.sample(&mut rng),
                    ]
                })
                .collect();
            truth.push(xi);
        }
        (world, problem, truth)
    }

    #[test]
    fn noise_estimation_recovers_known_sigmas() {
        // Known pixel and pose noise: the variance-component estimate lands within
        // 20 % of each (the bound), on two seeds.
        let sigma = RobotSigma::from_mm_deg(0.3, 0.03);
        for seed in [1, 2] {
            let (_, problem, _) = session_with_pose_errors(seed, 14, 0.2, sigma);
            let sol = crate::calib::solve(
                problem,
                crate::calib::Method::Ba,
                &crate::calib::SolveOptions::default(),
                &mut |_, _| {},
            )
            .unwrap();
            let n = sol.noise.unwrap();
            let r = n.robot.unwrap();
            let within = |got: f64, want: f64| (got / want - 1.0).abs() < 0.2;
            assert!(within(n.pixel_px, 0.2), "seed {seed}: pixel {}", n.pixel_px);
            assert!(within(r.mm(), 0.3), "seed {seed}: robot {} mm", r.mm());
            assert!(within(r.deg(), 0.03), "seed {seed}: robot {} deg", r.deg());
        }
    }
}
