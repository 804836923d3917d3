//! `[robot]`: which arm, its model and nominal kinematics, the UR ports, the Franka
//! settings and the motion limits of every move.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::ConfigError;
use crate::hardware::MotionLimits;
use crate::hardware::ur::UrConfig;
use crate::hardware::ur::nominal::NominalKinematics;
use crate::kinematics::RobotModel;
use crate::kinematics::gravity::Payload;

/// Which robot driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotKind {
    /// The simulated arm of [`crate::hardware::sim`].
    #[default]
    Sim,
    /// A Universal Robots controller (RTDE + URScript + dashboard).
    Ur,
    /// A Franka Emika Panda through the FCI (libfranka-rs; needs feature `franka`).
    Franka,
}

/// `robot.realtime` (Franka only): whether the 1 kHz control loop must get real-time
/// scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RealtimeSetting {
    /// SCHED_FIFO on a PREEMPT_RT kernel or no motion: what a real Panda needs.
    #[default]
    Enforce,
    /// Normal scheduling: for the fake controller and tests only.
    Ignore,
}

/// Where the nominal kinematics (the solver's starting point) come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NominalSource {
    /// The model file's published values (`robot.model`).
    #[default]
    Model,
    /// The calibrated DH table a UR controller reports on its primary interface
    /// (KinematicsInfo), read when the robot is opened; `kind = "ur"` only.
    Controller,
    /// The `[mounting]` deltas of a UR `calibration.conf` (`robot.calibration_conf`) on
    /// the model's nominal DH table.
    CalibrationConf,
}

impl NominalSource {
    /// The configuration spelling (`"model"`, `"controller"`, `"calibration_conf"`).
    pub fn name(self) -> &'static str {
        match self {
            NominalSource::Model => "model",
            NominalSource::Controller => "controller",
            NominalSource::CalibrationConf => "calibration_conf",
        }
    }
}

/// `[robot]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSection {
    /// `kind`: `"sim"`, `"ur"` or `"franka"`.
    pub kind: RobotKind,
    /// `model`: robot model name or model file; unset = `"panda"` (sim) / `"ur5e"` (ur).
    pub model: Option<String>,
    /// `host`: controller address (required for `"ur"`; the FCI address for `"franka"`).
    pub host: Option<String>,
    /// `rtde_port`.
    pub rtde_port: u16,
    /// `script_port` (secondary interface, URScript).
    pub script_port: u16,
    /// `dashboard_port`.
    pub dashboard_port: u16,
    /// `primary_port`: the primary interface, read for the calibrated kinematics.
    pub primary_port: u16,
    /// `nominal`: `"model"`, `"controller"` or `"calibration_conf"` (see [`NominalSource`]).
    pub nominal: NominalSource,
    /// `calibration_conf`: a UR `calibration.conf`, with `nominal = "calibration_conf"`.
    pub calibration_conf: Option<PathBuf>,
    /// `speed_fraction`, in (0, 1].
    pub speed_fraction: f64,
    /// `acceleration_fraction`, in (0, 1].
    pub acceleration_fraction: f64,
    /// `limit_margin`: targets stay this far inside the joint limits, rad.
    pub limit_margin: f64,
    /// `realtime` (Franka): `"enforce"` (default) or `"ignore"` (fake controller, tests).
    pub realtime: RealtimeSetting,
    /// `auto_recover` (Franka): run an automatic error recovery before a move when a
    /// reflex is latched (reported in the robot status and on stderr); default false.
    pub auto_recover: bool,
    /// `payload_kg`: what the flange carries (tool, camera, mount), kg; unset = unknown
    /// (the simulated cell then carries its own gripper and camera).
    pub payload_kg: Option<f64>,
    /// `payload_com_m`: the payload's centre of mass in the flange frame, m (with
    /// `payload_kg`; unset = at the flange origin).
    pub payload_com_m: Option<[f64; 3]>,
}

impl Default for RobotSection {
    fn default() -> Self {
        let m = MotionLimits::default();
        RobotSection {
            kind: RobotKind::Sim,
            model: None,
            host: None,
            rtde_port: crate::hardware::ur::RTDE_PORT,
            script_port: crate::hardware::ur::SECONDARY_PORT,
            dashboard_port: crate::hardware::ur::DASHBOARD_PORT,
            primary_port: crate::hardware::ur::PRIMARY_PORT,
            nominal: NominalSource::Model,
            calibration_conf: None,
            speed_fraction: m.speed_fraction,
            acceleration_fraction: m.acceleration_fraction,
            limit_margin: m.limit_margin,
            realtime: RealtimeSetting::Enforce,
            auto_recover: false,
            payload_kg: None,
            payload_com_m: None,
        }
    }
}

