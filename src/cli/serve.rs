//! `armcal serve`: the daemon. Opens the store and the configured cell (the simulated
//! one by default), resumes sessions left running, and serves the API and dashboard
//! until Ctrl-C or SIGTERM.

use super::hint;
use armcal::api::{self, AppState};
use armcal::config::{ArmcalConfig, RobotKind};
use armcal::service::{Service, ServiceOptions};
use armcal::store::Role;
use clap::Args;
use std::path::PathBuf;

/// Wall-clock seconds per simulated second when no config file is given: a session of
/// a few dozen poses then finishes in seconds.
const DEFAULT_SIM_TIME_SCALE: f64 = 0.05;

#[derive(Args)]
pub struct ServeArgs {
    /// Configuration file (TOML; see config/armcal.example.toml). Without it: the
    /// simulated cell, sped up.
    #[arg(long, env = "ARMCAL_CONFIG")]
    config: Option<PathBuf>,
    /// Data directory (SQLite database and images); overrides data.dir.
    #[arg(long, env = "ARMCAL_DATA")]
    data: Option<PathBuf>,
    /// Address to listen on, host:port; overrides server.listen.
    #[arg(long, env = "ARMCAL_LISTEN")]
    listen: Option<String>,
    /// Development mode: no bearer tokens (simulated cells only).
    #[arg(long)]
    no_auth: bool,
    /// Create an admin token with this name at start-up and print it once.
    #[arg(long, value_name = "NAME")]
    create_admin_token: Option<String>,
}

pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    let mut cfg = ArmcalConfig::load_or_default(a.config.as_deref()).map_err(|e| {
        hint(
            e,
            "fix the configuration file (see config/armcal.example.toml)",
        )
    })?;
    if a.config.is_none() {
        cfg.sim.time_scale = DEFAULT_SIM_TIME_SCALE;
    }
    let mut cfg = cfg.with_env_overrides(std::env::vars()).map_err(|e| {
        hint(
            e,
            "fix or unset the ARMCAL__SECTION__KEY variable named above",
        )
    })?;
    if let Some(d) = a.data {
        cfg.data.dir = d;
    }
    if let Some(l) = a.listen {
        cfg.server.listen = l;
    }
    if a.no_auth && cfg.robot.kind != RobotKind::Sim {
        return Err(hint(
            anyhow::anyhow!("--no-auth is refused for a real robot"),
            "create tokens instead (--create-admin-token NAME), or use the simulated cell",
        ));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(serve(cfg, !a.no_auth, a.create_admin_token))
}

async fn serve(cfg: ArmcalConfig, auth: bool, admin_token: Option<String>) -> anyhow::Result<()> {
    let listen = cfg.server.listen.clone();
    let auth_failure_limit = cfg.server.auth_failure_limit;
    let data = cfg.data.dir.clone();
    let service = Service::start_with(ServiceOptions::new(cfg, &data))
        .await
        .map_err(|e| {
            hint(
                e,
                "check the data directory (is another armcal running on it?) and the [robot]/[camera] config",
            )
        })?;
    let store = service.store();
    if let Some(name) = admin_token {
        let (_, secret) = store
            .add_token(&name, Role::Admin)
            .await
            .map_err(|e| hint(e, "choose another --create-admin-token name"))?;
        println!("admin token '{name}' (shown once): {secret}");
    } else if auth && store.list_tokens().await?.is_empty() {
        let (_, secret) = store.add_token("admin", Role::Admin).await?;
        println!("first start: admin token 'admin' (shown once, keep it): {secret}");
    }
    let listener = tokio::net::TcpListener::bind(&listen).await.map_err(|e| {
        hint(
            anyhow::anyhow!("binding {listen}: {e}"),
            "use --listen with a free host:port",
        )
    })?;
    let addr = listener.local_addr()?;
    println!(
        "armcal serving {} on http://{addr}/ (data in {}){}",
        if service.sim().is_some() {
            "the simulated cell"
        } else {
            "the configured cell"
        },
        data.display(),
        if auth {
            ""
        } else {
            " without auth (--no-auth)"
        }
    );
    let state = AppState::new(service.clone(), auth).with_auth_failure_limit(auth_failure_limit);
    api::serve(listener, state, shutdown_signal()).await?;
    println!("armcal: shutting down; running sessions resume at the next start");
    service.shutdown().await;
    service.store().close().await;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
