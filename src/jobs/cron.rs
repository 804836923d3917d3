//! Cron expressions, in UTC, through the `croner` crate: 5 fields (minute hour
//! day-of-month month day-of-week, Vixie-cron style) or 6 with a leading seconds field,
//! plus croner's extensions (`L`, `W`, `#`) and aliases such as `@daily`.
//!
//! # Missed slots
//! [`next_due`] is the first slot strictly after a reference time (when the schedule
//! was last fired, or last changed). If the daemon was down over several slots, that
//! first slot is in the past, the schedule fires once at once, and firing moves the
//! reference to "now": the slots missed in between are not run one by one. The same
//! rule covers a run that outlasts its interval.

use chrono::{DateTime, Utc};
use croner::Cron;
use croner::parser::{CronParser, Seconds};

/// Examples shown with a parse error.
pub const EXAMPLES: &str = "\"0 2 * * *\" (02:00 UTC every day), \"*/15 * * * *\" (every 15 minutes), \"*/10 * * * * *\" (every 10 s: 6 fields, seconds first)";

/// A cron expression that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{expr}' is not a cron expression: {message}")]
pub struct CronError {
    /// The expression as given.
    pub expr: String,
    /// The parser's message.
    pub message: String,
}

/// A parsed expression.
#[derive(Debug, Clone)]
pub struct CronSpec(Cron);

/// Parses an expression (5 or 6 fields, see the module doc).
pub fn parse(expr: &str) -> Result<CronSpec, CronError> {
    let err = |message: String| CronError {
        expr: expr.to_string(),
        message,
    };
    let trimmed = expr.trim();
    if trimmed.is_empty() {
        return Err(err("it is empty".into()));
    }
    let cron = CronParser::builder()
        .seconds(Seconds::Optional)
        .build()
        .parse(trimmed)
        .map_err(|e| err(e.to_string()))?;
    // An expression can parse and yet never match (e.g. 30 February).
    let spec = CronSpec(cron);
    if spec.next_after(now()).is_none() {
        return Err(err("it matches no time in the future".into()));
    }
    Ok(spec)
}

impl CronSpec {
    /// The first slot strictly after `t`, if any.
    pub fn next_after(&self, t: DateTime<Utc>) -> Option<DateTime<Utc>> {
        self.0.find_next_occurrence(&t, false).ok()
    }
}

/// The current time, UTC.
pub fn now() -> DateTime<Utc> {
    from_ms(crate::store::now_ms())
}

/// Milliseconds since the epoch as a UTC time (out of range: the epoch).
pub fn from_ms(ms: i64) -> DateTime<Utc> {
    DateTime::from_timestamp_millis(ms).unwrap_or(DateTime::UNIX_EPOCH)
}

/// The next due time of a schedule whose reference time (last fired, or last changed,
/// whichever is later) is `reference_ms`; may be in the past (module doc).
pub fn next_due(spec: &CronSpec, reference_ms: i64) -> Option<DateTime<Utc>> {
    spec.next_after(from_ms(reference_ms))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: &str) -> DateTime<Utc> {
        s.parse().unwrap()
    }

    #[test]
    fn five_and_six_fields_in_utc() {
        let daily = parse("0 2 * * *").unwrap();
        assert_eq!(
            daily.next_after(at("2025-03-01T01:59:00Z")),
            Some(at("2025-03-01T02:00:00Z"))
        );
        assert_eq!(
            daily.next_after(at("2025-03-01T02:00:00Z")),
            Some(at("2025-03-02T02:00:00Z")),
            "strictly after"
        );
        let every_second = parse("* * * * * *").unwrap();
        assert_eq!(
            every_second.next_after(at("2025-03-01T02:00:00.400Z")),
            Some(at("2025-03-01T02:00:01Z"))
        );
        assert!(parse("@hourly").is_ok());
    }

    #[test]
    fn bad_expressions_carry_the_parsers_message() {
        for bad in ["", "soon", "61 * * * *", "* * * *", "0 0 30 2 *"] {
            let e = parse(bad).unwrap_err();
            assert!(!e.message.is_empty(), "{bad}: {e}");
            assert_eq!(e.expr, bad);
        }
    }

    #[test]
    fn missed_slots_fire_once() {
        // Every minute; the daemon was down for an hour after the last firing.
        let spec = parse("* * * * *").unwrap();
        let fired = at("2025-03-01T10:00:00Z");
        let now = at("2025-03-01T11:00:30Z");
        let due = next_due(&spec, fired.timestamp_millis()).unwrap();
        assert_eq!(due, at("2025-03-01T10:01:00Z"));
        assert!(due <= now, "one catch-up run is due at once");
        // Firing now moves the reference: the next slot is in the future, so the
        // other 59 missed slots do not run.
        let next = next_due(&spec, now.timestamp_millis()).unwrap();
        assert_eq!(next, at("2025-03-01T11:01:00Z"));
        assert!(next > now);
    }
}
