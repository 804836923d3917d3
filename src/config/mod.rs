//! `armcal.toml`: which robot and camera the CLI and daemon drive, where data goes and
//! where the server listens. `config/armcal.example.toml` documents every key.
//!
//! No file means the defaults: a simulated cell (simulated Panda and wrist camera),
//! data in `armcal-data`, the server on `127.0.0.1:8080`. Unknown keys are errors, and
//! every value is checked by [`ArmcalConfig::validate`], whose errors name the key.
//! Relative paths in a file (`camera.path`, `data.dir`, `robot.calibration_conf`) are
//! relative to the file's directory (except `camera.path = "auto"` of a V4L2 camera).
//!
//! ```
//! use armcal::config::{ArmcalConfig, RobotKind};
//! let text = r#"
//! [robot]
//! kind = "ur"
//! host = "192.0.2.10"
//! [camera]
//! kind = "replay"
//! path = "captures"
//! "#;
//! let cfg = ArmcalConfig::from_toml_str(text, "inline").unwrap();
//! assert_eq!(cfg.robot.kind, RobotKind::Ur);
//! assert_eq!(cfg.robot.model_name(), "ur5e");
//! assert_eq!(cfg.robot.rtde_port, 30004);
//! ```
//!
//! Each section is a file with its type, its defaults and its `validate()`
//! ([`RobotSection`], [`CameraSection`], [`SimSection`], [`BoardSection`],
//! [`DataSection`], [`ServerSection`], [`ValidationSection`], [`CalibrationSection`],
//! [`SchedulesSection`]);
//! this file loads the whole ([`ArmcalConfig::load`], environment overrides
//! `ARMCAL__SECTION__KEY`) and turns it into what the hardware layer opens
//! ([`ArmcalConfig::cell_spec`], [`ArmcalConfig::robot_spec`],
//! [`ArmcalConfig::nominal_spec`]). The file formats a user meets, this one included,
//! are described in `docs/formats.md`.

mod board;
mod calibration;
mod camera;
mod data;
mod robot;
mod schedules;
mod server;
mod sim;
mod validation;

pub use board::BoardSection;
pub use calibration::CalibrationSection;
pub use camera::{CAMERA_PATH_AUTO, CameraFormat, CameraKind, CameraSection};
pub use data::DataSection;
pub use robot::{NominalSource, RealtimeSetting, RobotKind, RobotSection};
pub use schedules::{SchedulesSection, Secret};
pub use server::ServerSection;
pub use sim::SimSection;
pub use validation::ValidationSection;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::hardware::open::{CameraSpec, CellSpec, RobotSpec, SimSpec};
use crate::hardware::sim::SimOptions;
use crate::hardware::ur::nominal::NominalSpec;
use crate::kinematics::RobotModel;
use crate::sim::{ArmImperfections, RenderOptions, WorldOptions};

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmcalConfig {
    /// `[robot]`.
    pub robot: RobotSection,
    /// `[camera]`.
    pub camera: CameraSection,
    /// `[sim]`: the simulated cell (used when a kind is `"sim"`).
    pub sim: SimSection,
    /// `[data]`.
    pub data: DataSection,
    /// `[server]`.
    pub server: ServerSection,
    /// `[validation]`: the approach validation move.
    pub validation: ValidationSection,
    /// `[schedules]`: scheduled re-calibration (thresholds and the MES webhook).
    pub schedules: SchedulesSection,
    /// `[board]`: the chessboard of a real cell and boards mounted at fixed places.
    pub board: BoardSection,
    /// `[calibration]`: how the daemon's solves treat the data (the robot's poses).
    pub calibration: CalibrationSection,
}

