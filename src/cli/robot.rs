//! `armcal robot status|move|kinematics`: read or move the configured robot (default:
//! the simulated cell, which lives only for the one command and starts at home), or
//! print a UR controller's calibrated kinematics.

use super::hint;
use armcal::config::{ArmcalConfig, ConfigError, RobotKind};
use armcal::export::ur::{DhRow, dh_rows_of, model_with_dh, nominal_dh};
use armcal::hardware::open::{OpenError, open_robot};
use armcal::hardware::robot::rotvec_from_pose;
use armcal::hardware::ur::nominal::read_controller_kinematics;
use armcal::hardware::{Robot, RobotError};
use armcal::kinematics::RobotModel;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum RobotCommand {
    /// Print mode, safety state, joints and flange pose.
    Status(StatusArgs),
    /// Move to joint positions and wait until the arm has settled.
    Move(MoveArgs),
    /// Print the calibrated DH table a UR controller reports (primary interface), its
    /// deltas from the model's nominal table, and armcal's rows converted from it.
    Kinematics(KinematicsArgs),
    /// Clear a latched Franka reflex (automatic error recovery), once its cause is gone.
    #[cfg(feature = "franka")]
    Recover(StatusArgs),
}

/// Which configuration to use.
#[derive(Args, Debug)]
pub struct ConfigArg {
    /// Configuration file (see config/armcal.example.toml); default: a simulated cell.
    #[arg(long, env = "ARMCAL_CONFIG")]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct StatusArgs {
    #[command(flatten)]
    cfg: ConfigArg,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
pub struct KinematicsArgs {
    #[command(flatten)]
    cfg: ConfigArg,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Also write armcal's rows as a robot model file (the model's limits and home),
    /// usable as `robot.model = FILE` and as a dataset's "robot".
    #[arg(long, value_name = "FILE")]
    model_file: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct MoveArgs {
    /// Target joint positions, rad, comma-separated (e.g. 0,-0.785,0,-2.356,0,1.571,0.785).
    #[arg(
        long,
        required = true,
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    joints: Vec<f64>,
    #[command(flatten)]
    cfg: ConfigArg,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: RobotCommand) -> anyhow::Result<()> {
    match cmd {
        RobotCommand::Status(a) => status(a),
        RobotCommand::Move(a) => move_to(a),
        RobotCommand::Kinematics(a) => kinematics(a),
        #[cfg(feature = "franka")]
        RobotCommand::Recover(a) => recover(a),
    }
}

fn load(c: &ConfigArg) -> anyhow::Result<ArmcalConfig> {
    ArmcalConfig::load_or_default(c.config.as_deref())
        .and_then(|cfg| cfg.with_env_overrides(std::env::vars()))
        .map_err(|e| {
            let h = match &e {
                ConfigError::Read { source, .. }
                    if source.kind() == std::io::ErrorKind::PermissionDenied =>
                {
                    "make the file readable by this user, or pass another with --config"
                }
                ConfigError::Read { .. } => {
                    "pass an existing file with --config (or unset ARMCAL_CONFIG)"
                }
                _ => "fix the key named above; config/armcal.example.toml documents every key",
            };
            hint(e, h)
        })
}

fn open(cfg: &ArmcalConfig) -> anyhow::Result<Box<dyn Robot>> {
    let spec = cfg.robot_spec().map_err(|e| {
        hint(
            e,
            "fix the key named above; config/armcal.example.toml documents every key",
        )
    })?;
    open_robot(spec).map_err(|e| {
        let h = match &e {
            OpenError::Robot { .. } => {
                "check robot.host and the ports, that the controller is on (or `armcal fake-ur` runs), and remote control mode"
            }
            _ => "check the [robot] and [sim] sections of the configuration",
        };
        hint(e, h)
    })
}

fn robot_hint(e: &RobotError) -> &'static str {
    match e {
        RobotError::LimitViolation { .. } => {
            "choose joints inside the limits minus robot.limit_margin (`armcal robot status` shows where the arm is)"
        }
        RobotError::InvalidRequest { .. } => {
            "pass one value per joint, in radians, comma-separated, and fractions in (0, 1]"
        }
        RobotError::ProtectiveStop { .. } => {
            "remove the cause, then unlock the protective stop (UR: teach pendant; Franka: `armcal robot recover` after a reflex, or release the user stop), then retry"
        }
        RobotError::Disconnected { .. } => {
            "check the network and that the controller is on, then retry"
        }
        RobotError::Timeout { .. } => {
            "the controller stopped answering or the move took too long; check the pendant"
        }
        RobotError::Rejected { .. } => "see the controller's reason above",
        RobotError::Aborted { .. } => "the move was stopped; check the pendant, then retry",
        RobotError::Protocol { .. } => "check the controller software version",
    }
}

