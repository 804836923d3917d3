//! `robot.nominal` through the daemon: sessions record the nominal kinematics the
//! config selects (here a UR `calibration.conf` on a simulated UR5e, and a fake UR
//! controller's KinematicsInfo), solves start from them and report them, and exported
//! datasets carry them.

use crate::common::{Server, options};
use armcal::config::{ArmcalConfig, NominalSource, RobotKind};
use armcal::dataset::Dataset;
use armcal::hardware::ur::nominal::nominal_model;
use armcal::kinematics::{NominalTable, ParamKind, RobotModel};
use armcal::store::SessionId;
use serde_json::Value;

/// Small factory-like deltas on every entry (UR's `[mounting]` section: metres, radians).
const CONF: &str = "[mounting]\n\
    delta_theta = [ 2.1e-04, -3.2e-04, 4.4e-04, -1.5e-04, 4.2e-04, -1.1e-04]\n\
    delta_a = [ 1.9e-04, 7.7e-04, 5.8e-04, 0, 0, 0]\n\
    delta_d = [ 3.1e-04, 0, 0, 2.7e-04, -5.1e-04, 2.3e-04]\n\
    delta_alpha = [ 3.1e-04, 7.4e-04, 4.3e-04, -2.3e-04, 2.9e-04, 0]\n";

fn ur5e_with_conf(dir: &std::path::Path) -> ArmcalConfig {
    let conf = dir.join("calibration.conf");
    std::fs::write(&conf, CONF).expect("write calibration.conf");
    let mut cfg = ArmcalConfig::default();
    cfg.robot.model = Some("ur5e".into());
    cfg.robot.nominal = NominalSource::CalibrationConf;
    cfg.robot.calibration_conf = Some(conf);
    cfg.sim.placements = 3;
    cfg.sim.seed = 7;
    cfg
}