impl RobotSection {
    /// The model name in effect: `model`, or the kind's default.
    pub fn model_name(&self) -> &str {
        match (&self.model, self.kind) {
            (Some(m), _) => m,
            (None, RobotKind::Sim) => "panda",
            (None, RobotKind::Ur) => "ur5e",
            (None, RobotKind::Franka) => "panda",
        }
    }

    /// The payload `payload_kg` and `payload_com_m` declare, if any.
    pub fn payload(&self) -> Option<Payload> {
        self.payload_kg.map(|mass_kg| Payload {
            mass_kg,
            com_m: self.payload_com_m.unwrap_or([0.0; 3]),
        })
    }

    /// Motion limits of this section (other fields at [`MotionLimits::default`]).
    pub fn motion_limits(&self) -> MotionLimits {
        MotionLimits {
            speed_fraction: self.speed_fraction,
            acceleration_fraction: self.acceleration_fraction,
            limit_margin: self.limit_margin,
            ..MotionLimits::default()
        }
    }

    /// The UR driver's configuration of this section (host, ports, model; the other
    /// driver settings at [`UrConfig::new`]'s defaults).
    pub fn ur_config(&self) -> UrConfig {
        let mut c = UrConfig::new(self.host.clone().unwrap_or_default(), self.model_name());
        c.rtde_port = self.rtde_port;
        c.script_port = self.script_port;
        c.dashboard_port = self.dashboard_port;
        c
    }

    /// The Franka driver's configuration of this section (Panda limits from the model).
    #[cfg(feature = "franka")]
    pub fn franka_config(&self) -> crate::hardware::franka::FrankaConfig {
        use crate::hardware::franka::{FrankaConfig, Realtime};
        let mut c = FrankaConfig::new(self.host.clone().unwrap_or_default());
        c.realtime = match self.realtime {
            RealtimeSetting::Enforce => Realtime::Enforce,
            RealtimeSetting::Ignore => Realtime::Ignore,
        };
        c.auto_recover = self.auto_recover;
        if let Ok(m) = RobotModel::load(self.model_name()) {
            c.joint_limits.lower = m.limits.iter().map(|l| l.lower).collect();
            c.joint_limits.upper = m.limits.iter().map(|l| l.upper).collect();
            c.joint_limits.max_velocity = m.limits.iter().map(|l| l.max_velocity).collect();
            c.joint_limits.max_acceleration = m.limits.iter().map(|l| l.max_acceleration).collect();
        }
        c
    }

    /// Where `nominal` says the nominal kinematics come from, in the hardware layer's
    /// terms (`host` and `primary_port` for `"controller"`, the file for
    /// `"calibration_conf"`).
    pub fn nominal_kinematics(&self) -> NominalKinematics {
        match self.nominal {
            NominalSource::Model => NominalKinematics::Model,
            NominalSource::Controller => NominalKinematics::Controller {
                host: self.host.clone().unwrap_or_default(),
                port: self.primary_port,
            },
            NominalSource::CalibrationConf => NominalKinematics::CalibrationConf {
                path: self.calibration_conf.clone().unwrap_or_default(),
            },
        }
    }