fn kind_name(cfg: &ArmcalConfig) -> &'static str {
    match cfg.robot.kind {
        RobotKind::Sim => "sim",
        RobotKind::Ur => "ur",
        RobotKind::Franka => "franka",
    }
}

fn fmt_joints(q: &[f64]) -> String {
    q.iter()
        .map(|v| format!("{v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn status(a: StatusArgs) -> anyhow::Result<()> {
    let cfg = load(&a.cfg)?;
    let robot = open(&cfg)?;
    let with_hint = |e: RobotError| {
        let h = robot_hint(&e);
        hint(e, h)
    };
    let st = robot.status().map_err(with_hint)?;
    let js = robot.joint_state().map_err(with_hint)?;
    let pose = robot.flange_pose().map_err(with_hint)?;
    if a.json {
        let v = serde_json::json!({
            "robot": robot.model(), "kind": kind_name(&cfg), "status": st,
            "joints": js, "flange_pose": pose,
        });
        println!("{v}");
        return Ok(());
    }
    let p = rotvec_from_pose(&pose);
    let yes = |b: bool| if b { "yes" } else { "no" };
    println!("robot    {} ({})", robot.model(), kind_name(&cfg));
    println!(
        "mode     {:?}, safety {:?}, program running: {}, remote control: {}",
        st.mode,
        st.safety,
        yes(st.program_running),
        st.remote_control.map(yes).unwrap_or("unknown")
    );
    if let Some(e) = &st.error {
        println!("error    {e}");
    }
    println!(
        "joints   [{}] rad (t = {:.3} s)",
        fmt_joints(&js.positions),
        js.timestamp
    );
    println!(
        "flange   x {:.4} y {:.4} z {:.4} m, rotvec [{:.4}, {:.4}, {:.4}] rad{}",
        p[0],
        p[1],
        p[2],
        p[3],
        p[4],
        p[5],
        if cfg.robot.kind == RobotKind::Sim {
            " (simulated: true kinematics)"
        } else {
            ""
        }
    );
    Ok(())
}

fn move_to(a: MoveArgs) -> anyhow::Result<()> {
    let cfg = load(&a.cfg)?;
    let robot = open(&cfg)?;
    let limits = cfg.robot.motion_limits();
    let rep = robot.move_joints(&a.joints, &limits).map_err(|e| {
        let h = robot_hint(&e);
        hint(e, h)
    })?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "robot": robot.model(), "report": rep })
        );
    } else {
        println!(
            "moved {} to [{}] rad in {:.2} s (max joint error {:.2e} rad)",
            robot.model(),
            fmt_joints(&rep.final_positions),
            rep.elapsed.as_secs_f64(),
            rep.max_joint_error
        );
    }
    Ok(())
}

#[cfg(feature = "franka")]
fn recover(a: StatusArgs) -> anyhow::Result<()> {
    let cfg = load(&a.cfg)?;
    if cfg.robot.kind != RobotKind::Franka {
        return Err(hint(
            anyhow::anyhow!(
                "`armcal robot recover` clears a Franka reflex; the configured robot is kind \"{}\"",
                kind_name(&cfg)
            ),
            "pass a config with robot.kind = \"franka\" and robot.host",
        ));
    }
    cfg.validate()
        .map_err(|e| hint(e, "fix the key named above"))?;
    let robot =
        armcal::hardware::franka::FrankaRobot::connect(cfg.robot.franka_config()).map_err(|e| {
            hint(
                e,
                "check robot.host, that FCI is active in Desk (or `armcal fake-franka` runs)",
            )
        })?;
    robot.recover().map_err(|e| {
        let h = robot_hint(&e);
        hint(e, h)
    })?;
    let st = robot.status().map_err(|e| {
        let h = robot_hint(&e);
        hint(e, h)
    })?;
    if a.json {
        println!("{}", serde_json::json!({ "robot": "panda", "status": st }));
    } else {
        println!("recovered: mode {:?}, safety {:?}", st.mode, st.safety);
    }
    Ok(())
}