/// Errors reading or checking a configuration.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// File.
        path: String,
        /// The OS error; its [`kind`](std::io::Error::kind) tells a missing file from
        /// a refused one. Shared, so the error stays `Clone`.
        #[source]
        source: std::sync::Arc<std::io::Error>,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type.
    #[error("config {origin}, line {line}{}: {message}", .key.as_ref().map(|k| format!(", key {k}")).unwrap_or_default())]
    Parse {
        /// File name (or what the text came from).
        origin: String,
        /// 1-based line of the problem (0 = unknown).
        line: usize,
        /// Dotted key at that line, e.g. `robot.rtde_port`, when it can be told.
        key: Option<String>,
        /// What the parser said.
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("config key {key} = {value}: {reason}")]
    Invalid {
        /// Dotted key, e.g. `robot.speed_fraction`.
        key: &'static str,
        /// The value found.
        value: String,
        /// What is wrong and what to do.
        reason: String,
    },
}

impl ConfigError {
    /// [`ConfigError::Invalid`] of `key`, with the value as `Debug` shows it.
    fn invalid(key: &'static str, value: &dyn std::fmt::Debug, reason: &str) -> Self {
        ConfigError::Invalid {
            key,
            value: format!("{value:?}"),
            reason: reason.into(),
        }
    }
}

