//! Opening a cell: a robot, a camera, or both, from hardware-level descriptions
//! ([`RobotSpec`], [`CameraSpec`]). The configuration turns its `[robot]`, `[camera]`
//! and `[sim]` sections into these (`ArmcalConfig::cell_spec` and friends); nothing
//! here reads a configuration.
//!
//! A simulated camera looks into the simulated arm's world, so it opens only together
//! with a simulated robot ([`open_cell`]); where both are simulated they share one
//! [`SimCell`].
//!
//! ```
//! use armcal::hardware::open::{CameraSpec, CellSpec, RobotSpec, SimSpec, open_cell};
//! use armcal::hardware::sim::SimOptions;
//! use armcal::sim::WorldOptions;
//! let sim = SimSpec { world: WorldOptions::default(), seed: 0, options: SimOptions::instant() };
//! let cell = open_cell(CellSpec { robot: RobotSpec::Sim(sim), camera: CameraSpec::Sim }).unwrap();
//! assert_eq!(cell.robot.model(), "panda");
//! assert!(cell.sim.is_some());
//! ```

use std::path::PathBuf;

use super::replay::{EndBehaviour, ReplayCamera};
use super::sim::{SimCell, SimCellError, SimOptions};
use super::ur::{UrConfig, UrRobot};
use super::v4l2::V4l2Options;
use super::{Camera, CameraError, Robot, RobotError};
use crate::sim::WorldOptions;

/// A simulated cell: its world, the world's seed and the cell's tunables.
#[derive(Debug, Clone)]
pub struct SimSpec {
    /// The world (robot model, placements, camera, boards).
    pub world: WorldOptions,
    /// Seed of the world (the same seed gives the same world as `armcal sim dataset`).
    pub seed: u64,
    /// Timing, faults and rendering of the cell.
    pub options: SimOptions,
}

/// Which robot to open.
// The simulated cell's options make the `Sim` variant large; a spec is built once per
// cell opened, so boxing it would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum RobotSpec {
    /// The simulated arm, on a simulated cell of its own (or shared with a simulated
    /// camera by [`open_cell`]).
    Sim(SimSpec),
    /// A Universal Robots controller.
    Ur(UrConfig),
    /// A Franka Emika Panda through the FCI.
    #[cfg(feature = "franka")]
    Franka(super::franka::FrankaConfig),
}

impl RobotSpec {
    /// The driver's name: `"sim"`, `"ur"` or `"franka"`.
    pub fn kind(&self) -> &'static str {
        match self {
            RobotSpec::Sim(_) => "sim",
            RobotSpec::Ur(_) => "ur",
            #[cfg(feature = "franka")]
            RobotSpec::Franka(_) => "franka",
        }
    }
}

/// Which camera to open.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSpec {
    /// The simulated wrist camera (needs the simulated robot's cell).
    Sim,
    /// The images of a directory, in file-name order; stops at the end.
    Replay(PathBuf),
    /// A V4L2 device (needs feature `v4l2`).
    V4l2(V4l2Options),
}

impl CameraSpec {
    /// The camera's name: `"sim"`, `"replay"` or `"v4l2"`.
    pub fn kind(&self) -> &'static str {
        match self {
            CameraSpec::Sim => "sim",
            CameraSpec::Replay(_) => "replay",
            CameraSpec::V4l2(_) => "v4l2",
        }
    }
}

/// A robot and a camera to open together.
#[derive(Debug, Clone)]
pub struct CellSpec {
    /// The arm.
    pub robot: RobotSpec,
    /// The camera.
    pub camera: CameraSpec,
}

