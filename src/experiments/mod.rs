//! Simulation experiments: corner-level simulated sessions (no rendering, for speed),
//! and measurements that compare solvers against the ground truth.

use crate::calib::{
    CameraArm, Observation, Problem, Solution, predicted_point_in_camera_rms_mm, truth_metrics,
};
use crate::dataset::Split;
use crate::sim::{World, WorldError, WorldOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A simulated session at the corner level: true corners plus Gaussian noise.
pub fn corner_problem(
    opts: &WorldOptions,
    seed: u64,
    poses: usize,
    test_poses: usize,
    noise_px: f64,
) -> Result<(World, Problem), WorldError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let world = World::new(opts, &mut rng)?;
    let noise =
        Normal::new(0.0, noise_px.max(0.0)).map_err(|e| WorldError::Options(e.to_string()))?;
    let mut observations = Vec::new();
    for p in 0..world.boards.len() {
        let mut prev: Option<Vec<f64>> = None;
        for k in 0..poses + test_poses {
            let q = world.sample_view(p, prev.as_deref(), &mut rng)?;
            prev = Some(q.clone());
            let truth = world.project_corners(&q, p)?.unwrap_or_default();
            let corners = truth
                .iter()
                .map(|c| [c[0] + noise.sample(&mut rng), c[1] + noise.sample(&mut rng)])
                .collect();
            observations.push(Observation {
                id: format!("p{p}-{k:03}"),
                placement: p,
                split: if k < poses { Split::Train } else { Split::Test },
                joints: Some(q),
                flange_pose: None,
                corners,
                depth: None,
                reversed: false,
            });
        }
    }
    let problem = Problem {
        model: world.model.clone(),
        board: world.board,
        image: world.image,
        observations,
        placements: world.boards.len(),
        object_points: world.board.object_points(),
        tracker: Vec::new(),
    };
    Ok((world, problem))
}

/// The world's true camera-arm model.
pub fn true_model(world: &World) -> CameraArm {
    let mut mdh = world.model.nominal.clone();
    mdh.rows = world.true_mdh.rows.clone();
    CameraArm {
        mdh,
        t_ee_cam: world.t_ee_cam,
        intrinsics: world.intrinsics,
    }
}

/// A solution's camera-arm model.
pub fn solved_model(sol: &Solution) -> CameraArm {
    CameraArm {
        mdh: sol.state.mdh.clone(),
        t_ee_cam: sol.state.t_ee_cam,
        intrinsics: sol.state.intrinsics,
    }
}

/// Observed RMS of the true point-in-camera error over the test pairs (mm) and the
/// covariance-predicted RMS over the same pairs (mm).
pub fn honesty(world: &World, sol: &Solution) -> Option<(f64, f64)> {
    let tm = truth_metrics(&sol.problem, &solved_model(sol), &true_model(world));
    let test: Vec<Vec<f64>> = sol
        .problem
        .test()
        .iter()
        .filter_map(|&o| sol.problem.observations[o].joints.clone())
        .collect();
    let predicted = predicted_point_in_camera_rms_mm(sol, &test)?;
    Some((tm.point_in_camera_mm.rmse, predicted))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{Method, SolveOptions, solve};

    /// Recovery of a seeded truth within a few reported σ, and the covariance-predicted
    /// point-in-camera error agreeing with the observed one (one seed: a loose factor 2
    /// here; the 20-seed ratio is a benchmark).
    #[test]
    fn ba_recovers_truth_within_reported_uncertainty() {
        let (world, problem) = corner_problem(&WorldOptions::default(), 7, 7, 5, 0.2).unwrap();
        let sol = solve(
            problem,
            Method::Ba,
            &SolveOptions::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let (observed, predicted) = honesty(&world, &sol).unwrap();
        assert!(observed < 3.0, "point-in-camera RMS {observed} mm");
        assert!(
            observed / predicted > 0.5 && observed / predicted < 2.0,
            "observed {observed} predicted {predicted}"
        );
        // Intrinsics are gauge-free: each within 4 reported σ.
        let cov = sol.covariance.as_ref().unwrap();
        for (k, name) in crate::camera_model::INTRINSIC_NAMES.iter().enumerate() {
            let c = sol.layout.intr_cols[k].unwrap();
            let err = sol.state.intrinsics.to_array()[k] - world.intrinsics.to_array()[k];
            assert!(
                err.abs() < 4.0 * cov.std(c),
                "{name}: error {err} vs σ {}",
                cov.std(c)
            );
        }
        // Hand-eye is far worse with nominal kinematics.
        let (_, problem) = corner_problem(&WorldOptions::default(), 7, 7, 5, 0.2).unwrap();
        let he = solve(
            problem,
            Method::HandEye,
            &SolveOptions::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let he_err = truth_metrics(&he.problem, &solved_model(&he), &true_model(&world))
            .point_in_camera_mm
            .mean;
        let ba_err = truth_metrics(&sol.problem, &solved_model(&sol), &true_model(&world))
            .point_in_camera_mm
            .mean;
        assert!(
            he_err > 5.0 * ba_err,
            "hand-eye {he_err} mm vs ba {ba_err} mm"
        );
    }
}
pub mod report;
