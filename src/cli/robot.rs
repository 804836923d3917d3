//! `armcal robot status|move`: read or move the configured robot (default: the
//! simulated cell, which lives only for the one command and starts at home).

use super::hint;
use armcal::config::{ArmcalConfig, ConfigError, OpenError, RobotKind, open_robot};
use armcal::hardware::robot::rotvec_from_pose;
use armcal::hardware::{Robot, RobotError};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum RobotCommand {
    /// Print mode, safety state, joints and flange pose.
    Status(StatusArgs),
    /// Move to joint positions and wait until the arm has settled.
    Move(MoveArgs),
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
    }
}

fn load(c: &ConfigArg) -> anyhow::Result<ArmcalConfig> {
    ArmcalConfig::load_or_default(c.config.as_deref())
        .and_then(|cfg| cfg.with_env_overrides(std::env::vars()))
        .map_err(|e| {
            let h = match e {
                ConfigError::Read { .. } => {
                    "pass an existing file with --config (or unset ARMCAL_CONFIG)"
                }
                _ => "fix the key named above; config/armcal.example.toml documents every key",
            };
            hint(e, h)
        })
}

fn open(cfg: &ArmcalConfig) -> anyhow::Result<Box<dyn Robot>> {
    open_robot(cfg).map_err(|e| {
        let h = match &e {
            OpenError::Robot { .. } => {
                "check robot.host and the ports, that the controller is on (or `armcal fake-ur` runs), and remote control mode"
            }
            OpenError::Config(_) => {
                "fix the key named above; config/armcal.example.toml documents every key"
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
            "remove the cause, unlock the protective stop on the teach pendant, then retry"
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