/// Errors opening hardware.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The robot could not be reached or set up.
    #[error("robot ({kind} at {host}): {source}")]
    Robot {
        /// The driver ([`RobotSpec::kind`]).
        kind: &'static str,
        /// Address tried.
        host: String,
        /// Driver error.
        source: RobotError,
    },
    /// The camera could not be opened.
    #[error("camera ({kind}): {source}")]
    Camera {
        /// The camera ([`CameraSpec::kind`]).
        kind: &'static str,
        /// Camera error.
        source: CameraError,
    },
    /// The simulated cell could not be made.
    #[error(transparent)]
    Sim(#[from] SimCellError),
    /// A simulated camera without a simulated cell to look into.
    #[error(
        "the simulated camera sees the simulated arm's world: open it with the simulated robot, or use a replay camera"
    )]
    SimCameraWithoutSimRobot,
    /// A device this build cannot drive.
    #[error("{device} is not supported in this build: {reason}")]
    Unsupported {
        /// What was asked for.
        device: &'static str,
        /// What to do instead.
        reason: &'static str,
    },
}

/// The robot, the camera and, where they are simulated, the cell behind them.
pub struct Cell {
    /// The arm.
    pub robot: Box<dyn Robot>,
    /// The camera.
    pub camera: Box<dyn Camera>,
    /// The simulated cell behind them, if any (faults, ground truth).
    pub sim: Option<SimCell>,
}

impl std::fmt::Debug for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cell")
            .field("robot", &self.robot.model())
            .field("camera", &self.camera.info())
            .field("sim", &self.sim)
            .finish()
    }
}

/// A simulated cell.
pub fn open_sim(spec: &SimSpec) -> Result<SimCell, OpenError> {
    Ok(SimCell::from_world_options(
        &spec.world,
        spec.seed,
        spec.options.clone(),
    )?)
}

/// A robot alone (a simulated one gets a cell of its own). Connects to a real one.
pub fn open_robot(spec: RobotSpec) -> Result<Box<dyn Robot>, OpenError> {
    match spec {
        RobotSpec::Sim(s) => Ok(Box::new(open_sim(&s)?.robot())),
        RobotSpec::Ur(uc) => {
            let host = uc.host.clone();
            UrRobot::connect(uc)
                .map(|r| Box::new(r) as Box<dyn Robot>)
                .map_err(|source| OpenError::Robot {
                    kind: "ur",
                    host,
                    source,
                })
        }
        #[cfg(feature = "franka")]
        RobotSpec::Franka(fc) => {
            let host = fc.host.clone();
            super::franka::FrankaRobot::connect(fc)
                .map(|r| Box::new(r) as Box<dyn Robot>)
                .map_err(|source| OpenError::Robot {
                    kind: "franka",
                    host,
                    source,
                })
        }
    }
}

/// A camera; a simulated camera needs the simulated cell it looks into.
pub fn open_camera(spec: &CameraSpec, sim: Option<&SimCell>) -> Result<Box<dyn Camera>, OpenError> {
    match spec {
        CameraSpec::Sim => match sim {
            Some(cell) => Ok(Box::new(cell.camera())),
            None => Err(OpenError::SimCameraWithoutSimRobot),
        },
        CameraSpec::Replay(path) => ReplayCamera::open(path, EndBehaviour::Stop)
            .map(|r| Box::new(r) as Box<dyn Camera>)
            .map_err(|source| OpenError::Camera {
                kind: "replay",
                source,
            }),
        #[cfg(feature = "v4l2")]
        CameraSpec::V4l2(o) => super::v4l2::V4l2Camera::open(o)
            .map(|cam| Box::new(cam) as Box<dyn Camera>)
            .map_err(|source| OpenError::Camera {
                kind: "v4l2",
                source,
            }),
        #[cfg(not(feature = "v4l2"))]
        CameraSpec::V4l2(_) => Err(OpenError::Unsupported {
            device: "a V4L2 camera",
            reason: "this armcal was built without the `v4l2` feature; rebuild with default features (needs libclang-dev), or use camera.kind = \"replay\" with recorded images",
        }),
    }
}

