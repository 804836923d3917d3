//! `[data]`: where sessions and calibrations are stored, and the disk and database
//! limits of the store.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[data]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataSection {
    /// `dir`: where sessions and calibrations are stored.
    pub dir: PathBuf,
    /// `min_free_mb`: a capture session pauses when the data disk has less free space
    /// than this, MB.
    pub min_free_mb: u64,
    /// `reserve_mb`: size of the reserve file kept in `dir` and deleted when the disk
    /// fills up anyway, so the database can still record the pause, MB (0: none).
    pub reserve_mb: u64,
    /// `busy_timeout_ms`: how long a database write waits for another program's lock
    /// (a backup tool, an open `sqlite3` shell) before it gives up, ms.
    pub busy_timeout_ms: u64,
}

impl Default for DataSection {
    fn default() -> Self {
        DataSection {
            dir: PathBuf::from("armcal-data"),
            min_free_mb: 256,
            reserve_mb: 16,
            busy_timeout_ms: 10_000,
        }
    }
}

impl DataSection {
    /// Check `dir`, `reserve_mb`, `busy_timeout_ms` and `min_free_mb`; the error names
    /// the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        if self.dir.as_os_str().is_empty() {
            return invalid("data.dir", &self.dir, "must not be empty");
        }
        if self.reserve_mb > 4096 {
            return invalid(
                "data.reserve_mb",
                &self.reserve_mb,
                "must be at most 4096 (a few MB are enough for the database to record a pause)",
            );
        }
        if !(1..=600_000).contains(&self.busy_timeout_ms) {
            return invalid(
                "data.busy_timeout_ms",
                &self.busy_timeout_ms,
                "must be 1 to 600000 (10 minutes)",
            );
        }
        if self.min_free_mb > 1 << 20 {
            return invalid(
                "data.min_free_mb",
                &self.min_free_mb,
                "must be at most 1048576 (1 TB)",
            );
        }
        Ok(())
    }
}
