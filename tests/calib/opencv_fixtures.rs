//! armcal's camera model and closed-form hand-eye solvers against OpenCV's results on
//! the same inputs (fixtures in tests/data, see tests/data/README.md).

use armcal::camera_model::Intrinsics;
use armcal::geometry::{HandEyeMethod, HandEyeOptions, Pose, pose_from_rows, solve_hand_eye};
use nalgebra::Vector3;
use serde_json::Value;

fn load(rel: &str) -> Value {
    let path = format!("{}/tests/data/{rel}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn projection_matches_opencv_project_points() {
    let d = load("camera_model/opencv_projection.json");
    let k = &d["K"];
    let dist = &d["dist_k1_k2_p1_p2_k3"];
    let cam = Intrinsics {
        fx: f(&k[0][0]),
        fy: f(&k[1][1]),
        cx: f(&k[0][2]),
        cy: f(&k[1][2]),
        k1: f(&dist[0]),
        k2: f(&dist[1]),
        p1: f(&dist[2]),
        p2: f(&dist[3]),
        k3: f(&dist[4]),
    };
    let points = d["points_cam_m"].as_array().unwrap();
    let pixels = d["pixels"].as_array().unwrap();
    let truth = d["true_normalised"].as_array().unwrap();
    assert_eq!(points.len(), 50);
    let mut worst_px: f64 = 0.0;
    let mut worst_norm: f64 = 0.0;
    for ((p, px), tn) in points.iter().zip(pixels).zip(truth) {
        let p = Vector3::new(f(&p[0]), f(&p[1]), f(&p[2]));
        let got = cam.project(&p).unwrap();
        worst_px = worst_px.max((got.x - f(&px[0])).abs().max((got.y - f(&px[1])).abs()));
        let n = cam.undistort_point(f(&px[0]), f(&px[1])).unwrap();
        worst_norm = worst_norm.max((n.x - f(&tn[0])).abs().max((n.y - f(&tn[1])).abs()));
    }
    assert!(
        worst_px < 1e-6,
        "projection differs from OpenCV by {worst_px} px"
    );
    assert!(
        worst_norm < 1e-9,
        "undistortion differs from truth by {worst_norm}"
    );
}

fn pose(v: &Value) -> Pose {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = f(&v[i][j]);
        }
    }
    pose_from_rows(&m).unwrap()
}

#[test]
fn hand_eye_matches_opencv_calibrate_hand_eye() {
    let d = load("handeye_rct/pairs.json");
    let pairs = d["pairs"].as_array().unwrap();
    let ee: Vec<Pose> = pairs.iter().map(|p| pose(&p["T_base_ee"])).collect();
    let cam: Vec<Pose> = pairs.iter().map(|p| pose(&p["T_cam_board"])).collect();
    // Rotation tolerance per method: OpenCV 5.1's TSAI result differs by 0.012° from a
    // line-by-line transcription of OpenCV's own published Tsai source (which armcal
    // matches to 1e-10); Park and Daniilidis agree to 1e-10.
    for (method, key, max_deg) in [
        (HandEyeMethod::Tsai, "TSAI", 0.015),
        (HandEyeMethod::Park, "PARK", 0.01),
        (HandEyeMethod::Daniilidis, "DANIILIDIS", 0.01),
    ] {
        let want = pose(&d["opencv"][key]["T_ee_cam"]);
        let got = solve_hand_eye(&ee, &cam, method, &HandEyeOptions::default()).unwrap();
        let dt_mm = (got.translation.vector - want.translation.vector).norm() * 1e3;
        let dr_deg = (got.rotation * want.rotation.inverse())
            .angle()
            .to_degrees();
        eprintln!("{key}: {dt_mm:.2e} mm, {dr_deg:.2e} deg");
        assert!(dt_mm < 0.1, "{key}: translation differs by {dt_mm} mm");
        assert!(dr_deg < max_deg, "{key}: rotation differs by {dr_deg} deg");
    }
}