/// A robot and a camera, one simulated cell shared between them where both are
/// simulated. The camera opens first: a camera that cannot open should not wait for a
/// robot connection attempt.
pub fn open_cell(spec: CellSpec) -> Result<Cell, OpenError> {
    let sim = match &spec.robot {
        RobotSpec::Sim(s) => Some(open_sim(s)?),
        _ => None,
    };
    let camera = open_camera(&spec.camera, sim.as_ref())?;
    let robot: Box<dyn Robot> = match &sim {
        Some(cell) => Box::new(cell.robot()),
        None => open_robot(spec.robot)?,
    };
    Ok(Cell { robot, camera, sim })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_sim() -> SimSpec {
        SimSpec {
            world: WorldOptions {
                placements: 2,
                ..WorldOptions::default()
            },
            seed: 0,
            options: SimOptions::instant(),
        }
    }

    #[test]
    fn a_simulated_cell_shares_one_world() {
        let cell = open_cell(CellSpec {
            robot: RobotSpec::Sim(small_sim()),
            camera: CameraSpec::Sim,
        })
        .unwrap();
        assert_eq!(cell.robot.model(), "panda");
        assert!(cell.sim.is_some());
        assert_eq!(cell.camera.info().width, 1920);
        let robot = open_robot(RobotSpec::Sim(small_sim())).unwrap();
        assert_eq!(robot.joint_state().unwrap().positions.len(), 7);
    }

    #[test]
    fn a_simulated_camera_needs_the_simulated_robot() {
        let ur = || {
            let mut uc = UrConfig::new("127.0.0.1", "ur5e");
            uc.rtde_port = 1;
            RobotSpec::Ur(uc)
        };
        let e = open_cell(CellSpec {
            robot: ur(),
            camera: CameraSpec::Sim,
        })
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(e.contains("simulated camera"), "{e}");
        // Nothing listens on port 1: the robot alone fails with the driver's error.
        let Err(e) = open_robot(ur()) else {
            panic!("connected to port 1")
        };
        assert!(
            matches!(
                e,
                OpenError::Robot {
                    kind: "ur",
                    source: RobotError::Disconnected { .. },
                    ..
                }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn a_missing_replay_directory_is_a_camera_error() {
        let dir = tempfile::tempdir().unwrap();
        let e = open_camera(&CameraSpec::Replay(dir.path().join("none")), None)
            .err()
            .expect("no such directory");
        assert!(
            matches!(e, OpenError::Camera { kind: "replay", .. }),
            "{e:?}"
        );
    }

    /// A device path that does not exist, a regular file and a character device that is
    /// not a camera each fail at open with a typed error that says what to set.
    #[cfg(feature = "v4l2")]
    #[test]
    fn v4l2_open_names_bad_device_paths() {
        use crate::hardware::v4l2::DeviceSelector;
        use std::path::Path;
        let open = |path: &Path| {
            let mut o = V4l2Options::new(DeviceSelector::Path(path.to_path_buf()));
            o.timeout = std::time::Duration::from_millis(200);
            match open_camera(&CameraSpec::V4l2(o), None) {
                Ok(_) => panic!("{} opened as a camera", path.display()),
                Err(OpenError::Camera { kind, source }) => {
                    assert_eq!(kind, "v4l2");
                    source
                }
                Err(other) => panic!("{other:?}"),
            }
        };
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("video99");
        let e = open(&missing);
        assert!(matches!(e, CameraError::Disconnected { .. }), "{e:?}");
        assert!(
            e.to_string().contains("no device file") && e.to_string().contains("ls /dev/video*"),
            "{e}"
        );
        let file = dir.path().join("not-a-camera");
        std::fs::write(&file, b"frames").unwrap();
        let e = open(&file);
        assert!(matches!(e, CameraError::Unsupported { .. }), "{e:?}");
        assert!(
            e.to_string().contains("is not a V4L2 capture device")
                && e.to_string().contains("v4l2-ctl --list-devices"),
            "{e}"
        );
        // A character device that answers no V4L2 ioctl (VIDIOC_QUERYCAP: ENOTTY).
        let e = open(Path::new("/dev/null"));
        assert!(matches!(e, CameraError::Unsupported { .. }), "{e:?}");
        assert!(e.to_string().contains("VIDIOC_QUERYCAP"), "{e}");
    }
}