    /// Check every key of `[robot]` and their combinations; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: &dyn std::fmt::Debug, reason: &str| {
            Err(ConfigError::invalid(key, value, reason))
        };
        for (key, v) in [
            ("robot.speed_fraction", self.speed_fraction),
            ("robot.acceleration_fraction", self.acceleration_fraction),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return invalid(key, &v, "must be in (0, 1], e.g. 0.2");
            }
        }
        if !(self.limit_margin.is_finite() && self.limit_margin >= 0.0 && self.limit_margin < 0.5) {
            return invalid(
                "robot.limit_margin",
                &self.limit_margin,
                "must be in [0, 0.5) rad, e.g. 0.05",
            );
        }
        for (key, p) in [
            ("robot.rtde_port", self.rtde_port),
            ("robot.script_port", self.script_port),
            ("robot.dashboard_port", self.dashboard_port),
            ("robot.primary_port", self.primary_port),
        ] {
            if p == 0 {
                return invalid(key, &p, "must be a TCP port in 1..=65535");
            }
        }
        if let Some(m) = self.payload_kg
            && !(m.is_finite() && (0.0..=1000.0).contains(&m))
        {
            return invalid("robot.payload_kg", &m, "must be 0 to 1000 kg, e.g. 0.8");
        }
        if let Some(c) = self.payload_com_m {
            if self.payload_kg.is_none() {
                return invalid(
                    "robot.payload_com_m",
                    &c,
                    "needs robot.payload_kg (the payload's mass)",
                );
            }
            if !c.iter().all(|v| v.is_finite() && v.abs() <= 10.0) {
                return invalid(
                    "robot.payload_com_m",
                    &c,
                    "must be [x, y, z] in metres in the flange frame, each within 10 m",
                );
            }
        }
        if let Some(m) = &self.model
            && m.trim().is_empty()
        {
            return invalid(
                "robot.model",
                m,
                "must not be empty; remove it for the default",
            );
        }
        match self.kind {
            RobotKind::Sim => {
                if let Err(e) = RobotModel::load(self.model_name()) {
                    return invalid("robot.model", &self.model_name(), &e.to_string());
                }
            }
            RobotKind::Ur => {
                let host = self.host.as_deref().unwrap_or("").trim();
                if host.is_empty() {
                    return invalid(
                        "robot.host",
                        &self.host,
                        "is required with robot.kind = \"ur\": set it to the controller's address",
                    );
                }
                if !self.model_name().to_ascii_lowercase().starts_with("ur") {
                    return invalid(
                        "robot.model",
                        &self.model_name(),
                        "with robot.kind = \"ur\" the model must be a UR arm (ur3e, ur5e, ur10e, ...)",
                    );
                }
            }
            RobotKind::Franka => {
                if !cfg!(feature = "franka") {
                    return Err(franka_not_built());
                }
                let host = self.host.as_deref().unwrap_or("").trim();
                if host.is_empty() {
                    return invalid(
                        "robot.host",
                        &self.host,
                        "is required with robot.kind = \"franka\": set it to the robot's FCI address (the controller's network, not Desk's)",
                    );
                }
                if self.model_name() != "panda" {
                    return invalid(
                        "robot.model",
                        &self.model_name(),
                        "with robot.kind = \"franka\" the model must be \"panda\" (or unset)",
                    );
                }
            }
        }
        if self.kind != RobotKind::Franka
            && (self.auto_recover || self.realtime != RealtimeSetting::Enforce)
        {
            return invalid(
                "robot.realtime",
                &self.realtime,
                "robot.realtime and robot.auto_recover apply to robot.kind = \"franka\" only; remove them",
            );
        }
        match (self.nominal, &self.calibration_conf) {
            (NominalSource::Controller, _) if self.kind != RobotKind::Ur => {
                return invalid(
                    "robot.nominal",
                    &"controller",
                    "reads the kinematics of a UR controller: needs robot.kind = \"ur\" (or use \"model\" / \"calibration_conf\")",
                );
            }
            (NominalSource::CalibrationConf, None) => {
                return invalid(
                    "robot.calibration_conf",
                    &self.calibration_conf,
                    "is required with robot.nominal = \"calibration_conf\": the path of the controller's calibration.conf",
                );
            }
            (NominalSource::Model | NominalSource::Controller, Some(p)) => {
                return invalid(
                    "robot.calibration_conf",
                    p,
                    "is only read with robot.nominal = \"calibration_conf\": set that, or remove the key",
                );
            }
            _ => {}
        }
        // The file itself is read when the robot is opened, after `load` made its path relative
        // to the configuration file.
        if self.nominal != NominalSource::Model && !crate::export::ur::is_ur(self.model_name()) {
            return invalid(
                "robot.nominal",
                &self.nominal.name(),
                "factory kinematics exist for UR models only: set robot.model to a UR arm, or robot.nominal = \"model\"",
            );
        }
        Ok(())
    }
}

