//! The observability curve of the planner (`armcal::planner::experiment`): the
//! point-in-camera error of random against observability-driven pose selection over a
//! range of pose counts, as a table and as JSON (the figures quoted in BENCHMARKS.md,
//! "Planner"). The default settings: Panda, one placement, 0.5 px noise, 10 worlds; a
//! few seconds in a release build, slow in a debug one:
//!
//! `cargo run --release --example observability_curve`

use armcal::planner::experiment::{CurveOptions, format_curve, observability_curve};

fn main() {
    let curve = match observability_curve(&CurveOptions::default()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    println!("{}", format_curve(&curve));
    match serde_json::to_string(&curve) {
        Ok(json) => println!("{json}"),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
