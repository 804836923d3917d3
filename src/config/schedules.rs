//! `[schedules]`: thresholds of a scheduled re-calibration run's verdict and the MES
//! webhook its result goes to.

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[schedules]`: what a scheduled re-calibration run compares against and where its
/// result goes (the daemon's scheduler applies these thresholds to each run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SchedulesSection {
    /// `drift_mm`: verdict `drift` when the mean prediction drift between the new and
    /// the active calibration exceeds this, mm.
    pub drift_mm: f64,
    /// `drift_max_mm`: verdict `drift` when the largest sampled drift exceeds this, mm.
    pub drift_max_mm: f64,
    /// `error_mm`: verdict `drift` when the active calibration's mean 3D error (the
    /// paper's metric) on the new session's test captures exceeds this, mm.
    pub error_mm: f64,
    /// `max_rms_px`: verdict `failed` (new data not trusted, nothing activated) when the
    /// new calibration's training RMS exceeds this, px.
    pub max_rms_px: f64,
    /// `run_timeout_s`: a run whose session and solve take longer is aborted, s.
    pub run_timeout_s: f64,
    /// `webhook_url`: `http://` URL the result JSON of every run is POSTed to; unset:
    /// no webhook.
    pub webhook_url: Option<String>,
    /// `webhook_retries`: retries after a failed first attempt.
    pub webhook_retries: u32,
    /// `webhook_backoff_s`: wait before the first retry, s; doubled before each next.
    pub webhook_backoff_s: f64,
    /// `webhook_timeout_s`: time limit of one attempt, s.
    pub webhook_timeout_s: f64,
    /// `webhook_secret`: when set (at least 16 characters), every delivery is signed
    /// with HMAC-SHA256 of `"<timestamp>.<body>"` (header `X-Armcal-Signature`) so the
    /// MES can check it came from this daemon. Better given as `ARMCAL__SCHEDULES__WEBHOOK_SECRET` than in the file.
    pub webhook_secret: Option<Secret>,
}

/// A secret from the configuration: serialised as is (environment overrides pass the
/// configuration through TOML), but never shown by `Debug`, so it cannot end up in a
/// log line.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Secret(pub String);

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("\"<redacted>\"")
    }
}

impl Default for SchedulesSection {
    fn default() -> Self {
        SchedulesSection {
            drift_mm: 0.5,
            drift_max_mm: 2.0,
            error_mm: 2.0,
            max_rms_px: 1.0,
            run_timeout_s: 3600.0,
            webhook_url: None,
            webhook_retries: 5,
            webhook_backoff_s: 1.0,
            webhook_timeout_s: 10.0,
            webhook_secret: None,
        }
    }
}

impl SchedulesSection {
    /// Check the thresholds, timeouts and webhook keys; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        for (key, v) in [
            ("schedules.drift_mm", self.drift_mm),
            ("schedules.drift_max_mm", self.drift_max_mm),
            ("schedules.error_mm", self.error_mm),
            ("schedules.max_rms_px", self.max_rms_px),
            ("schedules.run_timeout_s", self.run_timeout_s),
            ("schedules.webhook_timeout_s", self.webhook_timeout_s),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return invalid(key, &v, "must be a positive number");
            }
        }
        if !(self.webhook_backoff_s >= 0.0 && self.webhook_backoff_s <= 3600.0) {
            return invalid(
                "schedules.webhook_backoff_s",
                &self.webhook_backoff_s,
                "must be in [0, 3600] s, e.g. 1.0",
            );
        }
        if self.webhook_retries > 20 {
            return invalid(
                "schedules.webhook_retries",
                &self.webhook_retries,
                "must be at most 20 (the wait doubles with each retry)",
            );
        }
        if let Some(secret) = &self.webhook_secret
            && secret.0.len() < 16
        {
            return invalid(
                "schedules.webhook_secret",
                &secret,
                "must be at least 16 characters; generate one, e.g. with `openssl rand -hex 32`",
            );
        }
        if let Some(url) = &self.webhook_url {
            let ok = url
                .strip_prefix("http://")
                .is_some_and(|rest| !rest.is_empty() && !rest.starts_with('/'));
            if !ok {
                return invalid(
                    "schedules.webhook_url",
                    url,
                    "must be an http:// URL with a host, e.g. \"http://mes.local:8000/armcal\"; https is not built in (use a TLS-terminating proxy on the cell's network)",
                );
            }
        }
        Ok(())
    }
}
