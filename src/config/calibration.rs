//! `[calibration]`: how the daemon's solves (API and scheduled) treat the data.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use crate::calib::RobotNoise;

/// `[calibration]`: how the daemon's solves treat the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationSection {
    /// `robot_sigma`: the arm's reported poses in every solve, as `armcal solve
    /// --robot-sigma` takes it: `"exact"` (only the pixels carry noise), `"estimate"`
    /// (a pose error per capture whose size the data tells), or `"MM,DEG"` such as
    /// `"0.3,0.03"` (a pose error per capture with these standard deviations per axis,
    /// mm and degrees, in the flange frame).
    pub robot_sigma: String,
    /// `compliance`: whether `ba` solves estimate each joint's compliance under gravity,
    /// as `armcal solve --compliance` does (needs a robot model with link masses; the
    /// gravity torques use `[robot] payload_kg` and `payload_com_m`).
    pub compliance: bool,
}

impl Default for CalibrationSection {
    fn default() -> Self {
        CalibrationSection {
            robot_sigma: "exact".into(),
            compliance: false,
        }
    }
}

impl CalibrationSection {
    /// `robot_sigma` parsed (checked by [`CalibrationSection::validate`]; exact if it
    /// does not parse).
    pub fn robot_noise(&self) -> RobotNoise {
        RobotNoise::parse(&self.robot_sigma).unwrap_or(RobotNoise::Exact)
    }

    /// Check `robot_sigma`; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        RobotNoise::parse(&self.robot_sigma)
            .map(|_| ())
            .map_err(|reason| {
                ConfigError::invalid("calibration.robot_sigma", &self.robot_sigma, &reason)
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_sigma_parses_or_names_the_key() {
        let s = |t: &str| CalibrationSection {
            robot_sigma: t.into(),
            ..CalibrationSection::default()
        };
        assert_eq!(
            CalibrationSection::default().robot_noise(),
            RobotNoise::Exact
        );
        assert!(matches!(
            s("estimate").robot_noise(),
            RobotNoise::Estimate { .. }
        ));
        match s("0.3,0.03").robot_noise() {
            RobotNoise::Fixed(sigma) => {
                assert!((sigma.translation_m - 0.3e-3).abs() < 1e-12);
                assert!((sigma.rotation_rad - 0.03f64.to_radians()).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
        for bad in ["sometimes", "0.3", "-1,0.1", "0.3,x"] {
            let e = s(bad).validate().unwrap_err().to_string();
            assert!(e.contains("calibration.robot_sigma"), "{bad}: {e}");
        }
        assert!(s(" exact ").validate().is_ok());
    }
}
