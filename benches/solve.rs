//! Solver figures for BENCHMARKS.md: `cargo bench --bench solve`.
//!
//! Corner-level simulated sessions (true corners + 0.2 px Gaussian noise) on the
//! default cell (Panda, 6 placements): solve times per method, `ba` scaling with the
//! number of images, accuracy against the truth over seeds, and the honesty of the
//! covariance over 20 seeds. Times are the solve itself (initialisation reported
//! separately), best of several runs, on whatever else the machine is doing.

use armcal::calib::{Method, Solution, SolveOptions, paper_metric, solve, truth_metrics};
use armcal::experiments::{corner_problem, honesty, solved_model, true_model};
use armcal::sim::WorldOptions;

fn run(
    method: Method,
    seed: u64,
    placements: usize,
    poses: usize,
    test: usize,
) -> (armcal::sim::World, Solution) {
    let opts = WorldOptions {
        placements,
        ..Default::default()
    };
    let (world, problem) = corner_problem(&opts, seed, poses, test, 0.2).expect("simulate");
    let sol = solve(problem, method, &SolveOptions::default(), &mut |_, _| {}).expect("solve");
    (world, sol)
}

fn best_of(n: usize, f: impl Fn() -> (f64, f64)) -> (f64, f64) {
    (0..n)
        .map(|_| f())
        .fold((f64::INFINITY, f64::INFINITY), |a, b| {
            (a.0.min(b.0), a.1.min(b.1))
        })
}

fn main() {
    // `cargo test --all-targets` runs this binary without `--bench`: a quick smoke run.
    if !std::env::args().any(|a| a == "--bench") {
        let (_, sol) = run(Method::Ba, 1, 6, 7, 10);
        assert!(sol.rms_px.1 < 0.3, "ba residual {}", sol.rms_px.1);
        println!(
            "solve bench smoke run: ba {:.1} ms; run `cargo bench --bench solve` for figures",
            sol.timings.solve_ms
        );
        return;
    }
    println!("## Solve time, default cell (6 placements x 7 poses, seed 1), best of runs");
    println!("| method | solve ms | init ms | ratio to ba |");
    println!("|---|---|---|---|");
    let mut ba_ms = 0.0;
    for (method, reps) in [
        (Method::Ba, 10),
        (Method::HandEye, 10),
        (Method::PaperSmall, 3),
        (Method::PaperMedium, 3),
        (Method::PaperFull, 2),
    ] {
        let (s, i) = best_of(reps, || {
            let (_, sol) = run(method, 1, 6, 7, 10);
            (sol.timings.solve_ms, sol.timings.init_ms)
        });
        if method == Method::Ba {
            ba_ms = s;
        }
        println!("| {} | {s:.1} | {i:.1} | {:.1} |", method.name(), s / ba_ms);
    }
    println!();
    println!("## ba scaling with the number of training images (10 placements)");
    println!("| images | solve ms | ms per image |");
    println!("|---|---|---|");
    for poses in [10, 30, 100] {
        let (s, _) = best_of(2, || {
            let (_, sol) = run(Method::Ba, 2, 10, poses, 1);
            (sol.timings.solve_ms, 0.0)
        });
        println!(
            "| {} | {s:.1} | {:.3} |",
            poses * 10,
            s / (poses * 10) as f64
        );
    }
    println!();
    println!("## Accuracy against truth (seeds 1-5, 42 training images, 0.2 px noise)");
    println!(
        "| method | point-in-camera mean mm | same-placement mean mm | test 2D px | test 3D mm | test 2D px under truth |"
    );
    println!("|---|---|---|---|---|---|");
    for method in [
        Method::Ba,
        Method::HandEye,
        Method::PaperSmall,
        Method::PaperMedium,
        Method::PaperFull,
    ] {
        let mut acc = [0.0; 5];
        for seed in 1..=5 {
            let (world, sol) = run(method, seed, 6, 7, 10);
            let tm = truth_metrics(&sol.problem, &solved_model(&sol), &true_model(&world));
            let pm = paper_metric(&sol.problem, &solved_model(&sol));
            let pt = paper_metric(&sol.problem, &true_model(&world));
            for (a, v) in acc.iter_mut().zip([
                tm.point_in_camera_mm.mean,
                tm.point_in_camera_same_placement_mm.mean,
                pm.err2d_px.mean,
                pm.err3d_mm.mean,
                pt.err2d_px.mean,
            ]) {
                *a += v / 5.0;
            }
        }
        println!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            method.name(),
            acc[0],
            acc[1],
            acc[2],
            acc[3],
            acc[4]
        );
    }
    println!();
    println!("## Honesty of the covariance (ba, 20 seeds)");
    let mut ratios = Vec::new();
    for seed in 100..120 {
        let (world, sol) = run(Method::Ba, seed, 6, 7, 10);
        if let Some((observed, predicted)) = honesty(&world, &sol) {
            ratios.push(observed / predicted);
        }
    }
    let n = ratios.len() as f64;
    let mean = ratios.iter().sum::<f64>() / n;
    let rms_ratio = (ratios.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    ratios.sort_by(f64::total_cmp);
    println!(
        "observed / predicted RMS point-in-camera error over {} seeds: mean {mean:.3}, RMS {rms_ratio:.3}, min {:.3}, max {:.3}",
        ratios.len(),
        ratios[0],
        ratios[ratios.len() - 1]
    );
}
