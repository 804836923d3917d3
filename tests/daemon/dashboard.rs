//! The technicians' dashboard end to end in headless Chromium: starts the built
//! `armcal serve` on the simulated cell (auth on, a temp data directory, a port the OS
//! picks), then runs `tests/dashboard/flow.mjs` (Playwright, `playwright-core` driving
//! Debian's Chromium), which signs in as a viewer and as an admin, runs a small session,
//! solves (the cell estimates the arm's pose error: `robot_sigma = "estimate"`), checks
//! the charts and the 3D view drew pixels and the model check's verdict and noise
//! levels in words, reads the same section for two calibrations stored beforehand (one
//! solved with exact poses, one without the model check, as stored before it existed),
//! activates, and visits the validation and schedules pages; all along it checks the security headers, that the
//! Content-Security-Policy is enforced and never violated, and that no request answers
//! 404. Screenshots: `target/dashboard-artifacts/`. A second test type-checks the
//! dashboard's modules (`// @ts-check` and JSDoc types) with TypeScript
//! (`web/tsconfig.json`).
//!
//! Needs Chromium and Node.js with the script's packages; when they are missing the
//! test fails and says how to install them (`apt-get install chromium`,
//! `npm ci --prefix tests/dashboard`).

use crate::common::cli::Daemon;
use armcal::calib::{Calibration, Method, Problem, SolveOptions, solve};
use armcal::dataset::Dataset;
use armcal::store::{CalibrationId, NewCalibration, Role, Store};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Longest the browser flow may take before the test gives up.
const FLOW_TIMEOUT: Duration = Duration::from_secs(420);

fn chromium() -> PathBuf {
    std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"))
}

/// Fails with install instructions when a prerequisite is missing (never skips).
fn check_prerequisites(root: &Path) {
    let browser = chromium();
    assert!(
        browser.exists(),
        "Chromium is not installed at {}: install it with `apt-get install chromium` \
         (Debian; or set CHROMIUM to its path). The dashboard test needs it.",
        browser.display()
    );
    let node = Command::new("node").arg("--version").output();
    assert!(
        node.as_ref().is_ok_and(|o| o.status.success()),
        "Node.js is not installed (`node --version` failed: {:?}): install Node.js 20 or \
         newer with npm, then run `npm ci --prefix tests/dashboard`.",
        node.err()
    );
    assert!(
        root.join("tests/dashboard/node_modules/playwright-core")
            .is_dir(),
        "tests/dashboard/node_modules is missing: run `npm ci --prefix tests/dashboard` \
         (installs playwright-core; the browser is the system Chromium, no download)."
    );
}

/// `tsc --noEmit -p web/tsconfig.json` with the TypeScript of `tests/dashboard/`.
#[test]
fn dashboard_modules_type_check() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tsc = root.join("tests/dashboard/node_modules/typescript/bin/tsc");
    assert!(
        tsc.is_file(),
        "TypeScript is missing ({}): run `npm ci --prefix tests/dashboard`.",
        tsc.display()
    );
    let out = Command::new("node")
        .arg(&tsc)
        .args(["--noEmit", "--pretty", "false", "-p"])
        .arg(root.join("web/tsconfig.json"))
        .output()
        .expect("run node (Node.js 20 or newer is needed)");
    assert!(
        out.status.success(),
        "the dashboard's modules do not type-check:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What the store holds before the server opens it.
struct Prepared {
    admin: String,
    viewer: String,
    /// A `ba` calibration solved with exact robot poses.
    exact: CalibrationId,
    /// The same without noise levels and model check, as stored before they existed.
    old: CalibrationId,
}

/// `ba` with exact robot poses (the default options) on the stored simulated Panda
/// session of `tests/data/reference/panda_seed1` (corners given, so no images needed).
fn exact_pose_calibration(root: &Path) -> Calibration {
    let (ds, _) =
        Dataset::load(&root.join("tests/data/reference/panda_seed1")).expect("reference dataset");
    let model = ds.model().expect("robot model");
    let corners = ds.captures.iter().map(|c| c.corners.clone()).collect();
    let (problem, _) = Problem::from_dataset(&ds, model, corners);
    let sol = solve(
        problem,
        Method::Ba,
        &SolveOptions::default(),
        &mut |_, _| {},
    )
    .expect("ba");
    Calibration::from_solution(&sol)
}

/// Admin and viewer tokens and the two calibrations of [`Prepared`], in the store
/// before the server opens it.
fn prepare_store(root: &Path, data: &Path) -> Prepared {
    let exact = exact_pose_calibration(root);
    assert!(
        exact.model_check.is_some() && exact.noise.is_some_and(|n| n.robot_mm.is_none()),
        "an exact-pose ba solve has a model check and no robot noise: {:?}",
        exact.noise
    );
    let old = Calibration {
        noise: None,
        model_check: None,
        ..exact.clone()
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let store = Store::open(data).await.expect("open the store");
        let (_, admin) = store
            .add_token("technician", Role::Admin)
            .await
            .expect("admin token");
        let (_, viewer) = store
            .add_token("visitor", Role::Viewer)
            .await
            .expect("viewer token");
        let mut ids = Vec::new();
        for calibration in [exact, old] {
            let id = store
                .add_calibration(NewCalibration {
                    robot: calibration.robot.clone(),
                    session: None,
                    solve: None,
                    calibration,
                })
                .await
                .expect("store a calibration");
            ids.push(id);
        }
        store.close().await;
        Prepared {
            admin,
            viewer,
            exact: ids[0],
            old: ids[1],
        }
    })
}

