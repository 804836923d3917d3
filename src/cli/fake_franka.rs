//! `armcal fake-franka` (feature `franka`): a fake Franka Panda controller on one
//! loopback address (TCP port 1337 and the UDP state stream, research interface of
//! system version 4.x), moving the Panda model's nominal kinematics, for trying the
//! Franka driver, the CLI and the daemon without an arm. Runs until Ctrl-C,
//! `--seconds N`, or with `--stdin` until standard input closes.

use super::hint;
use armcal::geometry::pose_to_rows;
use armcal::hardware::franka::{FakeFranka, FakeFrankaConfig};
use armcal::kinematics::{RobotModel, fk};
use clap::Args;

#[derive(Args, Debug)]
pub struct FakeFrankaArgs {
    /// Loopback address to serve on (libfranka always connects to port 1337; use
    /// 127.0.0.N to run several fakes).
    #[arg(long, default_value = "127.0.0.1")]
    address: std::net::IpAddr,
    /// Stop after this many seconds instead of running until Ctrl-C.
    #[arg(long)]
    seconds: Option<f64>,
    /// Stop when standard input reaches end of file.
    #[arg(long)]
    stdin: bool,
    /// Print the address as one JSON line.
    #[arg(long)]
    json: bool,
}

pub fn run(a: FakeFrankaArgs) -> anyhow::Result<()> {
    if let Some(s) = a.seconds
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(hint(
            anyhow::anyhow!("--seconds {s} must be a non-negative number"),
            "pass e.g. --seconds 60, or leave it out to run until Ctrl-C",
        ));
    }
    let model = RobotModel::load("panda").map_err(|e| hint(e, "the Panda model is built in"))?;
    let Ok(home) = <[f64; 7]>::try_from(model.home.as_slice()) else {
        return Err(anyhow::anyhow!("the Panda model does not have 7 joints"));
    };
    let nominal = model.nominal.clone();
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
    let fake = FakeFranka::start(FakeFrankaConfig::new(a.address, home, kinematics)).map_err(
        |e| {
            hint(
                e,
                "another program (or fake-franka) serves port 1337 there: pass --address 127.0.0.2 (any 127.0.0.N)",
            )
        },
    )?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "robot": "panda", "host": a.address.to_string(), "port": 1337 })
        );
    } else {
        println!(
            "fake Franka Panda on {}:1337 (research interface version {}); use [robot] kind = \"franka\", host = \"{}\", realtime = \"ignore\"; Ctrl-C stops it",
            a.address,
            armcal::hardware::franka::protocol::VERSION,
            a.address
        );
    }
    super::common::run_until_told(a.stdin, a.seconds);
    drop(fake);
    Ok(())
}
