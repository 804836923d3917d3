//! `[sim]`: the simulated cell (used when `robot.kind` is `"sim"`).

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[sim]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    /// `seed`: the same seed gives the same world as `armcal sim dataset --seed`.
    pub seed: u64,
    /// `time_scale`: wall-clock seconds per simulated second (1 = real time, 0 = instant).
    pub time_scale: f64,
    /// `placements`: board placements around the robot.
    pub placements: usize,
    /// `ideal`: an exact arm and clean frames. Default false: the arm has a real arm's
    /// error sources (`sim::ArmImperfections::realistic`, with `[robot]`'s payload)
    /// and frames D435-like noise and blur (`sim::RenderOptions::d435`).
    pub ideal: bool,
}

impl Default for SimSection {
    fn default() -> Self {
        SimSection {
            seed: 0,
            time_scale: 1.0,
            placements: 6,
            ideal: false,
        }
    }
}

impl SimSection {
    /// Check `time_scale` and `placements`; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        if !(self.time_scale.is_finite() && self.time_scale >= 0.0) {
            return invalid(
                "sim.time_scale",
                &self.time_scale,
                "must be >= 0 (1 = real time, 0 = instant)",
            );
        }
        if self.placements == 0 {
            return invalid("sim.placements", &self.placements, "must be at least 1");
        }
        Ok(())
    }
}
