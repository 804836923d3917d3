//! Golden regression of the solver: `ba` with exact robot poses on a fixed corner-level simulated
//! session (seed 1, the default Panda cell, 7 training + 3 test poses per placement,
//! 0.2 px noise) must reproduce the stored solution in `tests/data/golden/ba_seed1.json`:
//! every calibrated MDH value, the hand-eye transform, the intrinsics, the training RMS,
//! the unidentifiable parameters and the outlier count. A change of the solver's
//! numerics or of the simulator shows here first.
//!
//! After an intended change, regenerate with `ARMCAL_BLESS=1 cargo test --test
//! calib golden_ba` and say in the commit why the numbers moved. The file is produced by this
//! test from armcal's own simulator (no external data, same licence as the project).

use armcal::calib::{Method, RobotNoise, SolveOptions, solve};
use armcal::experiments::corner_problem;
use armcal::geometry::pose_to_rows;
use armcal::sim::WorldOptions;
use serde_json::{Value, json};

/// Agreement required, in the file's units (metres, radians, pixels): far above the
/// run-to-run noise of parallel sums (~1e-13), far below any real change.
const TOLERANCE: f64 = 1e-7;

fn solution() -> Value {
    let (_, problem) = corner_problem(&WorldOptions::default(), 1, 7, 3, 0.2).expect("cell");
    let sol = solve(
        problem,
        Method::Ba,
        // Exact robot poses: the classic objective, whose optimum is stored.
        &SolveOptions {
            robot_noise: RobotNoise::Exact,
            ..SolveOptions::default()
        },
        &mut |_, _| {},
    )
    .expect("ba");
    let mdh: Vec<Vec<f64>> = sol
        .state
        .mdh
        .rows
        .iter()
        .map(|r| vec![r.alpha, r.a, r.beta, r.theta, r.d])
        .collect();
    let mut unidentifiable: Vec<String> =
        sol.unidentifiable.iter().map(|u| u.name.clone()).collect();
    unidentifiable.sort();
    json!({
        "mdh_alpha_a_beta_theta_d": mdh,
        "t_ee_cam": pose_to_rows(&sol.state.t_ee_cam),
        "intrinsics": sol.state.intrinsics.to_array(),
        "train_rms_px": sol.rms_px.1,
        "outliers": sol.outliers.len(),
        "unidentifiable": unidentifiable,
    })
}

fn compare(path: &str, want: &Value, got: &Value, worst: &mut (f64, String)) {
    match (want, got) {
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (
                a.as_f64().unwrap_or(f64::NAN),
                b.as_f64().unwrap_or(f64::NAN),
            );
            let d = (a - b).abs();
            if d.is_nan() || d > worst.0 {
                *worst = (d, format!("{path}: stored {a}, now {b}"));
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(
                a.len(),
                b.len(),
                "{path}: length {} vs {}",
                a.len(),
                b.len()
            );
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                compare(&format!("{path}[{i}]"), x, y, worst);
            }
        }
        (Value::Object(a), Value::Object(b)) => {
            for (k, x) in a {
                let y = b.get(k).unwrap_or_else(|| panic!("{path}.{k} is gone"));
                compare(&format!("{path}.{k}"), x, y, worst);
            }
        }
        (a, b) => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn ba_reproduces_the_stored_solution() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/golden/ba_seed1.json"
    );
    let got = solution();
    if std::env::var_os("ARMCAL_BLESS").is_some() {
        let text = serde_json::to_string_pretty(&got).expect("json");
        std::fs::write(file, text + "\n").expect("write the golden file");
        eprintln!("wrote {file}");
        return;
    }
    let text = std::fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("{file}: {e}; create it with ARMCAL_BLESS=1"));
    let want: Value = serde_json::from_str(&text).expect("golden json");
    let mut worst = (0.0, String::new());
    compare("", &want, &got, &mut worst);
    assert!(
        worst.0 <= TOLERANCE,
        "largest difference {:e} at {} (tolerance {TOLERANCE:e})",
        worst.0,
        worst.1
    );
}
