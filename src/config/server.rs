//! `[server]`: where the HTTP server listens, and how many failed token checks an
//! address may make before it is refused.

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[server]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// `listen`: `address:port` of the HTTP server.
    pub listen: String,
    /// `auth_failure_limit`: failed token checks one client address may make within a
    /// minute before its requests get 429 until the minute ends (default
    /// [`ServerSection::DEFAULT_AUTH_FAILURE_LIMIT`]). Raise it only for a contract or
    /// load test that probes authentication on purpose (`scripts/schemathesis.sh`).
    pub auth_failure_limit: u32,
}

impl Default for ServerSection {
    fn default() -> Self {
        ServerSection {
            listen: "127.0.0.1:8080".into(),
            auth_failure_limit: Self::DEFAULT_AUTH_FAILURE_LIMIT,
        }
    }
}

impl ServerSection {
    /// Default of `auth_failure_limit`: slow enough that guessing a token is hopeless,
    /// loose enough for a technician who mistypes one a few times.
    pub const DEFAULT_AUTH_FAILURE_LIMIT: u32 = 10;

    /// Check `listen` and `auth_failure_limit`; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return invalid(
                "server.listen",
                &self.listen,
                "must be address:port, e.g. \"127.0.0.1:8080\"",
            );
        }
        if self.auth_failure_limit == 0 {
            // 0 would refuse every address before its first token check.
            return invalid(
                "server.auth_failure_limit",
                &self.auth_failure_limit,
                "must be at least 1, e.g. 10",
            );
        }
        Ok(())
    }
}
