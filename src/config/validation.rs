//! `[validation]`: the approach validation move (paper Fig. 7).

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// `[validation]`: the approach validation move (paper Fig. 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationSection {
    /// `tool_centre_m`: the tool centre in the flange frame, metres; unset: the Franka
    /// Hand's `[0, 0, 0.1034]` for a Panda, the flange centre `[0, 0, 0]` otherwise.
    pub tool_centre_m: Option<[f64; 3]>,
    /// `standoff_m`: distance above the board origin along its normal, metres.
    pub standoff_m: f64,
    /// `pass_mm`: largest distance from the normal line (as the camera measures it at
    /// the end pose) for a pass, mm.
    pub pass_mm: f64,
}

impl Default for ValidationSection {
    fn default() -> Self {
        ValidationSection {
            tool_centre_m: None,
            standoff_m: crate::validation::PAPER_STANDOFF_M,
            pass_mm: 1.0,
        }
    }
}

impl ValidationSection {
    /// The tool centre in the flange frame for a robot model, metres.
    pub fn tool_centre_for(&self, model: &str) -> [f64; 3] {
        self.tool_centre_m.unwrap_or(if model == "panda" {
            [0.0, 0.0, 0.1034]
        } else {
            [0.0, 0.0, 0.0]
        })
    }

    /// Check `tool_centre_m`, `standoff_m` and `pass_mm`; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        if let Some(t) = self.tool_centre_m
            && !t.iter().all(|x| x.is_finite() && x.abs() <= 1.0)
        {
            return invalid(
                "validation.tool_centre_m",
                &t,
                "must be three finite numbers within ±1 m, e.g. [0, 0, 0.1034]",
            );
        }
        if !(self.standoff_m > 0.0 && self.standoff_m <= crate::validation::MAX_STANDOFF_M) {
            return invalid(
                "validation.standoff_m",
                &self.standoff_m,
                "must be in (0, 0.5] m, e.g. 0.05",
            );
        }
        if !(self.pass_mm > 0.0 && self.pass_mm.is_finite()) {
            return invalid(
                "validation.pass_mm",
                &self.pass_mm,
                "must be positive, e.g. 1.0",
            );
        }
        Ok(())
    }
}
