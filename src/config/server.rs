//! `[server]`: where the HTTP server listens.

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[server]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// `listen`: `address:port` of the HTTP server.
    pub listen: String,
}

impl Default for ServerSection {
    fn default() -> Self {
        ServerSection {
            listen: "127.0.0.1:8080".into(),
        }
    }
}

impl ServerSection {
    /// Check `listen`; the error names the key.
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
        Ok(())
    }
}
