//! `armcal experiments`: the paper's tables and sensitivity sweeps on a simulated cell,
//! written as `report.md`, `report.html`, `results.json` and PNG charts in `plots/`.

use armcal::experiments::{ExperimentOptions, Methods, run_experiments, write_report};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `armcal experiments`.
#[derive(Args)]
pub struct ExperimentsArgs {
    /// Directory for report.md, report.html, results.json and plots/*.png (created if
    /// missing).
    #[arg(long)]
    out: PathBuf,
    /// Number of seeds (default 5; 1 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    first_seed: u64,
    /// Few seeds and coarse sweeps: well under a minute in a release build.
    #[arg(long)]
    quick: bool,
    /// Print no progress lines.
    #[arg(long)]
    quiet: bool,
}

/// Runs the experiments and writes the report.
pub fn run(a: ExperimentsArgs) -> anyhow::Result<()> {
    let mut opts = if a.quick {
        ExperimentOptions::quick()
    } else {
        ExperimentOptions::default()
    };
    if let Some(n) = a.seeds {
        opts.seeds = n;
        opts.sweep_seeds = opts.sweep_seeds.min(n);
    }
    opts.first_seed = a.first_seed;
    let quiet = a.quiet;
    let results = run_experiments(&opts, &opts.main_cell(), &Methods::default(), &|line| {
        if !quiet {
            eprintln!("{line}");
        }
    })?;
    let figures = write_report(&results, &a.out)?;
    for f in figures.iter().map(|f| &f.figure) {
        if let Err(why) = &f.png {
            eprintln!("{}: not drawn: {why}", f.file);
        }
    }
    println!(
        "wrote {}, {}, {} and {} of {} PNGs in {} ({:.1} s)",
        a.out.join("report.md").display(),
        a.out.join("report.html").display(),
        a.out.join("results.json").display(),
        figures.iter().filter(|f| f.figure.png.is_ok()).count(),
        figures.len(),
        a.out
            .join(armcal::experiments::figures::PLOTS_DIR)
            .display(),
        results.elapsed_s
    );
    Ok(())
}
