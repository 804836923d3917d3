//! Calibration exports, diff, rollback and the summaries' verdict and noise levels over
//! real HTTP on a random port, on the simulated cell (robot `panda`, camera 800x450)
//! with calibrations inserted through the store. Every export is read back with
//! armcal's readers and checked against armcal's own FK and projection.

use crate::common::{IMAGE, Server, options};
use armcal::calib::{
    CALIBRATION_FORMAT, Calibration, HeldOutFit, ModelCheck, NoiseReport, PoseOutlier,
    ResidualSummary, Verdict,
};
use armcal::camera_model::Intrinsics;
use armcal::export::{camera, parse_json, ur, urdf};
use armcal::geometry::{Pose, pose_from_rows, pose_to_rows, rot_zyx};
use armcal::kinematics::{ParamKind, RobotModel, fk};
use armcal::store::{CalibrationId, NewCalibration, Role};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

/// The nominal model of `robot` with every MDH parameter moved by up to `scale` (m or
/// rad; Hayati betas where the model has them) and a generic hand-eye.
fn calibration(robot: &str, seed: u64, scale: f64) -> (RobotModel, Calibration) {
    let model = RobotModel::load(robot).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut rows = model.nominal.rows.clone();
    for (row, kind) in model.nominal.parameters() {
        let v = rng.random_range(-scale..scale);
        *rows[row].get_mut(kind) += if kind == ParamKind::Beta { 3.0 * v } else { v };
    }
    let t_ee_cam = Isometry3::from_parts(
        Translation3::new(0.03, -0.05, 0.09 + rng.random_range(-1e-3..1e-3)),
        UnitQuaternion::from_rotation_matrix(&rot_zyx(0.1, -0.2, 1.6)),
    );
    let cal = Calibration {
        format: CALIBRATION_FORMAT.into(),
        robot: robot.into(),
        method: "ba".into(),
        mdh: rows,
        nominal: None,
        hand_eye: pose_to_rows(&t_ee_cam),
        intrinsics: Intrinsics {
            fx: 580.0 + rng.random_range(-2.0..2.0),
            fy: 579.0,
            cx: 401.5,
            cy: 224.0,
            k1: 0.08,
            k2: -0.15,
            p1: 0.001,
            p2: -0.0005,
            k3: 0.03,
        },
        boards: vec![],
        fixed: vec![],
        std: Default::default(),
        residuals: ResidualSummary {
            rms_px: 0.2,
            outliers: 0,
        },
        noise: None,
        model_check: None,
        compliance: Vec::new(),
        payload: None,
        armcal_version: "test".into(),
        report: Value::Null,
    };
    (model, cal)
}

async fn insert(srv: &Server, cal: &Calibration) -> CalibrationId {
    srv.service
        .store()
        .add_calibration(NewCalibration {
            robot: cal.robot.clone(),
            session: None,
            solve: None,
            calibration: cal.clone(),
        })
        .await
        .unwrap()
}

fn joints(model: &RobotModel, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            model
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower..l.upper))
                .collect()
        })
        .collect()
}

fn points(n: usize, seed: u64) -> Vec<Vector3<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let z = rng.random_range(0.2..2.0);
            Vector3::new(
                rng.random_range(-0.6..0.6) * z,
                rng.random_range(-0.35..0.35) * z,
                z,
            )
        })
        .collect()
}

