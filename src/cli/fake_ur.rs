//! `armcal fake-ur`: a fake UR controller on 127.0.0.1 (RTDE, URScript, dashboard,
//! primary interface) that drives a robot model's kinematics (nominal, or calibrated by
//! a `calibration.conf`'s deltas, which it also reports as KinematicsInfo), for trying the UR driver, the CLI
//! and the daemon without an arm.
//!
//! It runs until the process is ended: Ctrl-C (the default SIGINT action ends the
//! process and the OS closes the sockets), `--seconds N`, or, with `--stdin`, when
//! standard input closes (for scripts that pipe into it).

use super::hint;
use armcal::export::ur::{
    DhRow, kinematics_info_of, model_with_dh, nominal_dh, parse_ur_calibration_conf,
};
use armcal::geometry::pose_to_rows;
use armcal::hardware::ur::{FakeUr, FakeUrConfig};
use armcal::kinematics::{RobotModel, fk};
use clap::Args;

#[derive(Args, Debug)]
pub struct FakeUrArgs {
    /// RTDE port to listen on (0 = any free port).
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    /// Secondary-interface (URScript) port (0 = any free port).
    #[arg(long, default_value_t = 30002)]
    script_port: u16,
    /// Dashboard-server port (0 = any free port).
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// Primary-interface port, streaming the calibrated kinematics (0 = any free port).
    #[arg(long, default_value_t = 30001)]
    primary_port: u16,
    /// A UR `calibration.conf` whose `[mounting]` deltas (on the model's nominal DH
    /// table) the fake reports and moves with; default: the nominal table.
    #[arg(long)]
    calibration_conf: Option<std::path::PathBuf>,
    /// Robot model whose nominal kinematics give the TCP pose (a 6-joint model).
    #[arg(long, default_value = "ur5e")]
    robot: String,
    /// Stop after this many seconds instead of running until Ctrl-C.
    #[arg(long)]
    seconds: Option<f64>,
    /// Stop when standard input reaches end of file.
    #[arg(long)]
    stdin: bool,
    /// Print the bound ports as one JSON line.
    #[arg(long)]
    json: bool,
}

/// The DH table the fake reports: the model's nominal one plus a file's deltas.
fn fake_dh(model: &RobotModel, file: Option<&std::path::Path>) -> anyhow::Result<Vec<DhRow>> {
    let nominal = nominal_dh(model).map_err(|e| hint(e, "pass --robot ur5e or ur10e"))?;
    let Some(path) = file else {
        return Ok(nominal);
    };
    let text = std::fs::read_to_string(path).map_err(|e| {
        hint(
            anyhow::anyhow!("cannot read {}: {e}", path.display()),
            "pass an existing calibration.conf with --calibration-conf",
        )
    })?;
    parse_ur_calibration_conf(&text)
        .and_then(|f| f.effective(&nominal))
        .map_err(|e| {
            hint(
                e,
                "the file needs [mounting] delta_theta, delta_a, delta_d and delta_alpha with one value per joint",
            )
        })
}

/// `Ur5e` -> `UR5`: what a controller answers to the dashboard's `get robot model`.
fn dashboard_model(name: &str) -> String {
    let up = name.to_ascii_uppercase();
    up.strip_suffix('E').unwrap_or(&up).to_string()
}

pub fn run(a: FakeUrArgs) -> anyhow::Result<()> {
    if let Some(s) = a.seconds
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(hint(
            anyhow::anyhow!("--seconds {s} must be a non-negative number"),
            "pass e.g. --seconds 60, or leave it out to run until Ctrl-C",
        ));
    }
    let model = RobotModel::load(&a.robot)
        .map_err(|e| hint(e, "pass --robot ur5e or ur10e (or a 6-joint model file)"))?;
    let n = model.joints();
    let Ok(home) = <[f64; 6]>::try_from(model.home.as_slice()) else {
        return Err(hint(
            anyhow::anyhow!("the fake UR drives 6 joints; model {} has {n}", model.name),
            "pass --robot ur5e or ur10e",
        ));
    };
    let dh = fake_dh(&model, a.calibration_conf.as_deref())?;
    let info = kinematics_info_of(&dh, 2).map_err(|e| hint(e, "pass --robot ur5e or ur10e"))?;
    let calibrated = model_with_dh(&model, &dh).map_err(|e| {
        hint(
            e,
            "the fake reports UR kinematics: pass --robot ur5e or ur10e",
        )
    })?;
    let nominal = calibrated.nominal.clone();
    let identity = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let kinematics = Box::new(move |q: &[f64]| {
        fk(&nominal, q)
            .map(|p| pose_to_rows(&p))
            .unwrap_or(identity)
    });
    let mut cfg = FakeUrConfig::new(home, kinematics);
    cfg.rtde_port = a.rtde_port;
    cfg.script_port = a.script_port;
    cfg.dashboard_port = a.dashboard_port;
    cfg.primary_port = a.primary_port;
    cfg.kinematics_info = Some(info);
    cfg.robot_model = dashboard_model(&model.name);
    let fake = FakeUr::start(cfg).map_err(|e| {
        hint(
            e,
            "another program (or fake-ur) holds the port: pass other ports, or 0 for free ones",
        )
    })?;
    if a.json {
        let v = serde_json::json!({
            "robot": model.name, "host": "127.0.0.1", "rtde_port": fake.rtde_port(),
            "script_port": fake.script_port(), "dashboard_port": fake.dashboard_port(),
            "primary_port": fake.primary_port(),
        });
        println!("{v}");
    } else {
        println!(
            "fake UR ({}, {} kinematics) on 127.0.0.1: rtde_port {} script_port {} dashboard_port {} primary_port {}",
            model.name,
            if a.calibration_conf.is_some() {
                "calibration.conf"
            } else {
                "nominal"
            },
            fake.rtde_port(),
            fake.script_port(),
            fake.dashboard_port(),
            fake.primary_port()
        );
        println!(
            "use [robot] kind = \"ur\", host = \"127.0.0.1\" and these ports in armcal.toml; Ctrl-C stops it"
        );
    }
    super::common::run_until_told(a.stdin, a.seconds);
    drop(fake);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dashboard_model_names() {
        assert_eq!(dashboard_model("ur5e"), "UR5");
        assert_eq!(dashboard_model("ur10e"), "UR10");
        assert_eq!(dashboard_model("ur5"), "UR5");
    }
}