impl ArmcalConfig {
    /// Parse and validate TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: ArmcalConfig = toml::from_str(text).map_err(|e| {
            let (line, key) = match e.span() {
                Some(span) => locate(text, span.start),
                None => (0, None),
            };
            ConfigError::Parse {
                origin: origin.into(),
                line,
                key,
                message: e.message().trim().replace('\n', " "),
            }
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read, parse and validate a file; relative `camera.path`, `data.dir` and
    /// `robot.calibration_conf` become relative to the file's directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            source: std::sync::Arc::new(e),
        })?;
        let mut cfg = Self::from_toml_str(&text, &path.display().to_string())?;
        if let Some(dir) = path.parent() {
            if let Some(p) = &cfg.camera.path
                && p.is_relative()
                && !(cfg.camera.kind == CameraKind::V4l2 && cfg.camera.path_is_auto())
            {
                cfg.camera.path = Some(dir.join(p));
            }
            if cfg.data.dir.is_relative() {
                cfg.data.dir = dir.join(&cfg.data.dir);
            }
            if let Some(p) = &cfg.robot.calibration_conf
                && p.is_relative()
            {
                cfg.robot.calibration_conf = Some(dir.join(p));
            }
        }
        Ok(cfg)
    }

    /// [`ArmcalConfig::load`] of `path`, or the defaults (a simulated cell) for None.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::default()),
        }
    }

    /// Applies environment overrides `ARMCAL__SECTION__KEY=value` (double underscores,
    /// e.g. `ARMCAL__ROBOT__HOST=192.168.1.10`, `ARMCAL__SIM__TIME_SCALE=0.1`), then
    /// validates. Values are read as TOML (`0.1`, `true`, `[0, 0, 0.1]`), else taken as a
    /// string. Other variables are ignored; an override naming an unknown key is an
    /// error that names the variable. The caller passes the variables (the binary:
    /// `std::env::vars()`), so this stays testable.
    pub fn with_env_overrides(
        self,
        vars: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        const PREFIX: &str = "ARMCAL__";
        let overrides: Vec<(String, String)> = vars
            .into_iter()
            .filter(|(k, _)| k.starts_with(PREFIX))
            .collect();
        if overrides.is_empty() {
            return Ok(self);
        }
        let parse_error = |var: &str, message: String| ConfigError::Parse {
            origin: format!("environment variable {var}"),
            line: 0,
            key: None,
            message,
        };
        let mut root =
            toml::Value::try_from(&self).map_err(|e| parse_error("(all)", e.to_string()))?;
        for (var, raw) in &overrides {
            let path: Vec<String> = var[PREFIX.len()..]
                .split("__")
                .map(|p| p.to_ascii_lowercase())
                .collect();
            let [section, key] = path.as_slice() else {
                return Err(parse_error(
                    var,
                    "expected ARMCAL__SECTION__KEY, e.g. ARMCAL__ROBOT__HOST".into(),
                ));
            };
            let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(raw.clone()));
            let Some(table) = root
                .as_table_mut()
                .and_then(|t| t.get_mut(section.as_str()))
                .and_then(|s| s.as_table_mut())
            else {
                return Err(parse_error(var, format!("there is no [{section}] section")));
            };
            table.insert(key.clone(), value);
        }
        let cfg: ArmcalConfig = root.try_into().map_err(|e: toml::de::Error| {
            parse_error(
                &overrides
                    .iter()
                    .map(|(k, _)| k.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                e.message().trim().replace('\n', " "),
            )
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Check every value, section by section; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.robot.validate()?;
        self.board.validate()?;
        self.validation.validate()?;
        self.calibration.validate()?;
        self.schedules.validate()?;
        self.camera.validate()?;
        self.sim.validate()?;
        self.data.validate()?;
        self.server.validate()
    }

    /// Options of the simulated cell this configuration describes: a real arm's error
    /// sources (with `[robot]`'s payload, if set) and D435-like frames unless
    /// `sim.ideal`.
    pub fn sim_options(&self) -> SimOptions {
        let (imperfections, render) = if self.sim.ideal {
            (ArmImperfections::ideal(), RenderOptions::default())
        } else {
            // An unknown model leaves the arm ideal here; validation and opening the
            // cell report it.
            let mut arm = RobotModel::load(self.robot.model_name())
                .map(|m| ArmImperfections::realistic(&m))
                .unwrap_or_default();
            if let (Some(c), Some(p)) = (arm.compliance.as_mut(), self.robot.payload()) {
                c.payload = p;
            }
            (arm, RenderOptions::d435())
        };
        SimOptions {
            time_scale: self.sim.time_scale,
            seed: self.sim.seed,
            imperfections,
            render,
            ..SimOptions::default()
        }
    }

    /// World options of the simulated cell this configuration describes.
    pub fn world_options(&self) -> WorldOptions {
        WorldOptions {
            robot: self.robot.model_name().to_string(),
            placements: self.sim.placements,
            ..WorldOptions::default()
        }
    }

    /// The simulated cell this configuration describes (world from `[sim]` and
    /// `robot.model`).
    pub fn sim_spec(&self) -> SimSpec {
        SimSpec {
            world: self.world_options(),
            seed: self.sim.seed,
            options: self.sim_options(),
        }
    }

    /// The configured robot, checked, for [`crate::hardware::open::open_robot`].
    pub fn robot_spec(&self) -> Result<RobotSpec, ConfigError> {
        self.validate()?;
        Ok(match self.robot.kind {
            RobotKind::Sim => RobotSpec::Sim(self.sim_spec()),
            RobotKind::Ur => RobotSpec::Ur(self.robot.ur_config()),
            #[cfg(feature = "franka")]
            RobotKind::Franka => RobotSpec::Franka(self.robot.franka_config()),
            #[cfg(not(feature = "franka"))]
            RobotKind::Franka => return Err(robot::franka_not_built()),
        })
    }

    /// The configured camera, checked, for [`crate::hardware::open::open_camera`].
    pub fn camera_spec(&self) -> Result<CameraSpec, ConfigError> {
        self.validate()?;
        Ok(self.camera.spec())
    }

    /// The configured robot and camera, checked, for
    /// [`crate::hardware::open::open_cell`]: a simulated camera needs the simulated arm
    /// (the robot alone may be real with `camera.kind = "sim"`, e.g. for `armcal robot`).
    pub fn cell_spec(&self) -> Result<CellSpec, ConfigError> {
        let robot = self.robot_spec()?;
        if self.camera.kind == CameraKind::Sim && self.robot.kind != RobotKind::Sim {
            return Err(ConfigError::Invalid {
                key: "camera.kind",
                value: "\"sim\"".into(),
                reason: "the simulated camera sees the simulated arm's world: use robot.kind = \"sim\", or a replay camera".into(),
            });
        }
        Ok(CellSpec {
            robot,
            camera: self.camera.spec(),
        })
    }

    /// The robot model and where `robot.nominal` says its nominal kinematics come from,
    /// checked, for [`crate::hardware::ur::nominal::nominal_model`] and
    /// [`crate::hardware::ur::nominal::nominal_table`].
    pub fn nominal_spec(&self) -> Result<NominalSpec, ConfigError> {
        self.validate()?;
        Ok(NominalSpec {
            model: self.robot.model_name().to_string(),
            source: self.robot.nominal_kinematics(),
        })
    }
}

/// 1-based line of byte `offset` in `text`, and the dotted key there (table header
/// above plus the key on that line) when it can be told.
fn locate(text: &str, offset: usize) -> (usize, Option<String>) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or("");
    let line_no = before.matches('\n').count() + 1;
    let line = text.lines().nth(line_no - 1).unwrap_or("").trim();
    let mut table: Option<String> = None;
    for l in before.lines() {
        let l = l.trim();
        if l.starts_with('[') && !l.starts_with("[[") {
            table = l
                .trim_start_matches('[')
                .split(']')
                .next()
                .map(|t| t.trim().to_string());
        }
    }
    let key = line
        .split_once('=')
        .map(|(k, _)| k.trim().trim_matches('"').to_string())
        .filter(|k| !k.is_empty() && !k.starts_with('['));
    let dotted = match (table, key) {
        (Some(t), Some(k)) => Some(format!("{t}.{k}")),
        (None, Some(k)) => Some(k),
        (Some(t), None) if line.starts_with('[') => Some(t),
        _ => None,
    };
    (line_no, dotted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn parse(text: &str) -> Result<ArmcalConfig, ConfigError> {
        ArmcalConfig::from_toml_str(text, "test.toml")
    }

    #[test]
    fn defaults_are_a_simulated_cell() {
        let d = ArmcalConfig::default();
        assert_eq!(parse("").unwrap(), d);
        assert_eq!(d.robot.kind, RobotKind::Sim);
        assert_eq!(d.robot.model_name(), "panda");
        assert_eq!(d.camera.kind, CameraKind::Sim);
        assert_eq!(
            (
                d.robot.rtde_port,
                d.robot.script_port,
                d.robot.dashboard_port
            ),
            (30004, 30002, 29999)
        );
        assert_eq!(d.data.dir, PathBuf::from("armcal-data"));
        assert_eq!(d.server.listen, "127.0.0.1:8080");
        d.validate().unwrap();
        assert_eq!(ArmcalConfig::load_or_default(None).unwrap(), d);
    }

    #[test]
    fn environment_overrides_set_keys_and_name_bad_variables() {
        let env = |pairs: &[(&str, &str)]| -> Vec<(String, String)> {
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        let cfg = ArmcalConfig::default()
            .with_env_overrides(env(&[
                ("ARMCAL__ROBOT__HOST", "192.168.1.10"),
                ("ARMCAL__SIM__TIME_SCALE", "0.1"),
                ("ARMCAL__VALIDATION__TOOL_CENTRE_M", "[0.0, 0.0, 0.2]"),
                ("ARMCAL_DATA", "ignored: not an override"),
            ]))
            .unwrap();
        assert_eq!(cfg.robot.host.as_deref(), Some("192.168.1.10"));
        assert_eq!(cfg.sim.time_scale, 0.1);
        assert_eq!(cfg.validation.tool_centre_m, Some([0.0, 0.0, 0.2]));
        for (bad, needle) in [
            (("ARMCAL__ROBOT__HOSTNAME", "x"), "ARMCAL__ROBOT__HOSTNAME"),
            (("ARMCAL__NOPE__X", "1"), "no [nope] section"),
            (("ARMCAL__ROBOT", "1"), "ARMCAL__SECTION__KEY"),
            (
                ("ARMCAL__ROBOT__SPEED_FRACTION", "2.0"),
                "robot.speed_fraction",
            ),
        ] {
            let e = ArmcalConfig::default()
                .with_env_overrides(env(&[bad]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    #[test]
    fn example_file_parses_and_documents_every_key() {
        let text = include_str!("../../config/armcal.example.toml");
        let cfg = parse(text).unwrap();
        assert_eq!(
            cfg,
            ArmcalConfig::default(),
            "the example shows the defaults"
        );
        // Every key of the serialised defaults, with every optional key set, appears in
        // the example (commented or not): the example is the keys' documentation.
        let defaults = toml::to_string(&ArmcalConfig {
            robot: RobotSection {
                model: Some("panda".into()),
                host: Some("h".into()),
                calibration_conf: Some("c.conf".into()),
                payload_kg: Some(1.0),
                payload_com_m: Some([0.0; 3]),
                ..Default::default()
            },
            camera: CameraSection {
                path: Some("p".into()),
                serial: Some("s".into()),
                format: Some(CameraFormat::Yuyv),
                width: Some(1),
                height: Some(1),
                fps: Some(1.0),
                exposure_us: Some(1),
                ..Default::default()
            },
            schedules: SchedulesSection {
                webhook_url: Some("http://h".into()),
                webhook_secret: Some(Secret("s".repeat(16))),
                ..Default::default()
            },
            validation: ValidationSection {
                tool_centre_m: Some([0.0; 3]),
                ..Default::default()
            },
            ..Default::default()
        })
        .unwrap();
        for line in defaults.lines() {
            if let Some((k, _)) = line.split_once(" = ") {
                assert!(
                    text.lines().any(|l| l
                        .trim_start_matches(['#', ' '])
                        .starts_with(&format!("{k} ="))),
                    "example lacks key {k}"
                );
            }
        }
    }

    #[test]
    fn unknown_key_is_named_with_its_table_and_line() {
        let e = parse("[robot]\nkind = \"sim\"\nspeed = 0.5\n").unwrap_err();
        match &e {
            ConfigError::Parse {
                line, key, message, ..
            } => {
                assert_eq!(*line, 3);
                assert_eq!(key.as_deref(), Some("robot.speed"));
                assert!(
                    message.contains("unknown field") && message.contains("speed_fraction"),
                    "{message}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(e.to_string().contains("key robot.speed"), "{e}");
        let e = parse("[robots]\nkind = \"sim\"\n").unwrap_err();
        assert!(e.to_string().contains("robots"), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        let cases = [
            ("[robot]\nrtde_port = \"x\"\n", "robot.rtde_port"),
            ("[robot]\nkind = \"kuka\"\n", "robot.kind"),
            ("[robot]\nspeed_fraction = 1.5\n", "robot.speed_fraction"),
            (
                "[robot]\nacceleration_fraction = 0.0\n",
                "robot.acceleration_fraction",
            ),
            ("[robot]\nlimit_margin = -0.1\n", "robot.limit_margin"),
            ("[robot]\nmodel = \"kuka-kr6\"\n", "robot.model"),
            (
                "[robot]\nkind = \"ur\"\n[camera]\nkind = \"replay\"\npath = \"x\"\n",
                "robot.host",
            ),
            (
                "[robot]\nkind = \"ur\"\nhost = \"h\"\nmodel = \"panda\"\n[camera]\nkind = \"replay\"\npath = \"x\"\n",
                "robot.model",
            ),
            ("[camera]\nkind = \"replay\"\n", "camera.path"),
            ("[robot]\ndashboard_port = 0\n", "robot.dashboard_port"),
            ("[robot]\nrtde_port = 70000\n", "robot.rtde_port"),
            ("[server]\nlisten = \"localhost\"\n", "server.listen"),
            (
                "[server]\nauth_failure_limit = 0\n",
                "server.auth_failure_limit",
            ),
            ("[sim]\ntime_scale = -1.0\n", "sim.time_scale"),
            ("[data]\ndir = \"\"\n", "data.dir"),
        ];
        for (text, key) in cases {
            let e = parse(text).unwrap_err();
            let named = match &e {
                ConfigError::Invalid { key: k, .. } => *k == key,
                ConfigError::Parse { key: Some(k), .. } => k == key,
                _ => false,
            };
            assert!(named, "{text:?}: expected key {key}, got {e:?}");
            assert!(e.to_string().contains(key), "{e}");
        }
    }

    #[test]
    fn the_sim_is_a_real_arm_unless_ideal_and_carries_the_payload() {
        use crate::kinematics::gravity::Payload;
        let o = parse("").unwrap().sim_options();
        assert!(!o.imperfections.is_ideal());
        assert_eq!(o.render, RenderOptions::d435());
        let c = o.imperfections.compliance.expect("the panda has inertials");
        assert_eq!(c.payload, crate::sim::sim_payload());
        let o = parse("[sim]\nideal = true\n").unwrap().sim_options();
        assert!(o.imperfections.is_ideal());
        assert_eq!(o.render, RenderOptions::default());
        let cfg = parse("[robot]\npayload_kg = 1.2\npayload_com_m = [0.0, 0.0, 0.05]\n").unwrap();
        let c = cfg
            .sim_options()
            .imperfections
            .compliance
            .expect("inertials");
        assert_eq!(
            c.payload,
            Payload {
                mass_kg: 1.2,
                com_m: [0.0, 0.0, 0.05],
            }
        );
    }

    #[test]
    fn load_resolves_relative_paths_and_reports_missing_files() {
        let dir = std::env::temp_dir().join(format!("armcal-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("armcal.toml");
        std::fs::write(
            &file,
            "[camera]\nkind = \"replay\"\npath = \"shots\"\n[data]\ndir = \"/abs\"\n",
        )
        .unwrap();
        let cfg = ArmcalConfig::load(&file).unwrap();
        assert_eq!(cfg.camera.path, Some(dir.join("shots")));
        assert_eq!(cfg.data.dir, PathBuf::from("/abs"));
        let e = ArmcalConfig::load(&dir.join("missing.toml")).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Read { source, .. } if source.kind() == std::io::ErrorKind::NotFound),
            "{e:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn specs_describe_the_cell_and_name_a_sim_camera_without_the_sim_arm() {
        use crate::hardware::open::{open_cell, open_robot};
        let cfg = parse("[sim]\ntime_scale = 0.0\nplacements = 2\nseed = 3\n").unwrap();
        let spec = cfg.cell_spec().unwrap();
        let RobotSpec::Sim(sim) = &spec.robot else {
            panic!("{:?}", spec.robot)
        };
        assert_eq!(
            (sim.seed, sim.world.placements, sim.options.time_scale),
            (3, 2, 0.0)
        );
        assert_eq!(sim.world.robot, "panda");
        assert_eq!(spec.camera, CameraSpec::Sim);
        let cell = open_cell(spec).unwrap();
        assert_eq!(cell.robot.model(), "panda");
        assert!(cell.sim.is_some());
        assert_eq!(cell.camera.info().width, 1920);
        let robot = open_robot(cfg.robot_spec().unwrap()).unwrap();
        assert_eq!(robot.joint_state().unwrap().positions.len(), 7);
        // A UR robot with the simulated camera: the robot alone is fine, the cell is not.
        let mixed = parse("[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nrtde_port = 1\n").unwrap();
        let e = mixed.cell_spec().unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Invalid {
                    key: "camera.kind",
                    ..
                }
            ),
            "{e:?}"
        );
        let Ok(RobotSpec::Ur(uc)) = mixed.robot_spec() else {
            panic!("{:?}", mixed.robot_spec())
        };
        assert_eq!((uc.host.as_str(), uc.rtde_port), ("127.0.0.1", 1));
        let r = parse("[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\n[camera]\nkind = \"replay\"\npath = \"x\"\n").unwrap();
        let spec = r.cell_spec().unwrap();
        assert_eq!(spec.camera, CameraSpec::Replay(PathBuf::from("x")));
        // Specs are built from checked configurations only.
        let mut bad = ArmcalConfig::default();
        bad.robot.speed_fraction = 2.0;
        for e in [
            bad.robot_spec().err(),
            bad.camera_spec().err(),
            bad.cell_spec().err(),
            bad.nominal_spec().err(),
        ] {
            assert!(
                matches!(
                    e,
                    Some(ConfigError::Invalid {
                        key: "robot.speed_fraction",
                        ..
                    })
                ),
                "{e:?}"
            );
        }
    }

    #[test]
    fn load_keeps_the_auto_camera_path() {
        let dir = std::env::temp_dir().join(format!("armcal-config-auto-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("armcal.toml");
        std::fs::write(&file, "[camera]\nkind = \"v4l2\"\npath = \"auto\"\n").unwrap();
        let cfg = ArmcalConfig::load(&file).unwrap();
        assert!(cfg.camera.path_is_auto(), "{:?}", cfg.camera.path);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
