//! The daemon's and the commands' log: `tracing` events of the library, written to
//! stderr (stdout stays the commands' output) as human-readable lines or, with
//! `--log-format json`, one JSON object per line (`timestamp`, `level`, `target`,
//! `fields` with `message`, the current `span` and the list of open `spans`). Levels
//! come from `RUST_LOG` (`armcal=debug`, `armcal::service=trace,warn`, ...); without
//! it, [`DEFAULT_FILTER`].

use super::hint;
use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;

/// Levels without `RUST_LOG`: armcal's own notices (sessions resumed, pauses, faults,
/// scheduler runs), warnings and errors of the libraries below it (sqlx's slow
/// statements, ...).
pub const DEFAULT_FILTER: &str = "warn,armcal=info";

/// How log lines are written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event: time, level, spans with their fields, message.
    #[default]
    Human,
    /// One JSON object per line, for log collectors.
    Json,
}

/// Installs the global subscriber; called once, before a command runs. An invalid
/// `RUST_LOG` is an error (silently logging less than asked hides what was wanted).
pub fn init(format: LogFormat) -> anyhow::Result<()> {
    let filter = match std::env::var("RUST_LOG") {
        Ok(s) if !s.trim().is_empty() => EnvFilter::try_new(&s).map_err(|e| {
            hint(
                anyhow::anyhow!("RUST_LOG '{s}': {e}"),
                "set RUST_LOG to directives like 'armcal=debug' or 'info', or unset it",
            )
        })?,
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    // A second subscriber (tests calling `run` twice) is refused; the first stays.
    let _ = match format {
        LogFormat::Human => builder
            .with_ansi(std::io::stderr().is_terminal())
            .try_init(),
        LogFormat::Json => builder
            .json()
            .with_current_span(true)
            .with_span_list(true)
            .try_init(),
    };
    Ok(())
}
