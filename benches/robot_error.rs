//! Robot pose error in the solve, for BENCHMARKS.md: `cargo bench --bench robot_error`.
//!
//! Corner-level sessions (true corners plus 0.2 px Gaussian noise, the corner error of
//! a D435-like colour frame) on the default Panda cell, once with an exact arm and once
//! with a real arm's error sources (`ArmImperfections::realistic`: compliance under
//! gravity with a non-linear stiffness, lost motion, encoder noise, residual motion at
//! the exposure, thermal growth). Each is solved with the robot's poses taken as exact
//! and with a pose error per capture whose noise levels the solve estimates; the true
//! point-in-camera error is measured against each test capture's *true* flange pose.
//! Then the solve times of both at 42 and 1000 images.

use std::collections::HashMap;

use armcal::calib::{
    Method, RobotNoise, Solution, SolveOptions, TruthMetrics, predicted_point_in_camera_rms_mm,
    solve, truth_metrics_at,
};
use armcal::experiments::{imperfect_corner_problem, solved_model, true_model};
use armcal::geometry::{HandEyeMethod, Pose};
use armcal::kinematics::RobotModel;
use armcal::sim::{ArmImperfections, World, WorldOptions};

/// Corner noise of the simulated sessions, px.
const NOISE_PX: f64 = 0.2;

struct Run {
    sol: Solution,
    truth: TruthMetrics,
    /// RMS of the true flange pose error against the true kinematics of the reported
    /// joints over the session, mm and degrees.
    flange_rms: (f64, f64),
}

