//! The `armcal` binary: parses the command line and dispatches to `cli`.

mod cli;

fn main() -> std::process::ExitCode {
    cli::run()
}
