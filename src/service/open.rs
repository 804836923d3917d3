//! The convenience for the daemon, tests and benches: open the store and the cell a
//! configuration describes and start a [`Service`] on them. The hardware factories of
//! the hardware layer are called here and nowhere else in the service.

use super::settings::DEFAULT_SETTLE;
use super::{CellParts, Service, ServiceError, ServiceSettings};
use crate::config::{ArmcalConfig, RobotKind};
use crate::hardware::open::open_cell as open_specified_cell;
use crate::hardware::sim::{SimCell, SimOptions};
use crate::hardware::ur::nominal::nominal_table;
use crate::hardware::{Camera, Robot};
use crate::sim::WorldOptions;
use crate::store::Store;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Everything [`Service::start_with`] needs.
#[derive(Debug, Clone)]
pub struct ServiceOptions {
    /// The configuration (robot, camera, sim sections are used).
    pub config: ArmcalConfig,
    /// Data directory of the store.
    pub data_dir: PathBuf,
    /// World of the simulated cell instead of `config.world_options()` (tests use
    /// small images to stay fast).
    pub world: Option<WorldOptions>,
    /// Simulated-cell options instead of `config.sim_options()`.
    pub sim: Option<SimOptions>,
    /// Extra wall-clock wait after a move before grabbing (vibration of a real arm).
    pub settle: Duration,
}

impl ServiceOptions {
    /// Defaults for a configuration and data directory.
    pub fn new(config: ArmcalConfig, data_dir: impl Into<PathBuf>) -> Self {
        ServiceOptions {
            config,
            data_dir: data_dir.into(),
            world: None,
            sim: None,
            settle: DEFAULT_SETTLE,
        }
    }
}

impl Service {
    /// Opens the store in `data_dir` and the configured cell, and starts the service
    /// on them ([`Service::new`]).
    pub async fn start(
        config: ArmcalConfig,
        data_dir: impl Into<PathBuf>,
    ) -> Result<Service, ServiceError> {
        Self::start_with(ServiceOptions::new(config, data_dir)).await
    }

    /// [`Service::start`] with every option.
    pub async fn start_with(opts: ServiceOptions) -> Result<Service, ServiceError> {
        let store = Store::open_with(
            &opts.data_dir,
            Duration::from_millis(opts.config.data.busy_timeout_ms),
        )
        .await?;
        let cfg = opts.config.clone();
        let (world, sim_opts) = (opts.world.clone(), opts.sim.clone());
        let cell = tokio::task::spawn_blocking(move || open_cell(&cfg, world, sim_opts))
            .await
            .map_err(|e| ServiceError::Internal(format!("opening the cell: {e}")))??;
        // Read once at start: every session created by this process records it, so a
        // later solve starts from what the captures were planned with.
        let cfg = opts.config.clone();
        let nominal = tokio::task::spawn_blocking(move || {
            let spec = cfg.nominal_spec().map_err(ServiceError::cell)?;
            nominal_table(&spec).map_err(ServiceError::cell)
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("reading the nominal kinematics: {e}")))??;
        if let Some(n) = &nominal {
            tracing::info!(source = %n.source, "nominal kinematics read");
        }
        let mut settings = ServiceSettings::from_config(&opts.config, cell.sim.as_ref())?;
        settings.settle = opts.settle;
        settings.nominal = nominal;
        Service::new(store, cell, settings).await
    }
}

/// The configured cell; with a world or sim override, the simulated cell built from
/// them.
fn open_cell(
    cfg: &ArmcalConfig,
    world: Option<WorldOptions>,
    sim: Option<SimOptions>,
) -> Result<CellParts, ServiceError> {
    if cfg.robot.kind == RobotKind::Sim && (world.is_some() || sim.is_some()) {
        cfg.validate().map_err(ServiceError::cell)?;
        let cell = SimCell::from_world_options(
            &world.unwrap_or_else(|| cfg.world_options()),
            cfg.sim.seed,
            sim.unwrap_or_else(|| cfg.sim_options()),
        )
        .map_err(ServiceError::cell)?;
        let robot: Arc<dyn Robot> = Arc::new(cell.robot());
        let camera: Arc<dyn Camera> = Arc::new(cell.camera());
        return Ok(CellParts {
            robot,
            camera,
            sim: Some(cell),
        });
    }
    let spec = cfg.cell_spec().map_err(ServiceError::cell)?;
    let c = open_specified_cell(spec).map_err(ServiceError::cell)?;
    Ok(CellParts {
        robot: Arc::from(c.robot),
        camera: Arc::from(c.camera),
        sim: c.sim,
    })
}
