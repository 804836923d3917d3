//! The nominal kinematics a UR cell starts from: the model file's published table, the
//! factory-calibrated DH table the controller reports on its primary interface
//! (KinematicsInfo), or the `[mounting]` deltas of a `calibration.conf` copied from the
//! controller. Both UR tables are standard DH (metres, radians) and are converted
//! exactly to armcal's modified-DH rows ([`crate::export::ur::model_with_dh`]).
//!
//! ```no_run
//! use armcal::hardware::ur::nominal::{NominalKinematics, NominalSpec, nominal_model};
//! let spec = NominalSpec {
//!     model: "ur5e".into(),
//!     source: NominalKinematics::Controller { host: "192.0.2.10".into(), port: 30001 },
//! };
//! let model = nominal_model(&spec).unwrap(); // reads the controller, at most 5 s
//! println!("{:?}", model.nominal.rows[1]);
//! ```

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::export::ur::{DhRow, KinematicsInfo};
use crate::kinematics::{KinematicsError, NominalTable, RobotModel};

use super::primary::{PrimaryError, read_kinematics_info};

/// Where the nominal kinematics come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NominalKinematics {
    /// The model file's own table.
    Model,
    /// The calibrated table the UR controller at `host:port` reports on its primary
    /// interface, read over the network when asked for.
    Controller {
        /// Controller address.
        host: String,
        /// Primary-interface port (30001 on a real controller).
        port: u16,
    },
    /// The `[mounting]` deltas of this `calibration.conf` on the model's nominal table.
    CalibrationConf {
        /// The file.
        path: PathBuf,
    },
}

/// A robot model by name (or model file) and where its nominal table comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NominalSpec {
    /// Model name or model file, as [`RobotModel::load`] takes it.
    pub model: String,
    /// The table's source.
    pub source: NominalKinematics,
}

/// Errors reading the nominal kinematics.
#[derive(Debug, thiserror::Error)]
pub enum NominalError {
    /// The robot model could not be loaded.
    #[error("robot model {model:?}: {source}")]
    Model {
        /// Name or file.
        model: String,
        /// Why.
        source: KinematicsError,
    },
    /// The controller's calibrated kinematics could not be read.
    #[error("robot kinematics from the UR controller at {host}: {source}")]
    Kinematics {
        /// Controller address.
        host: String,
        /// Primary-interface error.
        source: PrimaryError,
    },
    /// A `calibration.conf` that cannot be read or does not fit the model.
    #[error("calibration.conf {path}: {reason}")]
    CalibrationConf {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The controller's table does not fit the model (another arm's table).
    #[error("the table of the UR controller at {host} does not fit the model: {reason}")]
    Unfitting {
        /// Controller address.
        host: String,
        /// What is wrong.
        reason: String,
    },
}

/// Largest `calibration.conf` read (real ones are about 2 KB).
const MAX_CALIBRATION_CONF_BYTES: u64 = 1 << 20;

/// The effective DH table of a `calibration.conf` on `model`'s nominal one. The file must
/// be a regular file of at most 1 MiB (a device named in a config would be read forever).
pub fn read_calibration_conf(path: &Path, model: &RobotModel) -> Result<Vec<DhRow>, NominalError> {
    use std::io::Read;
    let io = |reason: String| NominalError::CalibrationConf {
        path: path.to_path_buf(),
        reason,
    };
    let file = std::fs::File::open(path).map_err(|e| io(format!("cannot read: {e}")))?;
    let meta = file
        .metadata()
        .map_err(|e| io(format!("cannot read: {e}")))?;
    if !meta.is_file() {
        return Err(io("not a regular file".into()));
    }
    let mut text = String::new();
    file.take(MAX_CALIBRATION_CONF_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| io(format!("cannot read: {e}")))?;
    if text.len() as u64 > MAX_CALIBRATION_CONF_BYTES {
        return Err(io("larger than 1 MiB: not a calibration.conf".into()));
    }
    let nominal = crate::export::ur::nominal_dh(model).map_err(|e| io(e.to_string()))?;
    crate::export::ur::parse_ur_calibration_conf(&text)
        .and_then(|f| f.effective(&nominal))
        .map_err(|e| io(e.to_string()))
}

/// How long [`nominal_model`] waits for the controller's KinematicsInfo.
pub const KINEMATICS_READ_TIMEOUT: Duration = Duration::from_secs(5);

