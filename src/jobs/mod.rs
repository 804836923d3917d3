//! What scheduled re-calibration needs besides the service: [`cron`] expressions and
//! their due times (UTC, with the missed-slot rule), the drift [`verdict`] rules, and
//! signed [`webhook`] delivery with retries. The scheduler loop that uses them, and
//! what one run does, are the service's (`crate::service`, its schedules owner).

pub mod cron;
pub mod verdict;
pub mod webhook;