fn pose_error(a: &Pose, b: &Pose) -> f64 {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_export_reads_back_to_armcals_fk_and_projection() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (panda, cal) = calibration("panda", 1, 1e-3);
    let id = insert(&srv, &cal).await;
    let (ur5e, ur_cal) = calibration("ur5e", 2, 1e-3);
    let ur_id = insert(&srv, &ur_cal).await;
    let mdh = cal.mdh_for(&panda.nominal).unwrap();
    let t_ee_cam = pose_from_rows(&cal.hand_eye).unwrap();

    // json: the stored calibration, bit for bit.
    let r = srv
        .get_reply(&format!("/calibrations/{id}/export?format=json"))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    assert_eq!(r.header("content-type"), "application/json");
    assert_eq!(
        r.header("content-disposition"),
        "attachment; filename=\"calibration-panda-v1.json\""
    );
    assert_eq!(parse_json(&r.text).unwrap(), cal);

    // ros and opencv: same projection; image size from the cell's camera.
    let mut worst_px: f64 = 0.0;
    for (format, file) in [
        ("ros", "camera_info-panda-v1.yaml"),
        ("opencv", "opencv-panda-v1.yml"),
    ] {
        let r = srv
            .get_reply(&format!("/calibrations/{id}/export?format={format}"))
            .await;
        assert_eq!(r.status, 200, "{}", r.text);
        let want = if format == "ros" {
            "application/yaml"
        } else {
            "text/plain; charset=utf-8"
        };
        assert_eq!(r.header("content-type"), want);
        assert!(r.header("content-disposition").contains(file));
        let back = if format == "ros" {
            camera::parse_ros_camera_info(&r.text).unwrap()
        } else {
            let b = camera::parse_opencv_yaml(&r.text).unwrap();
            assert_eq!(b.t_ee_cam, Some(cal.hand_eye));
            b
        };
        assert_eq!(back.image, IMAGE);
        let e = camera::max_projection_difference_px(
            &cal.intrinsics,
            &back.intrinsics,
            &points(300, 3),
        )
        .unwrap();
        worst_px = worst_px.max(e);
    }
    assert!(worst_px <= 1e-9, "{worst_px} px");
    let r = srv
        .get_reply(&format!(
            "/calibrations/{id}/export?format=ros&width=1920&height=1080"
        ))
        .await;
    let back = camera::parse_ros_camera_info(&r.text).unwrap();
    assert_eq!((back.image.width, back.image.height), (1920, 1080));

    // urdf: the parsed joint chain is armcal's FK, camera included.
    let r = srv
        .get_reply(&format!("/calibrations/{id}/export?format=urdf"))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    assert_eq!(r.header("content-type"), "application/xml");
    let joints_urdf = urdf::parse_urdf_joints(&r.text).unwrap();
    let mut worst_m: f64 = 0.0;
    for q in joints(&panda, 25, 4) {
        let want = fk(&mdh, &q).unwrap();
        let flange = urdf::chain_pose(&joints_urdf, "flange", &q).unwrap();
        let cam = urdf::chain_pose(&joints_urdf, "camera_optical_frame", &q).unwrap();
        worst_m = worst_m
            .max(pose_error(&want, &flange))
            .max(pose_error(&(want * t_ee_cam), &cam));
    }
    assert!(worst_m < 1e-9, "URDF {worst_m:e}");

    // ur: refused for the Panda, exact for the UR5e.
    let r = srv
        .get_reply(&format!("/calibrations/{id}/export?format=ur"))
        .await;
    let body = r.assert_error(400, "unsupported_format");
    assert!(
        body["message"]
            .as_str()
            .unwrap()
            .contains("Universal Robots"),
        "{body}"
    );
    let r = srv
        .get_reply(&format!("/calibrations/{ur_id}/export?format=ur"))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    assert!(r.header("content-type").starts_with("text/plain"));
    assert!(
        r.header("content-disposition")
            .contains("calibration-ur5e-v1.conf")
    );
    let file = ur::parse_ur_calibration_conf(&r.text).unwrap();
    let eff = file.effective(&ur::nominal_dh(&ur5e).unwrap()).unwrap();
    let ur_mdh = ur_cal.mdh_for(&ur5e.nominal).unwrap();
    let mut worst_ur: f64 = 0.0;
    for q in joints(&ur5e, 25, 5) {
        let got =
            file.t_armcalbase_urbase * ur::dh_fk(&eff, &q).unwrap() * file.t_urflange_armcalflange;
        worst_ur = worst_ur.max(pose_error(&fk(&ur_mdh, &q).unwrap(), &got));
    }
    assert!(worst_ur < 1e-9, "UR {worst_ur:e}");
    eprintln!("read-back over HTTP: camera {worst_px:e} px, URDF {worst_m:e} m, UR {worst_ur:e} m");

    // Errors.
    let r = srv
        .get_reply(&format!("/calibrations/{id}/export?format=pdf"))
        .await;
    let body = r.assert_error(400, "invalid_query");
    assert_eq!(
        body["detail"]["formats"],
        json!(["json", "ros", "opencv", "urdf", "ur"])
    );
    let r = srv.get_reply(&format!("/calibrations/{id}/export")).await;
    r.assert_error(400, "invalid_query");
    let r = srv
        .get_reply(&format!("/calibrations/{id}/export?format=ros&width=10"))
        .await;
    r.assert_error(400, "invalid_query");
    let r = srv.get_reply("/calibrations/999/export?format=json").await;
    r.assert_error(404, "not_found");
    let r = srv.get_reply("/calibrations/abc/export?format=json").await;
    r.assert_error(422, "invalid_path");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn diff_rollback_and_roles() {
    let dir = tempfile::tempdir().unwrap();
    let mut srv = Server::start(&dir.path().join("data"), true).await;
    let store = srv.service.store().clone();
    let (_, viewer) = store.add_token("viewer", Role::Viewer).await.unwrap();
    let (_, operator) = store.add_token("operator", Role::Operator).await.unwrap();
    let (_, v1) = calibration("panda", 1, 1e-3);
    let mut v2 = v1.clone();
    v2.mdh[1].theta += 1e-3; // 1 mrad on joint 2
    let a = insert(&srv, &v1).await;
    let b = insert(&srv, &v2).await;
    let (_, other) = calibration("ur5e", 3, 1e-3);
    let u = insert(&srv, &other).await;

    srv.token = Some(viewer.clone());
    let r = srv
        .get_reply(&format!("/calibrations/diff?a={a}&b={a}"))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    let d = r.json();
    assert_eq!(d["summary"]["prediction_drift"]["max_mm"], 0.0, "{d}");
    assert_eq!(d["summary"]["changed_parameters"], 0);
    assert_eq!(d["parameters"]["hand_eye"]["translation_norm_mm"], 0.0);

    let r = srv
        .get_reply(&format!(
            "/calibrations/diff?a={a}&b={b}&samples=300&seed=5"
        ))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    let d = r.json();
    let drift = &d["summary"]["prediction_drift"];
    assert_eq!(drift["samples"], 300);
    let mean = drift["mean_mm"].as_f64().unwrap();
    assert!(mean > 0.1 && drift["max_mm"].as_f64().unwrap() < 2.0, "{d}");
    assert_eq!(d["summary"]["changed_parameters"], 1, "{d}");
    let theta = d["parameters"]["kinematics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "joint2.theta")
        .unwrap();
    assert_eq!(theta["unit"], "deg");
    assert!((theta["delta"].as_f64().unwrap() - 1e-3_f64.to_degrees()).abs() < 1e-9);
    // The same seed gives the same drift.
    let again = srv
        .get_reply(&format!(
            "/calibrations/diff?a={a}&b={b}&samples=300&seed=5"
        ))
        .await
        .json();
    assert_eq!(again["summary"]["prediction_drift"], *drift);

    let r = srv
        .get_reply(&format!("/calibrations/diff?a={a}&b={u}"))
        .await;
    r.assert_error(422, "invalid_request");
    let r = srv
        .get_reply(&format!("/calibrations/diff?a={a}&b=999"))
        .await;
    r.assert_error(404, "not_found");
    let r = srv.get_reply(&format!("/calibrations/diff?a={a}")).await;
    r.assert_error(400, "invalid_query");
    let r = srv
        .get_reply(&format!("/calibrations/diff?a={a}&b={b}&samples=0"))
        .await;
    r.assert_error(400, "invalid_query");

    // Rollback: viewers may not, operators may; it walks back and stops at v1.
    let r = srv.post_reply("/calibrations/rollback", json!({})).await;
    r.assert_error(403, "forbidden");
    srv.token = Some(operator);
    let r = srv.post_reply("/calibrations/rollback", json!({})).await;
    r.assert_error(409, "conflict"); // nothing active yet
    store.activate_calibration(b).await.unwrap();
    let r = srv.post_reply("/calibrations/rollback", json!({})).await;
    assert_eq!(r.status, 200, "{}", r.text);
    let v = r.json();
    assert_eq!(
        (v["id"].as_i64(), v["version"].as_i64()),
        (Some(a.0), Some(1))
    );
    assert_eq!(v["active"], true);
    assert_eq!(
        store
            .active_calibration("panda")
            .await
            .unwrap()
            .map(|c| c.id),
        Some(a)
    );
    let r = srv
        .post_reply("/calibrations/rollback", json!({"robot": "panda"}))
        .await;
    r.assert_error(409, "conflict"); // v1 is the oldest
    let r = srv
        .post_reply("/calibrations/rollback", json!({"robobt": "x"}))
        .await;
    r.assert_error(422, "invalid_body");
    let audit = store.list_audit(100, None).await.unwrap();
    let entry = audit
        .iter()
        .find(|e| e.action == "calibration.rollback")
        .expect("rollback audited");
    assert_eq!(entry.actor, "operator");
    assert_eq!(
        audit
            .iter()
            .filter(|e| e.action == "calibration.rollback")
            .count(),
        1
    );

    // Viewers can export; nobody without a token can.
    srv.token = Some(viewer);
    let r = srv
        .get_reply(&format!("/calibrations/{a}/export?format=urdf"))
        .await;
    assert_eq!(r.status, 200, "{}", r.text);
    srv.token = None;
    let r = srv
        .get_reply(&format!("/calibrations/{a}/export?format=urdf"))
        .await;
    r.assert_error(401, "unauthorized");

    let doc = srv.get_reply("/openapi.json").await.json();
    for (path, method) in [
        ("/api/v1/calibrations/{id}/export", "get"),
        ("/api/v1/calibrations/diff", "get"),
        ("/api/v1/calibrations/rollback", "post"),
    ] {
        assert!(doc["paths"][path][method].is_object(), "{path}");
    }
    srv.stop().await;
}

/// The block-mapping subset of YAML the ROS export writes (`key: scalar`, `key:` with
/// indented `key: scalar` lines, flow lists of scalars, `#` comments) as JSON, so the
/// file can be checked against its documented schema.
fn ros_yaml_to_json(text: &str) -> Value {
    fn scalar(s: &str) -> Value {
        let s = s.trim();
        if let Some(items) = s.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
            return Value::Array(items.split(',').map(scalar).collect());
        }
        if let Ok(i) = s.parse::<i64>() {
            return json!(i);
        }
        match s.parse::<f64>() {
            Ok(f) => json!(f),
            Err(_) => json!(s),
        }
    }
    let mut root = serde_json::Map::new();
    let mut open: Option<String> = None;
    for line in text.lines() {
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            continue;
        }
        let (key, value) = line.split_once(':').expect("key: value");
        if line.starts_with(' ') {
            let parent = open.as_ref().expect("an indented line under a key");
            root[parent.as_str()][key.trim()] = scalar(value);
        } else if value.trim().is_empty() {
            root.insert(key.to_string(), json!({}));
            open = Some(key.to_string());
        } else {
            root.insert(key.to_string(), scalar(value));
            open = None;
        }
    }
    Value::Object(root)
}

