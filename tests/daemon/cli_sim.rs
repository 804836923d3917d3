//! `armcal sim dataset` end to end through the binary.

use crate::common::cli::armcal;
use std::path::Path;

fn small(out: &Path, seed: &str, ideal: bool) -> std::process::Output {
    let mut args = vec![
        "sim",
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        seed,
        "--placements",
        "2",
        "--poses",
        "2",
        "--test-poses",
        "1",
        "--noise-px",
        "0",
        "--depth",
        "--tracker-poses",
        "5",
        "--json",
    ];
    if ideal {
        args.push("--ideal");
    }
    armcal(&args)
}

#[test]
fn same_seed_same_bytes_and_truth_reproduces_corners() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    // An exact arm: the truth's kinematics of the reported joints is the true pose.
    assert!(small(&a, "3", true).status.success());
    assert!(small(&b, "3", true).status.success());
    for rel in [
        "dataset.json",
        "truth.json",
        "tracker.csv",
        "images/p0-000.png",
        "images/p1-002.png",
        "depth/p1-001.png",
    ] {
        assert_eq!(
            std::fs::read(a.join(rel)).unwrap(),
            std::fs::read(b.join(rel)).unwrap(),
            "{rel} differs"
        );
    }
    // The truth, pushed through the kinematic chain and the camera model, lands on the
    // simulated (noise-free) corners.
    let (ds, _) = armcal::dataset::Dataset::load(&a).unwrap();
    let truth = armcal::dataset::Truth::load(&a).unwrap().unwrap();
    let model = armcal::kinematics::RobotModel::load(&truth.robot).unwrap();
    let mut mdh = model.nominal.clone();
    mdh.rows = truth.mdh.clone();
    let he = armcal::geometry::pose_from_rows(&truth.hand_eye).unwrap();
    for c in &ds.captures {
        let q = c.joints.as_ref().unwrap();
        let t_base_cam = armcal::kinematics::fk(&mdh, q).unwrap() * he;
        let board = armcal::geometry::pose_from_rows(&truth.boards[c.placement]).unwrap();
        let t_cam_board = t_base_cam.inverse() * board;
        for (p, want) in ds
            .board
            .object_points()
            .iter()
            .zip(c.corners.as_ref().unwrap())
        {
            let px = truth.intrinsics.project(&(t_cam_board * p).coords).unwrap();
            assert!((px.x - want[0]).abs() < 1e-6 && (px.y - want[1]).abs() < 1e-6);
            assert!(px.x > 0.0 && px.x < 1919.0 && px.y > 0.0 && px.y < 1079.0);
        }
    }
    let tracker = std::fs::read_to_string(a.join("tracker.csv")).unwrap();
    assert_eq!(tracker.lines().count(), 6);
    assert!(tracker.starts_with("q1,q2,q3,q4,q5,q6,q7,x_mm,y_mm,z_mm"));
}

/// The default arm is a real one: same seed, same bytes still; the corners sit where the
/// true flange poses of truth.json put them, which the reported joints miss.
#[test]
fn a_real_arm_by_default_with_its_true_poses_in_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let o = small(&a, "3", false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["ideal"], false);
    let total = summary["flange_error_rms"]["total"]["translation_mm"]
        .as_f64()
        .unwrap();
    assert!(total > 0.01 && total < 2.0, "flange error {total} mm");
    assert!(small(&b, "3", false).status.success());
    for rel in ["dataset.json", "truth.json", "images/p1-002.png"] {
        assert_eq!(
            std::fs::read(a.join(rel)).unwrap(),
            std::fs::read(b.join(rel)).unwrap(),
            "{rel} differs"
        );
    }
    let (ds, _) = armcal::dataset::Dataset::load(&a).unwrap();
    assert!(ds.payload.is_some());
    let truth = armcal::dataset::Truth::load(&a).unwrap().unwrap();
    let he = armcal::geometry::pose_from_rows(&truth.hand_eye).unwrap();
    let model = armcal::kinematics::RobotModel::load(&truth.robot).unwrap();
    let mut mdh = model.nominal.clone();
    mdh.rows = truth.mdh.clone();
    for (c, t) in ds.captures.iter().zip(&truth.captures) {
        assert_eq!(c.id, t.id);
        let board = armcal::geometry::pose_from_rows(&truth.boards[c.placement]).unwrap();
        let project = |t_base_ee: armcal::geometry::Pose| -> f64 {
            let t_cam_board = (t_base_ee * he).inverse() * board;
            ds.board
                .object_points()
                .iter()
                .zip(c.corners.as_ref().unwrap())
                .map(|(p, want)| {
                    let px = truth.intrinsics.project(&(t_cam_board * p).coords).unwrap();
                    (px.x - want[0]).hypot(px.y - want[1])
                })
                .fold(0.0, f64::max)
        };
        let at_truth = project(armcal::geometry::pose_from_rows(&t.t_base_ee).unwrap());
        assert!(
            at_truth < 1e-6,
            "{}: {at_truth} px from the true pose",
            c.id
        );
        let at_joints = project(armcal::kinematics::fk(&mdh, c.joints.as_ref().unwrap()).unwrap());
        assert!(
            at_joints > 1e-3,
            "{}: the joints alone explain the corners",
            c.id
        );
    }
}

