//! Profiling aid: `cargo run --release --example ba_profile [reps]` solves the
//! default simulated cell (seed 1) with `ba` repeatedly and prints the solve times,
//! iterations and linearisation counts, for use under `perf record`.

use armcal::calib::{Method, SolveOptions, solve};
use armcal::experiments::corner_problem;
use armcal::sim::WorldOptions;

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let (_, problem) =
        corner_problem(&WorldOptions::default(), 1, 7, 10, 0.2).expect("simulate the cell");
    let mut times = Vec::new();
    for _ in 0..reps {
        let first = times.is_empty();
        let sol = solve(
            problem.clone(),
            Method::Ba,
            &SolveOptions::default(),
            &mut |i, c| {
                if first && std::env::var_os("BA_PROFILE_TRACE").is_some() {
                    println!("  iteration {i}: cost {c:.12e}");
                }
            },
        )
        .expect("solve");
        times.push(sol.timings.solve_ms);
        if times.len() == 1 {
            let lm = sol.lm.expect("lm report");
            println!(
                "iterations {} rms {:.4} -> {:.4} px, outliers {}",
                lm.iterations,
                sol.rms_px.0,
                sol.rms_px.1,
                sol.outliers.len()
            );
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "ba solve ms over {reps} runs: min {:.2} median {:.2} max {:.2}",
        times[0],
        times[times.len() / 2],
        times[times.len() - 1]
    );
}