/// Each export's content type is one its 200 answer documents, under a schema the file
/// meets: json is an object, ros (`application/yaml`) is the `RosCameraInfo` layout,
/// which a broken file fails; opencv is text (`%YAML:1.0` first, for cv::FileStorage,
/// which no YAML type fits), urdf XML, ur text.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn export_content_types_are_the_documented_ones() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (_, cal) = calibration("panda", 1, 1e-3);
    let id = insert(&srv, &cal).await;
    let (_, ur_cal) = calibration("ur5e", 2, 1e-3);
    let ur_id = insert(&srv, &ur_cal).await;
    let (_, doc) = srv.get("/openapi.json").await;
    let content =
        &doc["paths"]["/api/v1/calibrations/{id}/export"]["get"]["responses"]["200"]["content"];
    let validator = |schema: &Value| {
        let mut root = schema.clone();
        root["components"] = doc["components"].clone();
        jsonschema::validator_for(&root).expect("the schema compiles")
    };
    for (format, id, media) in [
        ("json", id, "application/json"),
        ("ros", id, "application/yaml"),
        ("opencv", id, "text/plain"),
        ("urdf", id, "application/xml"),
        ("ur", ur_id, "text/plain"),
    ] {
        let r = srv
            .get_reply(&format!("/calibrations/{id}/export?format={format}"))
            .await;
        assert_eq!(r.status, 200, "{format}: {}", r.text);
        let got = r.header("content-type");
        let essence = got.split(';').next().unwrap().trim();
        assert_eq!(essence, media, "{format}");
        let schema = &content[essence]["schema"];
        assert!(
            schema.is_object(),
            "{format}: {essence} not documented: {content}"
        );
        let body = match essence {
            "application/json" => serde_json::from_str(&r.text).unwrap(),
            "application/yaml" => ros_yaml_to_json(&r.text),
            _ => json!(r.text),
        };
        let v = validator(schema);
        let errors: Vec<String> = v.iter_errors(&body).map(|e| e.to_string()).collect();
        assert!(errors.is_empty(), "{format}: {errors:?}\n{body}");
        if format == "ros" {
            assert_eq!(
                schema["$ref"], "#/components/schemas/RosCameraInfo",
                "{schema}"
            );
            // The schema has teeth: a matrix of the wrong shape, a missing key.
            let mut bad = body.clone();
            bad["camera_matrix"]["data"] = json!([1.0, 2.0]);
            assert!(!v.is_valid(&bad), "a 1x2 camera matrix passes");
            let mut bad = body.clone();
            bad.as_object_mut().unwrap().remove("distortion_model");
            assert!(!v.is_valid(&bad), "no distortion_model passes");
        }
        if format == "opencv" {
            // OpenCV's reader needs its own header line, byte for byte.
            assert!(r.text.starts_with("%YAML:1.0\n---\n"), "{}", r.text);
        }
    }
    srv.stop().await;
}

