//! `armcal robot status|move` and `armcal fake-ur` end to end through the binary.

use crate::common::cli::{KillOnDrop, armcal, text};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

#[test]
fn status_and_move_on_the_default_simulated_cell() {
    let out = armcal(&["robot", "status", "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["robot"], "panda");
    assert_eq!(v["kind"], "sim");
    assert_eq!(v["status"]["safety"], "Normal");
    assert_eq!(v["joints"]["positions"].as_array().unwrap().len(), 7);

    let out = armcal(&[
        "robot",
        "move",
        "--joints",
        "0.1,-0.785,0,-2.356,0,1.571,0.785",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).starts_with("moved panda to [0.1000, -0.7850"),
        "{}",
        text(&out.stdout)
    );
}

#[test]
fn bad_moves_and_configs_fail_with_one_line_and_a_hint() {
    let out = armcal(&[
        "robot",
        "move",
        "--joints",
        "9,-0.785,0,-2.356,0,1.571,0.785",
    ]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.starts_with("error: joint 0 target 9 rad is outside"),
        "{err}"
    );
    assert!(
        err.contains("hint: choose joints inside the limits"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 2, "{err}");

    let out = armcal(&["robot", "move", "--joints", "0,0"]);
    assert!(text(&out.stderr).contains("target has 2 joints but the robot has 7"));

    let dir = std::env::temp_dir().join(format!("armcal-cli-robot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[robot]\nspeed = 0.5\n").unwrap();
    let out = armcal(&["robot", "status", "--config", cfg.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("key robot.speed") && err.contains("unknown field"),
        "{err}"
    );
    assert!(err.contains("hint: fix the key named above"), "{err}");

    std::fs::write(&cfg, "[camera]\nkind = \"v4l2\"\npath = \"/dev/video4\"\n").unwrap();
    let out = armcal(&["robot", "status", "--config", cfg.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "robot status needs no camera: {}",
        text(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `armcal fake-ur` on free ports with `extra` arguments, ended by closing its stdin
/// (or on drop), and the ports it printed.
fn start_fake_ur(extra: &[&str]) -> (KillOnDrop, serde_json::Value) {
    let child = Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(["fake-ur", "--rtde-port", "0", "--script-port", "0"])
        .args(["--dashboard-port", "0", "--primary-port", "0", "--json"])
        .args(["--stdin", "--seconds", "60"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start fake-ur");
    let mut child = KillOnDrop(child);
    let mut line = String::new();
    BufReader::new(child.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let ports = serde_json::from_str(&line).expect("port line");
    (child, ports)
}

#[test]
fn fake_ur_serves_the_ur_driver() {
    let (mut child, ports) = start_fake_ur(&[]);
    let dir = std::env::temp_dir().join(format!("armcal-cli-fake-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("armcal.toml");
    std::fs::write(
        &cfg,
        format!(
            "[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nrtde_port = {}\nscript_port = {}\n\
             dashboard_port = {}\nspeed_fraction = 0.5\nacceleration_fraction = 1.0\n\
             [camera]\nkind = \"replay\"\npath = \"unused\"\n",
            ports["rtde_port"], ports["script_port"], ports["dashboard_port"]
        ),
    )
    .unwrap();
    let c = cfg.to_str().unwrap();
    let out = armcal(&["robot", "status", "--config", c, "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["robot"], "ur5e");
    assert_eq!(v["kind"], "ur");
    assert_eq!(v["status"]["remote_control"], true);
    let out = armcal(&[
        "robot",
        "move",
        "--config",
        c,
        "--joints",
        "0.1,-1.571,1.571,-1.571,-1.571,0",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    drop(child.0.stdin.take()); // EOF on stdin ends fake-ur
    let status = child.0.wait().unwrap();
    assert!(status.success());
    let out = armcal(&["robot", "status", "--config", c]);
    let err = text(&out.stderr);
    assert!(
        !out.status.success() && err.contains("hint: check robot.host"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Deltas of the shape UR's factory calibrations have (far common normals on 2-4).
const CALIBRATION_CONF: &str = "[mounting]\n\
delta_theta = [ 2.1e-05, -0.3201, 0.6672, -0.3470, 4.2e-05, -1.1e-05]\n\
delta_a = [ 0.000197, 0.0177, 0.00178, 4.27e-05, 0.000106, 0]\n\
delta_d = [ 0.000113, 27.61, -44.33, 16.72, -5.1e-05, 0.00023]\n\
delta_alpha = [ 0.000311, 0.00074, 0.00431, -0.000232, 0.000291, 0]\n\
joint_checksum = [ 1, 2, 3, 4, 5, 6]\n";

#[test]
fn robot_kinematics_prints_the_fake_controllers_deltas() {
    let dir = std::env::temp_dir().join(format!("armcal-cli-kin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let conf = dir.join("calibration.conf");
    std::fs::write(&conf, CALIBRATION_CONF).unwrap();
    let (mut child, ports) = start_fake_ur(&["--calibration-conf", conf.to_str().unwrap()]);
    let cfg = dir.join("armcal.toml");
    std::fs::write(
        &cfg,
        format!(
            "[robot]\nkind = \"ur\"\nhost = \"127.0.0.1\"\nprimary_port = {}\n",
            ports["primary_port"]
        ),
    )
    .unwrap();
    let c = cfg.to_str().unwrap();
    let out = armcal(&["robot", "kinematics", "--config", c, "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let got: Vec<f64> = serde_json::from_value(v["delta"]["d"].clone()).unwrap();
    let want = [0.000113, 27.61, -44.33, 16.72, -5.1e-05, 0.00023];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "{got:?}");
    }
    assert_eq!(v["calibration_status"], 2);
    let mdh = v["mdh"].as_array().unwrap();
    assert_eq!(mdh.len(), 7);
    for row in mdh {
        assert!(row["d"].as_f64().unwrap().abs() < 1.0, "{row}");
    }
    let model_file = dir.join("ur5e-factory.toml");
    let mf = model_file.to_str().unwrap();
    let out = armcal(&["robot", "kinematics", "--config", c, "--model-file", mf]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("standard DH (UR)"));
    assert!(text(&out.stdout).contains("wrote "));
    // The written model file reads back as the converted rows (beta values included).
    let written = armcal::kinematics::RobotModel::load(mf).unwrap();
    let rows: Vec<armcal::kinematics::MdhRow> = serde_json::from_value(v["mdh"].clone()).unwrap();
    assert_eq!(written.nominal.rows, rows);
    assert!(
        rows.iter().any(|r| r.beta != 0.0),
        "the factory table has tilts"
    );
    let stock = armcal::kinematics::RobotModel::load("ur5e").unwrap();
    assert_eq!(written.limits, stock.limits);
    drop(child.0.stdin.take());
    assert!(child.0.wait().unwrap().success());
    // The controller gone: one line and a hint.
    let out = armcal(&["robot", "kinematics", "--config", c]);
    let err = text(&out.stderr);
    assert!(
        !out.status.success() && err.contains("hint: check robot.host"),
        "{err}"
    );
    // The simulated cell has no controller to read.
    let out = armcal(&["robot", "kinematics"]);
    assert!(text(&out.stderr).contains("reads a UR controller"));
    let _ = std::fs::remove_dir_all(&dir);
}