fn kinematics(a: KinematicsArgs) -> anyhow::Result<()> {
    let cfg = load(&a.cfg)?;
    if cfg.robot.kind != RobotKind::Ur {
        return Err(hint(
            anyhow::anyhow!(
                "`armcal robot kinematics` reads a UR controller; the configured robot is kind \"{}\"",
                kind_name(&cfg)
            ),
            "pass a config with robot.kind = \"ur\" and robot.host (`armcal fake-ur` runs a fake controller)",
        ));
    }
    let model = RobotModel::load(cfg.robot.model_name())
        .map_err(|e| hint(e, "set robot.model to a UR arm (ur5e, ur10e)"))?;
    let host = cfg.robot.host.as_deref().unwrap_or_default();
    let info = read_controller_kinematics(host, cfg.robot.primary_port).map_err(|e| {
        hint(
            e,
            "check robot.host and robot.primary_port, and that the controller is on (or `armcal fake-ur` runs)",
        )
    })?;
    let dh = dh_rows_of(&info);
    let nominal = nominal_dh(&model).map_err(|e| hint(e, "set robot.model to a UR arm"))?;
    let converted =
        model_with_dh(&model, &dh).map_err(|e| hint(e, "set robot.model to a UR arm"))?;
    let delta = |f: fn(&DhRow) -> f64| -> Vec<f64> {
        dh.iter().zip(&nominal).map(|(e, n)| f(e) - f(n)).collect()
    };
    if let Some(path) = &a.model_file {
        let header = format!(
            "{}: the factory-calibrated kinematics the controller at {}:{} reported\n\
             (KinematicsInfo, calibration_status {}, checksums {:?}), converted exactly to\n\
             armcal's modified DH rows with Hayati's beta by `armcal robot kinematics`.",
            model.name,
            cfg.robot.host.as_deref().unwrap_or(""),
            cfg.robot.primary_port,
            info.calibration_status,
            info.checksum
        );
        let text = converted.to_toml(&header)?;
        super::solve::write_atomic(path, text.as_bytes()).map_err(|e| {
            hint(
                e,
                "check that the directory of --model-file exists and is writable",
            )
        })?;
        if !a.json {
            println!("wrote {}", path.display());
        }
    }
    if a.json {
        let col = |f: fn(&DhRow) -> f64| -> Vec<f64> { dh.iter().map(f).collect() };
        let v = serde_json::json!({
            "robot": model.name, "host": cfg.robot.host, "port": cfg.robot.primary_port,
            "calibration_status": info.calibration_status, "checksum": info.checksum,
            "dh": {"theta": col(|r| r.theta), "a": col(|r| r.a), "d": col(|r| r.d), "alpha": col(|r| r.alpha)},
            "delta": {"theta": delta(|r| r.theta), "a": delta(|r| r.a), "d": delta(|r| r.d), "alpha": delta(|r| r.alpha)},
            "mdh": converted.nominal.rows,
        });
        println!("{v}");
        return Ok(());
    }
    println!(
        "{} at {}:{} (primary interface), calibration_status {}, checksums {:?}",
        model.name,
        cfg.robot.host.as_deref().unwrap_or(""),
        cfg.robot.primary_port,
        info.calibration_status,
        info.checksum
    );
    println!("standard DH (UR): RotZ(q + theta) TransZ(d) TransX(a) RotX(alpha); m, rad");
    println!(
        "{:>6} {:>14} {:>14} {:>14} {:>14} | {:>11} {:>11} {:>11} {:>11}",
        "joint", "theta", "a", "d", "alpha", "dtheta", "da", "dd", "dalpha"
    );
    let (dt, da, dd, dal) = (
        delta(|r| r.theta),
        delta(|r| r.a),
        delta(|r| r.d),
        delta(|r| r.alpha),
    );
    for (i, r) in dh.iter().enumerate() {
        println!(
            "{:>6} {:>14.9} {:>14.9} {:>14.9} {:>14.9} | {:>11.3e} {:>11.3e} {:>11.3e} {:>11.3e}",
            i + 1,
            r.theta,
            r.a,
            r.d,
            r.alpha,
            dt[i],
            da[i],
            dd[i],
            dal[i]
        );
    }
    println!("armcal rows (modified DH + beta, exact; robot.nominal = \"controller\" uses them):");
    println!(
        "{:>6} {:>14} {:>14} {:>14} {:>14} {:>14}",
        "row", "alpha", "a", "beta", "theta", "d"
    );
    let mdh = &converted.nominal;
    for (i, r) in mdh.rows.iter().enumerate() {
        println!(
            "{:>6} {:>14.9} {:>14.9} {:>14.9} {:>14.9} {:>14.9}",
            mdh.row_name(i),
            r.alpha,
            r.a,
            r.beta,
            r.theta,
            r.d
        );
    }
    Ok(())
}