/// The summary (list, detail, activation, the cell's active calibration) carries the
/// model check's verdict and the noise levels as fields of its own, equal to those of
/// the stored `calibration.json`, and null for a calibration stored before them (its
/// JSON has neither key) which still lists, shows and activates. The document types
/// both fields.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn summaries_carry_the_verdict_and_noise_levels() {
    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let (_, old) = calibration("panda", 5, 1e-3);
    let old_id = insert(&srv, &old).await;
    let (_, mut checked) = calibration("panda", 6, 1e-3);
    let noise = NoiseReport {
        pixel_px: 0.21,
        robot_mm: Some(0.34),
        robot_deg: Some(0.031),
        estimated: true,
    };
    checked.noise = Some(noise);
    checked.model_check = Some(ModelCheck {
        verdict: Verdict::Check,
        reasons: vec!["robot pose of 1 capture(s) stands out: p1-3 (2.10 mm, 0.150°)".into()],
        held_out: Some(HeldOutFit {
            captures: 4,
            dof: 432,
            ratio: 1.1,
            p_value: 0.2,
        }),
        pose_outliers: vec![PoseOutlier {
            capture: "p1-3".into(),
            mm: 2.1,
            deg: 0.15,
            statistic: 40.0,
            p_value: 3e-3,
            left_out: false,
        }],
    });
    let id = insert(&srv, &checked).await;
    let want_noise =
        json!({"pixel_px": 0.21, "robot_mm": 0.34, "robot_deg": 0.031, "estimated": true});

    let (s, list) = srv.get("/calibrations").await;
    assert_eq!(s, 200, "{list}");
    let by_id = |id: CalibrationId| {
        list.as_array()
            .unwrap()
            .iter()
            .find(|c| c["id"] == id.0)
            .unwrap_or_else(|| panic!("{id:?} is not listed: {list}"))
            .clone()
    };
    let (o, c) = (by_id(old_id), by_id(id));
    assert_eq!(c["verdict"], "check", "{c}");
    assert_eq!(c["noise"], want_noise, "{c}");
    // Null, not absent: a client tells "no check" from a missing field.
    assert!(o["verdict"].is_null() && o.get("verdict").is_some(), "{o}");
    assert!(o["noise"].is_null() && o.get("noise").is_some(), "{o}");
    assert_eq!(o["rms_px"], 0.2, "the old one keeps its other fields: {o}");

    let (s, d) = srv.get(&format!("/calibrations/{id}")).await;
    assert_eq!(s, 200, "{d}");
    assert_eq!(
        d["verdict"], d["calibration"]["model_check"]["verdict"],
        "{d}"
    );
    assert_eq!(d["noise"], d["calibration"]["noise"], "{d}");
    assert_eq!(d["noise"], want_noise, "{d}");
    let (s, d) = srv.get(&format!("/calibrations/{old_id}")).await;
    assert_eq!(s, 200, "{d}");
    assert!(d["verdict"].is_null() && d["noise"].is_null(), "{d}");
    assert!(d["calibration"].get("model_check").is_none(), "{d}");

    let (s, a) = srv
        .post(&format!("/calibrations/{old_id}/activate"), json!({}))
        .await;
    assert_eq!(s, 200, "{a}");
    assert!(a["verdict"].is_null(), "{a}");
    let (s, a) = srv
        .post(&format!("/calibrations/{id}/activate"), json!({}))
        .await;
    assert_eq!(s, 200, "{a}");
    assert_eq!(a["verdict"], "check", "{a}");
    let (_, cell) = srv.get("/cell").await;
    assert_eq!(cell["active_calibration"]["verdict"], "check", "{cell}");
    assert_eq!(cell["active_calibration"]["noise"], want_noise, "{cell}");

    let (_, doc) = srv.get("/openapi.json").await;
    let schemas = &doc["components"]["schemas"];
    assert_eq!(
        schemas["ModelVerdict"]["enum"],
        json!(["good", "check", "poor"]),
        "{}",
        schemas["ModelVerdict"]
    );
    // The schedules' `Verdict` stays theirs.
    assert_eq!(
        schemas["Verdict"]["enum"],
        json!(["ok", "drift", "failed", "skipped"])
    );
    let summary = &schemas["CalibrationSummary"]["properties"];
    for (field, target) in [("verdict", "ModelVerdict"), ("noise", "NoiseReport")] {
        let text = summary[field].to_string();
        assert!(
            text.contains(&format!("#/components/schemas/{target}")) && text.contains("null"),
            "{field} is a nullable {target}: {text}"
        );
        assert!(
            text.contains("stored before"),
            "{field} is documented, with what null means: {text}"
        );
    }
    let noise_schema = &schemas["NoiseReport"]["properties"];
    for field in ["pixel_px", "robot_mm", "robot_deg", "estimated"] {
        assert!(
            noise_schema[field]["description"].is_string(),
            "NoiseReport.{field}: {noise_schema}"
        );
    }
    srv.stop().await;
}