fn arm(realistic: bool, opts: &WorldOptions) -> ArmImperfections {
    if realistic {
        ArmImperfections::realistic(&RobotModel::load(&opts.robot).expect("robot model"))
    } else {
        ArmImperfections::ideal()
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    method: Method,
    noise: RobotNoise,
    compliance: bool,
    realistic: bool,
    seed: u64,
    placements: usize,
    poses: usize,
    test: usize,
) -> Run {
    let opts = WorldOptions {
        placements,
        ..Default::default()
    };
    let (world, problem, true_poses) =
        imperfect_corner_problem(&opts, seed, poses, test, NOISE_PX, &arm(realistic, &opts))
            .expect("simulate");
    let flange_rms = flange_error_rms(&world, &problem, &true_poses);
    let by_id: HashMap<String, Option<Pose>> = problem
        .observations
        .iter()
        .map(|o| o.id.clone())
        .zip(true_poses)
        .collect();
    let opts = SolveOptions {
        robot_noise: noise,
        compliance,
        ..SolveOptions::default()
    };
    let sol = solve(problem, method, &opts, &mut |_, _| {}).expect("solve");
    // The solve may leave captures out: align the true poses by capture id.
    let at: Vec<Option<Pose>> = sol
        .problem
        .observations
        .iter()
        .map(|o| by_id.get(&o.id).copied().flatten())
        .collect();
    let truth = truth_metrics_at(&sol.problem, &solved_model(&sol), &true_model(&world), &at);
    Run {
        sol,
        truth,
        flange_rms,
    }
}

fn flange_error_rms(
    world: &World,
    problem: &armcal::calib::Problem,
    true_poses: &[Option<Pose>],
) -> (f64, f64) {
    let (mut t, mut r, mut n) = (0.0, 0.0, 0usize);
    for (o, tp) in problem.observations.iter().zip(true_poses) {
        let (Some(q), Some(tp)) = (&o.joints, tp) else {
            continue;
        };
        let reported = armcal::kinematics::fk(&world.true_mdh, q).expect("fk");
        let d = reported.inverse() * tp;
        t += d.translation.vector.norm_squared();
        r += d.rotation.angle().powi(2);
        n += 1;
    }
    let n = n.max(1) as f64;
    ((t / n).sqrt() * 1e3, (r / n).sqrt().to_degrees())
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn best_ms(n: usize, f: impl Fn() -> f64) -> f64 {
    (0..n).map(|_| f()).fold(f64::INFINITY, f64::min)
}

fn main() {
    // `cargo test --all-targets` runs this binary without `--bench`: a quick smoke run
    // that the pose-error solve runs on the imperfect cell and estimates a pose noise.
    if !std::env::args().any(|a| a == "--bench") {
        let r = run(Method::Ba, RobotNoise::estimate(), true, true, 1, 6, 7, 3);
        let robot = r.sol.noise.and_then(|n| n.robot).expect("estimated noise");
        assert!(robot.mm() > 0.0 && robot.mm().is_finite(), "{robot:?}");
        println!(
            "robot_error bench smoke run: {:.3} mm true error, estimated robot noise {:.3} mm / {:.4} deg; run `cargo bench --bench robot_error` for figures",
            r.truth.point_in_camera_mm.rmse,
            robot.mm(),
            robot.deg()
        );
        return;
    }
    // ROBOT_ERROR_SEEDS=N runs the accuracy table on seeds 1..=N (default 10).
    let n_seeds: u64 = std::env::var("ROBOT_ERROR_SEEDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let seeds: Vec<u64> = (1..=n_seeds).collect();
    println!(
        "## Accuracy on the exact and the imperfect cell ({} seeds, {NOISE_PX} px corners, 10 test poses per placement)",
        seeds.len()
    );
    println!(
        "| cell | images | method | robot poses | rms px | true point-in-camera mm (RMSE) | hand-eye mm | hand-eye deg | est. robot noise mm / deg | flange error RMS mm / deg |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for realistic in [false, true] {
        for poses in [7, 14] {
            for (method, noise, compliance, name) in [
                (Method::Ba, RobotNoise::Exact, false, "exact"),
                (Method::Ba, RobotNoise::estimate(), false, "estimated error"),
                (Method::Ba, RobotNoise::Exact, true, "exact, compliance"),
                (
                    Method::Ba,
                    RobotNoise::estimate(),
                    true,
                    "estimated error, compliance",
                ),
                (Method::HandEye, RobotNoise::Exact, false, "exact"),
                (
                    Method::HandEye,
                    RobotNoise::estimate(),
                    false,
                    "estimated error",
                ),
                (
                    Method::HandEyeClosedForm(HandEyeMethod::Park),
                    RobotNoise::Exact,
                    false,
                    "two-step (images, then Park)",
                ),
            ] {
                let runs: Vec<Run> = seeds
                    .iter()
                    .map(|&s| run(method, noise, compliance, realistic, s, 6, poses, 10))
                    .collect();
                let pick = |f: &dyn Fn(&Run) -> f64| mean(&runs.iter().map(f).collect::<Vec<_>>());
                let robot = |f: &dyn Fn(&armcal::calib::RobotSigma) -> f64| {
                    pick(&|r: &Run| {
                        r.sol
                            .noise
                            .and_then(|n| n.robot)
                            .map(|s| f(&s))
                            .unwrap_or(0.0)
                    })
                };
                println!(
                    "| {} | {} | {} | {name} | {:.3} | {:.3} | {:.3} | {:.4} | {} | {:.3} / {:.4} |",
                    if realistic { "imperfect" } else { "exact" },
                    poses * 6,
                    method.name(),
                    pick(&|r| r.sol.rms_px.1),
                    pick(&|r| r.truth.point_in_camera_mm.rmse),
                    pick(&|r| r.truth.hand_eye.translation_mm),
                    pick(&|r| r.truth.hand_eye.rotation_deg),
                    if noise.models_pose_error() {
                        format!("{:.3} / {:.4}", robot(&|s| s.mm()), robot(&|s| s.deg()))
                    } else {
                        "-".into()
                    },
                    pick(&|r| r.flange_rms.0),
                    pick(&|r| r.flange_rms.1),
                );
            }
        }
    }
    println!();
    println!(
        "## Covariance honesty, imperfect cell (20 seeds, 42 images, pose errors and compliance estimated)"
    );
    println!(
        "| seeds | predicted RMS mm (mean) | observed RMS mm (mean) | observed / predicted: min | median | max |"
    );
    println!("|---|---|---|---|---|---|");
    let mut ratios = Vec::new();
    let (mut predicted_sum, mut observed_sum) = (0.0, 0.0);
    for seed in 1..=20 {
        let r = run(
            Method::Ba,
            RobotNoise::estimate(),
            true,
            true,
            seed,
            6,
            7,
            10,
        );
        let test: Vec<Vec<f64>> = r
            .sol
            .problem
            .test()
            .iter()
            .filter_map(|&o| r.sol.problem.observations[o].joints.clone())
            .collect();
        let Some(predicted) = predicted_point_in_camera_rms_mm(&r.sol, &test) else {
            continue;
        };
        let observed = r.truth.point_in_camera_mm.rmse;
        predicted_sum += predicted;
        observed_sum += observed;
        ratios.push(observed / predicted);
    }
    ratios.sort_by(f64::total_cmp);
    if let (Some(lo), Some(hi)) = (ratios.first(), ratios.last()) {
        let n = ratios.len() as f64;
        println!(
            "| {} | {:.3} | {:.3} | {lo:.2} | {:.2} | {hi:.2} |",
            ratios.len(),
            predicted_sum / n,
            observed_sum / n,
            ratios[ratios.len() / 2]
        );
    }
    println!();
    println!("## Solve time, imperfect cell (seed 1), best of runs");
    println!(
        "| images | exact poses, rigid ms | pose errors and compliance estimated ms | ratio |"
    );
    println!("|---|---|---|---|");
    for (placements, poses, reps) in [(6, 7, 5), (10, 100, 2)] {
        let ms = |noise: RobotNoise, compliance: bool| {
            best_ms(reps, || {
                run(Method::Ba, noise, compliance, true, 1, placements, poses, 1)
                    .sol
                    .timings
                    .solve_ms
            })
        };
        let (exact, eiv) = (
            ms(RobotNoise::Exact, false),
            ms(RobotNoise::estimate(), true),
        );
        println!(
            "| {} | {exact:.1} | {eiv:.1} | {:.2} |",
            placements * poses,
            eiv / exact
        );
    }
}