/// Starts `armcal serve` on `127.0.0.1:0` (killed when the test ends, passing or not).
fn start_server(dir: &Path, data: &Path) -> Daemon {
    let config = dir.join("armcal.toml");
    // Instant moves and three fixed board positions keep a session to seconds; the
    // solves estimate the arm's pose error, so the model check has noise levels to show.
    std::fs::write(
        &config,
        "[sim]\ntime_scale = 0.0\nplacements = 3\n\n[calibration]\nrobot_sigma = \"estimate\"\n",
    )
    .expect("config");
    Daemon::start(&[
        "--config".as_ref(),
        config.as_os_str(),
        "--data".as_ref(),
        data.as_os_str(),
        "--listen".as_ref(),
        "127.0.0.1:0".as_ref(),
    ])
}

#[test]
fn dashboard_flow_in_headless_chromium() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    check_prerequisites(root);
    let started = Instant::now();
    let dir = tempfile::tempdir().expect("temp dir");
    let data = dir.path().join("data");
    let prepared = prepare_store(root, &data);
    let server = start_server(dir.path(), &data);
    let base = server.url.clone();
    // target/<profile>/armcal -> target/dashboard-artifacts
    let artifacts = Path::new(env!("CARGO_BIN_EXE_armcal"))
        .parent()
        .and_then(Path::parent)
        .map(|t| t.join("dashboard-artifacts"))
        .unwrap_or_else(|| root.join("target/dashboard-artifacts"));
    let _ = std::fs::remove_dir_all(&artifacts);

    let mut flow = Command::new("node")
        .arg(root.join("tests/dashboard/flow.mjs"))
        .env("BASE_URL", &base)
        .env("ARTIFACTS", &artifacts)
        .env("CHROMIUM", chromium())
        .env("ARMCAL_ADMIN_TOKEN", &prepared.admin)
        .env("ARMCAL_VIEWER_TOKEN", &prepared.viewer)
        .env("ARMCAL_EXACT_CALIBRATION", prepared.exact.0.to_string())
        .env("ARMCAL_OLD_CALIBRATION", prepared.old.0.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run node tests/dashboard/flow.mjs");
    // Read the script's output on threads so a full pipe cannot stall it.
    let out = flow.stdout.take().expect("stdout");
    let err = flow.stderr.take().expect("stderr");
    let out = std::thread::spawn(move || std::io::read_to_string(out).unwrap_or_default());
    let err = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let deadline = Instant::now() + FLOW_TIMEOUT;
    let status = loop {
        if let Some(s) = flow.try_wait().expect("wait for node") {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = flow.kill();
            let _ = flow.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let (out, err) = (
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    );
    println!("{out}");
    eprintln!("{err}");
    println!(
        "dashboard flow took {:.1} s; screenshots in {}",
        started.elapsed().as_secs_f64(),
        artifacts.display()
    );
    let status = status.unwrap_or_else(|| {
        panic!(
            "the dashboard flow did not finish within {} s",
            FLOW_TIMEOUT.as_secs()
        )
    });
    assert!(
        status.success(),
        "the dashboard flow failed ({status}); see its output above and the screenshots in {}",
        artifacts.display()
    );
}