fn parameter(c: &Value, model: &RobotModel, name: &str) -> f64 {
    let (row, kind) = model
        .nominal
        .parameters()
        .into_iter()
        .find(|(r, k)| model.nominal.param_name(*r, *k) == name)
        .unwrap_or_else(|| panic!("no kinematic parameter {name}"));
    let key = match kind {
        ParamKind::Alpha => "alpha",
        ParamKind::A => "a",
        ParamKind::Beta => "beta",
        ParamKind::Theta => "theta",
        ParamKind::D => "d",
    };
    c["mdh"][row][key].as_f64().unwrap_or(0.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_calibration_conf_is_the_nominal_of_sessions_solves_and_exports() {
    let dir = tempfile::tempdir().expect("temp dir");
    let cfg = ur5e_with_conf(dir.path());
    let expected = nominal_model(&cfg.nominal_spec().expect("a valid config"))
        .expect("the conf's table")
        .nominal;
    let file = RobotModel::load("ur5e").expect("ur5e");
    assert_ne!(
        expected.rows, file.nominal.rows,
        "the conf changes the table"
    );

    let mut opts = options(&dir.path().join("data"));
    opts.config = cfg.clone();
    opts.world = Some(armcal::sim::WorldOptions {
        robot: "ur5e".into(),
        ..opts.world.clone().expect("test world")
    });
    let server = Server::start_with(opts, false).await;
    let id = server.run_session(3, 6, 0).await;
    let (s, session) = server.get(&format!("/sessions/{id}")).await;
    assert_eq!(s, 200, "{session}");
    let recorded: NominalTable =
        serde_json::from_value(session["nominal"].clone()).expect("session.nominal");
    assert!(
        recorded.source.starts_with("calibration.conf "),
        "{}",
        recorded.source
    );
    assert_eq!(recorded.mdh, expected.rows);

    // The solve starts from the recorded table: parameters it holds fixed keep the
    // table's values, not the model file's.
    let cal_id = server.solve(id, "ba").await;
    let (s, rec) = server.get(&format!("/calibrations/{cal_id}")).await;
    assert_eq!(s, 200, "{rec}");
    let cal = &rec["calibration"];
    let reported: NominalTable =
        serde_json::from_value(cal["nominal"].clone()).expect("calibration.nominal");
    assert_eq!(reported, recorded);
    let fixed: Vec<String> = cal["fixed"]
        .as_array()
        .expect("fixed list")
        .iter()
        .filter_map(|f| f["name"].as_str().map(str::to_string))
        .filter(|n| n.starts_with("joint") || n.starts_with("flange"))
        .collect();
    let with_table = file.clone().with_nominal(&recorded).expect("fits");
    let mut differs = 0;
    for name in &fixed {
        let value = parameter(cal, &file, name);
        let (row, kind) = with_table
            .nominal
            .parameters()
            .into_iter()
            .find(|(r, k)| with_table.nominal.param_name(*r, *k) == *name)
            .expect("parameter");
        let table = with_table.nominal.rows[row].get(kind);
        assert!(
            (value - table).abs() < 1e-12,
            "{name}: held at {value}, the table says {table}"
        );
        if (table - file.nominal.rows[row].get(kind)).abs() > 1e-6 {
            differs += 1;
        }
    }
    assert!(
        differs > 0,
        "some fixed parameter must differ between the table and the model file ({fixed:?})"
    );

    // An exported dataset carries the table, so an offline solve starts from it too.
    let out = dir.path().join("export");
    let store = server.service.store().clone();
    store
        .export_session(SessionId(id), &out)
        .await
        .expect("export");
    let (ds, _) = Dataset::load(&out).expect("exported dataset");
    assert_eq!(ds.nominal.as_ref(), Some(&recorded));
    assert_eq!(ds.model().expect("model").nominal, expected);
    let imported = store.import_dataset(&out).await.expect("import");
    let again = store.get_session(imported).await.expect("imported session");
    assert_eq!(again.nominal.as_ref(), Some(&recorded));
    server.stop().await;
}

/// A table that does not fit the model (a dataset edited by hand) is refused on
/// import with the reason, and nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unfitting_nominal_table_is_refused_on_import() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = Server::start(&dir.path().join("data"), false).await;
    let id = server.run_session(1, 2, 0).await;
    let store = server.service.store().clone();
    let out = dir.path().join("export");
    store
        .export_session(SessionId(id), &out)
        .await
        .expect("export");
    let path = out.join("dataset.json");
    let mut ds: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    let panda = RobotModel::load("panda").expect("panda");
    let mut rows = serde_json::to_value(&panda.nominal.rows).expect("rows");
    rows.as_array_mut().expect("rows").pop();
    ds["nominal"] = serde_json::json!({"source": "hand edit", "mdh": rows});
    std::fs::write(&path, serde_json::to_string(&ds).expect("json")).expect("write");
    let before = store.list_sessions().await.expect("sessions").len();
    let e = store.import_dataset(&out).await.unwrap_err().to_string();
    assert!(
        e.contains("nominal kinematics") && e.contains("the table has 7 rows, the model 8"),
        "{e}"
    );
    assert_eq!(store.list_sessions().await.expect("sessions").len(), before);
    server.stop().await;
}

/// `robot.nominal = "controller"`: the daemon reads the controller's table when it
/// starts and every session records it; without it the daemon says why it cannot start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_controller_table_is_read_at_start_and_recorded() {
    use armcal::export::ur::{kinematics_info_of, nominal_dh, parse_ur_calibration_conf};
    use armcal::hardware::ur::fake::{FakeUr, FakeUrConfig};
    use armcal::service::{Service, ServiceOptions, SessionRequest};

    let model = RobotModel::load("ur5e").expect("ur5e");
    let dh = parse_ur_calibration_conf(CONF)
        .expect("conf")
        .effective(&nominal_dh(&model).expect("dh"))
        .expect("effective");
    let identity = |_: &[f64]| {
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    };
    let home: [f64; 6] = model.home.as_slice().try_into().expect("six joints");
    let mut fc = FakeUrConfig::new(home, Box::new(identity));
    fc.kinematics_info = Some(kinematics_info_of(&dh, 2).expect("info"));
    let mut fake = FakeUr::start(fc).expect("fake UR");

    let dir = tempfile::tempdir().expect("temp dir");
    let replay = dir.path().join("replay");
    std::fs::create_dir(&replay).expect("replay dir");
    let png = image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]));
    png.save(replay.join("000.png")).expect("replay image");
    let mut cfg = ArmcalConfig::default();
    cfg.robot.kind = RobotKind::Ur;
    cfg.robot.model = Some("ur5e".into());
    cfg.robot.host = Some("127.0.0.1".into());
    cfg.robot.rtde_port = fake.rtde_port();
    cfg.robot.script_port = fake.script_port();
    cfg.robot.dashboard_port = fake.dashboard_port();
    cfg.robot.primary_port = fake.primary_port();
    cfg.robot.nominal = NominalSource::Controller;
    cfg.camera.kind = armcal::config::CameraKind::Replay;
    cfg.camera.path = Some(replay);
    let expected = nominal_model(&cfg.nominal_spec().expect("a valid config"))
        .expect("controller table")
        .nominal;

    let svc = Service::start_with(ServiceOptions::new(cfg.clone(), dir.path().join("data")))
        .await
        .expect("service on the fake UR");
    let s = svc
        .create_session(SessionRequest {
            name: None,
            placements: 1,
            poses_per_placement: 2,
            test_poses: 0,
            seed: 1,
            confirm_placements: true,
        })
        .await
        .expect("session");
    let n = s.nominal.clone().expect("the session records the table");
    assert!(
        n.source.contains("controller") && n.source.contains(&fake.primary_port().to_string()),
        "{}",
        n.source
    );
    assert_eq!(n.mdh, expected.rows);
    assert_eq!(s.model().expect("model").nominal, expected);
    svc.shutdown().await;

    // A controller that sends no KinematicsInfo: the daemon does not start, and says so.
    let mut silent = FakeUrConfig::new(home, Box::new(identity));
    silent.kinematics_info = None;
    let mut silent = FakeUr::start(silent).expect("fake UR");
    cfg.robot.rtde_port = silent.rtde_port();
    cfg.robot.script_port = silent.script_port();
    cfg.robot.dashboard_port = silent.dashboard_port();
    cfg.robot.primary_port = silent.primary_port();
    let e = match Service::start_with(ServiceOptions::new(cfg, dir.path().join("data2"))).await {
        Ok(_) => panic!("a daemon without the controller's table must not start"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("KinematicsInfo") || e.contains("kinematics"),
        "{e}"
    );
    fake.shutdown();
    silent.shutdown();
}