/// The calibrated DH table (standard DH, m and rad) the UR controller at `host` reports
/// on its primary interface (`port`), within [`KINEMATICS_READ_TIMEOUT`].
pub fn read_controller_kinematics(host: &str, port: u16) -> Result<KinematicsInfo, NominalError> {
    read_kinematics_info((host, port), KINEMATICS_READ_TIMEOUT).map_err(|source| {
        NominalError::Kinematics {
            host: host.to_string(),
            source,
        }
    })
}

/// The robot model with the nominal kinematics `spec` selects: the model file's, the
/// controller's calibrated table (read now, over the network) or a `calibration.conf`'s,
/// converted exactly to armcal's rows ([`crate::export::ur::standard_dh_to_mdh`]).
pub fn nominal_model(spec: &NominalSpec) -> Result<RobotModel, NominalError> {
    let model = RobotModel::load(&spec.model).map_err(|source| NominalError::Model {
        model: spec.model.clone(),
        source,
    })?;
    match &spec.source {
        NominalKinematics::Model => Ok(model),
        NominalKinematics::Controller { host, port } => {
            let rows = crate::export::ur::dh_rows_of(&read_controller_kinematics(host, *port)?);
            crate::export::ur::model_with_dh(&model, &rows).map_err(|e| NominalError::Unfitting {
                host: host.clone(),
                reason: e.to_string(),
            })
        }
        NominalKinematics::CalibrationConf { path } => {
            let rows = read_calibration_conf(path, &model)?;
            crate::export::ur::model_with_dh(&model, &rows).map_err(|e| {
                NominalError::CalibrationConf {
                    path: path.clone(),
                    reason: e.to_string(),
                }
            })
        }
    }
}

/// The nominal table `spec` selects, as sessions record it: `None` for the model file's
/// own, else the table of [`nominal_model`] with where it came from. Reads the
/// controller over the network for [`NominalKinematics::Controller`].
pub fn nominal_table(spec: &NominalSpec) -> Result<Option<NominalTable>, NominalError> {
    let source = match &spec.source {
        NominalKinematics::Model => return Ok(None),
        NominalKinematics::Controller { host, port } => {
            format!("the controller at {host}:{port} (primary interface, KinematicsInfo)")
        }
        NominalKinematics::CalibrationConf { path } => {
            format!("calibration.conf {}", path.display())
        }
    };
    Ok(Some(NominalTable {
        source,
        mdh: nominal_model(spec)?.nominal.rows,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(model: &str, source: NominalKinematics) -> NominalSpec {
        NominalSpec {
            model: model.into(),
            source,
        }
    }

    #[test]
    fn the_model_source_reads_nothing() {
        let s = spec("ur5e", NominalKinematics::Model);
        assert_eq!(nominal_table(&s).unwrap(), None);
        assert_eq!(
            nominal_model(&s).unwrap(),
            RobotModel::load("ur5e").unwrap()
        );
        let e = nominal_model(&spec("no-such-arm", NominalKinematics::Model)).unwrap_err();
        assert!(matches!(e, NominalError::Model { .. }), "{e:?}");
    }

    #[test]
    fn calibration_conf_must_be_a_small_regular_file() {
        let model = RobotModel::load("ur5e").unwrap();
        let e = read_calibration_conf(Path::new("/dev/zero"), &model)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.conf");
        let e = read_calibration_conf(&missing, &model).unwrap_err();
        assert!(
            matches!(&e, NominalError::CalibrationConf { path, .. } if *path == missing),
            "{e:?}"
        );
        let big = dir.path().join("big.conf");
        std::fs::write(&big, vec![b'#'; (MAX_CALIBRATION_CONF_BYTES + 1) as usize]).unwrap();
        let e = read_calibration_conf(&big, &model).unwrap_err().to_string();
        assert!(e.contains("larger than 1 MiB"), "{e}");
    }

    #[test]
    fn a_calibration_conf_table_is_recorded_with_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("calibration.conf");
        std::fs::write(
            &path,
            "[mounting]\n\
             delta_theta = [0, 1e-4, 0, 0, 0, 0]\n\
             delta_a = [0, 0, 0, 0, 0, 0]\n\
             delta_d = [0, 0, 0, 0, 0, 0]\n\
             delta_alpha = [0, 0, 0, 0, 0, 0]\n",
        )
        .unwrap();
        let t = nominal_table(&spec(
            "ur5e",
            NominalKinematics::CalibrationConf { path: path.clone() },
        ))
        .unwrap()
        .unwrap();
        assert_eq!(t.source, format!("calibration.conf {}", path.display()));
        assert_ne!(t.mdh, RobotModel::load("ur5e").unwrap().nominal.rows);
    }
}