#[test]
fn bad_input_gets_one_line_errors_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--robot",
        "kuka",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.starts_with("error: unknown robot 'kuka'"), "{err}");
    assert!(err.contains("hint:"));
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "no staging directory left"
    );

    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--poses",
        "-3",
    ]);
    assert!(!o.status.success());

    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--placements",
        "0",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--placements must be at least 1"));

    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "precious").unwrap();
    let o = armcal(&["sim", "dataset", "--out", out.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("already exists and is not empty"));
    assert_eq!(
        std::fs::read_to_string(out.join("keep.txt")).unwrap(),
        "precious"
    );

    let bad_model = tmp.path().join("bad.toml");
    std::fs::write(&bad_model, "name = 'broken'\n[[joints]]\na = 'x'\n").unwrap();
    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        tmp.path().join("y").to_str().unwrap(),
        "--robot",
        bad_model.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("robot model") && err.lines().count() == 2,
        "{err}"
    );
}

#[test]
fn unwritable_output_is_reported() {
    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        "/proc/armcal-cannot-write/here",
        "--poses",
        "1",
        "--test-poses",
        "0",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).starts_with("error: "));
}

/// Rendered images, detected by armcal's own detector, land on the simulator's true
/// corners; and a dataset without pre-computed corners solves end to end from images.
#[test]
fn detector_finds_rendered_corners_and_images_solve_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let o = armcal(&[
        "sim",
        "dataset",
        "--out",
        d.to_str().unwrap(),
        "--seed",
        "5",
        "--placements",
        "3",
        "--poses",
        "4",
        "--test-poses",
        "2",
        "--noise-px",
        "0",
        "--json",
        // Clean renders: the detector's own accuracy (D435-like frames err by more).
        "--ideal",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (ds, _) = armcal::dataset::Dataset::load(&d).unwrap();
    let mut sq = 0.0;
    let mut n = 0usize;
    for c in &ds.captures {
        let out = armcal(&[
            "detect",
            d.join(&c.image).to_str().unwrap(),
            "--board",
            "7x5",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["found"], true, "{}", c.id);
        let got: Vec<[f64; 2]> = serde_json::from_value(v["corners"].clone()).unwrap();
        let truth = c.corners.as_ref().unwrap();
        // A 7x5 board is 180°-symmetric: compare in whichever order fits.
        let fwd: f64 = got
            .iter()
            .zip(truth)
            .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
            .sum();
        let rev: f64 = got
            .iter()
            .rev()
            .zip(truth)
            .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
            .sum();
        sq += fwd.min(rev);
        n += got.len();
    }
    let rms = (sq / n as f64).sqrt();
    assert!(rms < 0.1, "detector vs truth on renders: RMS {rms} px");

    // Drop the corners so the solver has to detect them in the images.
    let mut text: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("dataset.json")).unwrap()).unwrap();
    for c in text["captures"].as_array_mut().unwrap() {
        c.as_object_mut().unwrap().remove("corners");
    }
    std::fs::write(
        d.join("dataset.json"),
        serde_json::to_string(&text).unwrap(),
    )
    .unwrap();
    let cal = tmp.path().join("cal.json");
    let o = armcal(&[
        "solve",
        d.to_str().unwrap(),
        "--method",
        "ba",
        "--out",
        cal.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = armcal(&[
        "evaluate",
        d.to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let pic = v["truth"]["point_in_camera_mm"]["mean"].as_f64().unwrap();
    let test2d = v["test"]["err2d_px"]["mean"].as_f64().unwrap();
    assert!(pic < 3.0, "point-in-camera error {pic} mm");
    assert!(test2d < 1.0, "test 2D error {test2d} px");
}
