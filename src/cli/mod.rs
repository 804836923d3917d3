//! Command-line interface: one file per subcommand. Errors end here as one line plus
//! a hint, with a non-zero exit code.

mod common;
mod detect;
mod evaluate;
mod experiments;
#[cfg(feature = "franka")]
mod fake_franka;
mod fake_ur;
mod logging;
mod robot;
mod serve;
mod sim;
mod solve;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Joint calibration of robot kinematics, hand-eye and camera intrinsics.
#[derive(Parser)]
#[command(name = "armcal", version, about, long_about = None)]
pub struct Cli {
    /// Log lines on stderr: `human` or `json` (one object per line). Levels come from
    /// RUST_LOG (default `warn,armcal=info`).
    #[arg(long, global = true, env = "ARMCAL_LOG_FORMAT", value_enum, default_value_t = logging::LogFormat::Human)]
    log_format: logging::LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulation tools (ground-truth datasets).
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// Run the daemon: REST API and dashboard (default: the simulated cell).
    Serve(serve::ServeArgs),
    /// Read or move the configured robot (default: the simulated cell).
    #[command(subcommand)]
    Robot(robot::RobotCommand),
    /// Run a fake UR controller on 127.0.0.1 until Ctrl-C.
    FakeUr(fake_ur::FakeUrArgs),
    /// Run a fake Franka Panda controller on a loopback address until Ctrl-C.
    #[cfg(feature = "franka")]
    FakeFranka(fake_franka::FakeFrankaArgs),
    /// Plan collision-checked, observability-aware poses around a board.
    Plan(armcal::planner::cli::PlanArgs),
    /// Reproduce the paper's tables on a simulated cell and write a report.
    Experiments(experiments::ExperimentsArgs),
    /// Find chessboard corners in images.
    Detect(detect::DetectArgs),
    /// Calibrate from a dataset and write calibration.json.
    Solve(solve::SolveArgs),
    /// Evaluate a calibration on a dataset's test split (and against truth.json).
    Evaluate(evaluate::EvaluateArgs),
}

/// An error with a hint for the user.
#[derive(Debug)]
pub struct Hinted {
    /// The error.
    pub error: anyhow::Error,
    /// What to do about it.
    pub hint: &'static str,
}

impl std::fmt::Display for Hinted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.error)
    }
}

impl std::error::Error for Hinted {}

/// Attaches a hint to an error.
pub fn hint(error: impl Into<anyhow::Error>, hint: &'static str) -> anyhow::Error {
    anyhow::Error::new(Hinted {
        error: error.into(),
        hint,
    })
}

/// An error and its causes on one line, `outer: cause: ...`. A cause whose text the
/// line already holds is left out: the library's errors name their typed source in
/// their own message (`{path}: {source}`).
fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line.replace('\n', " ")
}

/// Runs the CLI.
pub fn run() -> ExitCode {
    let cli = Cli::parse();
    let result = logging::init(cli.log_format).and_then(|()| match cli.command {
        Command::Sim(c) => sim::run(c),
        Command::Detect(a) => detect::run(a),
        Command::Experiments(a) => experiments::run(a),
        Command::Plan(a) => armcal::planner::cli::run_cli(a),
        Command::Robot(c) => robot::run(c),
        Command::Serve(a) => serve::run(a),
        Command::FakeUr(a) => fake_ur::run(a),
        #[cfg(feature = "franka")]
        Command::FakeFranka(a) => fake_franka::run(a),
        Command::Solve(a) => solve::run(a),
        Command::Evaluate(a) => evaluate::run(a),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            match e.downcast_ref::<Hinted>() {
                Some(h) => eprintln!("hint: {}", h.hint),
                None => eprintln!("hint: run with --help for usage"),
            }
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_keeps_context_and_drops_a_repeated_source() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let e = anyhow::Error::new(armcal::config::ConfigError::Read {
            path: "a.toml".into(),
            source: std::sync::Arc::new(io),
        })
        .context("loading");
        assert_eq!(
            one_line(&e),
            "loading: cannot read config file a.toml: gone"
        );
        let e = anyhow::anyhow!("inner\nline").context("outer");
        assert_eq!(one_line(&e), "outer: inner line");
    }
}