/// `[calibration] robot_sigma` reaches the daemon's solves: with fixed pose-error
/// levels the calibration records them (and a pose error per capture), and the solve's
/// log says how the poses were treated; the default treats them as exact.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_configured_robot_sigma_reaches_every_solve() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(&dir.path().join("data"));
    opts.config.calibration.robot_sigma = "0.3,0.03".into();
    let srv = Server::start_with(opts, false).await;
    let session = srv.run_session(3, 4, 0).await;
    let cal = srv.solve(session, "ba").await;
    let (s, rec) = srv.get(&format!("/calibrations/{cal}")).await;
    assert_eq!(s, 200, "{rec}");
    let noise = &rec["calibration"]["noise"];
    assert!(
        (noise["robot_mm"].as_f64().unwrap() - 0.3).abs() < 1e-9,
        "{noise}"
    );
    assert!(
        (noise["robot_deg"].as_f64().unwrap() - 0.03).abs() < 1e-9,
        "{noise}"
    );
    assert_eq!(noise["estimated"], false, "{noise}");
    // The summary's copies are the document's.
    assert_eq!(&rec["noise"], noise, "{rec}");
    let verdict = &rec["calibration"]["model_check"]["verdict"];
    assert!(verdict.is_string(), "{rec}");
    assert_eq!(&rec["verdict"], verdict, "{rec}");
    let (_, solve) = srv.get("/solves/1").await;
    assert!(
        solve["log"]
            .as_str()
            .unwrap()
            .contains("robot poses with errors of 0.300 mm"),
        "{solve}"
    );
    srv.stop().await;

    let dir = tempfile::tempdir().unwrap();
    let srv = Server::start(&dir.path().join("data"), false).await;
    let session = srv.run_session(3, 4, 0).await;
    let cal = srv.solve(session, "ba").await;
    let (_, rec) = srv.get(&format!("/calibrations/{cal}")).await;
    let noise = &rec["calibration"]["noise"];
    assert!(noise.is_null() || noise["robot_mm"].is_null(), "{noise}");
    let (_, solve) = srv.get("/solves/1").await;
    assert!(
        solve["log"].as_str().unwrap().contains("robot poses exact"),
        "{solve}"
    );
    srv.stop().await;
}