/// `robot.kind = "franka"` in a build without the Franka driver.
pub(super) fn franka_not_built() -> ConfigError {
    ConfigError::invalid(
        "robot.kind",
        &"franka",
        "this armcal was built without the Franka driver; rebuild with `cargo build --release --features franka`",
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArmcalConfig;

    fn parse(text: &str) -> Result<ArmcalConfig, ConfigError> {
        ArmcalConfig::from_toml_str(text, "test.toml")
    }

    #[test]
    #[cfg(not(feature = "franka"))]
    fn franka_kind_needs_the_feature() {
        let e = parse("[robot]\nkind = \"franka\"\nhost = \"172.16.0.2\"\n")
            .and_then(|c| c.validate().map(|_| c))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--features franka"), "{e}");
    }

    #[test]
    #[cfg(feature = "franka")]
    fn franka_kind_needs_a_host_and_the_panda() {
        let ok = parse(
            "[robot]\nkind = \"franka\"\nhost = \"172.16.0.2\"\nrealtime = \"ignore\"\nauto_recover = true\n",
        )
        .unwrap();
        ok.validate().unwrap();
        assert_eq!(ok.robot.model_name(), "panda");
        let fc = ok.robot.franka_config();
        assert_eq!(fc.realtime, crate::hardware::franka::Realtime::Ignore);
        assert!(fc.auto_recover);
        assert_eq!(fc.joint_limits.upper[3], -0.0698);
        for (text, key) in [
            ("[robot]\nkind = \"franka\"\n", "robot.host"),
            (
                "[robot]\nkind = \"franka\"\nhost = \"h\"\nmodel = \"ur5e\"\n",
                "robot.model",
            ),
            (
                "[robot]\nkind = \"sim\"\nrealtime = \"ignore\"\n",
                "robot.realtime",
            ),
        ] {
            let e = parse(text)
                .and_then(|c| c.validate().map(|_| c))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }

    #[test]
    fn nominal_sources_are_validated() {
        let ur = "[robot]\nkind = \"ur\"\nhost = \"10.0.0.2\"\n";
        let err = |text: &str| {
            parse(text)
                .and_then(|c| c.validate())
                .unwrap_err()
                .to_string()
        };
        assert_eq!(parse(ur).unwrap().robot.nominal, NominalSource::Model);
        parse(&format!("{ur}nominal = \"controller\"\n"))
            .unwrap()
            .validate()
            .unwrap();
        let e = err("[robot]\nnominal = \"controller\"\n");
        assert!(
            e.contains("robot.nominal") && e.contains("robot.kind = \"ur\""),
            "{e}"
        );
        let e = err(&format!("{ur}nominal = \"calibration_conf\"\n"));
        assert!(
            e.contains("robot.calibration_conf") && e.contains("is required"),
            "{e}"
        );
        let e = err(&format!("{ur}calibration_conf = \"c.conf\"\n"));
        assert!(e.contains("only read with robot.nominal"), "{e}");
        let dev = parse(&format!(
            "{ur}nominal = \"calibration_conf\"\ncalibration_conf = \"/dev/zero\"\n"
        ))
        .unwrap();
        let spec = dev.nominal_spec().unwrap();
        let e = crate::hardware::ur::nominal::nominal_model(&spec)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let e = err(
            "[robot]\nkind = \"sim\"\nmodel = \"panda\"\nnominal = \"calibration_conf\"\ncalibration_conf = \"c.conf\"\n",
        );
        assert!(e.contains("UR models only"), "{e}");
        let e = err(&format!("{ur}nominal = \"factory\"\n"));
        assert!(e.contains("nominal"), "{e}");
        let e = err(&format!("{ur}primary_port = 0\n"));
        assert!(e.contains("robot.primary_port"), "{e}");
    }

    #[test]
    fn the_payload_is_optional_and_checked() {
        assert_eq!(parse("").unwrap().robot.payload(), None);
        let cfg = parse("[robot]\npayload_kg = 1.2\npayload_com_m = [0.0, 0.0, 0.05]\n").unwrap();
        assert_eq!(
            cfg.robot.payload(),
            Some(Payload {
                mass_kg: 1.2,
                com_m: [0.0, 0.0, 0.05],
            })
        );
        let at_flange = parse("[robot]\npayload_kg = 0.5\n").unwrap();
        assert_eq!(at_flange.robot.payload().map(|p| p.com_m), Some([0.0; 3]));
        for (text, key) in [
            ("[robot]\npayload_kg = -1.0\n", "robot.payload_kg"),
            ("[robot]\npayload_kg = nan\n", "robot.payload_kg"),
            (
                "[robot]\npayload_com_m = [0.0, 0.0, 0.1]\n",
                "robot.payload_com_m",
            ),
            (
                "[robot]\npayload_kg = 1.0\npayload_com_m = [0.0, 0.0, 1e9]\n",
                "robot.payload_com_m",
            ),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.to_string().contains(key), "{text:?}: {e}");
        }
    }

    #[test]
    fn valid_ur_config() {
        let cfg = parse(
            "[robot]\nkind = \"ur\"\nhost = \"192.0.2.10\"\nrtde_port = 40004\nspeed_fraction = 0.1\n\
             [camera]\nkind = \"replay\"\npath = \"shots\"\n[server]\nlisten = \"0.0.0.0:9000\"\n",
        )
        .unwrap();
        assert_eq!(cfg.robot.kind, RobotKind::Ur);
        assert_eq!(cfg.robot.model_name(), "ur5e");
        let uc = cfg.robot.ur_config();
        assert_eq!(
            (uc.host.as_str(), uc.rtde_port, uc.script_port),
            ("192.0.2.10", 40004, 30002)
        );
        assert_eq!(cfg.robot.motion_limits().speed_fraction, 0.1);
        assert_eq!(cfg.camera.path, Some(PathBuf::from("shots")));
    }
}
