//! `docs/formats.md` names every key armcal writes into `dataset.json`, `truth.json`
//! and `calibration.json` (its `report` included), so a key added to a writer without
//! a row in the document fails here. The files are the real writers' output: a small
//! simulated dataset with every optional part, and a solve of a simulated problem.

use std::collections::BTreeSet;

use armcal::calib::{Calibration, Method, SolveOptions, solve};
use armcal::dataset::{Dataset, ImageSize, Truth};
use armcal::kinematics::{NominalTable, RobotModel};
use armcal::sim::{ArmImperfections, SimDatasetOptions, WorldOptions, write_dataset};
use serde_json::Value;

/// Every identifier inside a backtick span of the document.
fn documented_names(doc: &str) -> BTreeSet<String> {
    doc.split('`')
        .skip(1)
        .step_by(2)
        .flat_map(|span| {
            span.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .filter(|w| !w.is_empty())
                .map(String::from)
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Object keys anywhere in `v`, except below the keys in `opaque` (maps keyed by data,
/// such as `std`'s parameter names).
fn keys(v: &Value, opaque: &[&str], out: &mut BTreeSet<String>) {
    match v {
        Value::Object(m) => {
            for (k, child) in m {
                out.insert(k.clone());
                if !opaque.contains(&k.as_str()) {
                    keys(child, opaque, out);
                }
            }
        }
        Value::Array(a) => a.iter().for_each(|c| keys(c, opaque, out)),
        _ => {}
    }
}

fn nominal() -> NominalTable {
    NominalTable {
        source: "test".into(),
        mdh: RobotModel::load("panda").expect("panda").nominal.rows,
    }
}

fn undocumented(what: &str, v: &Value, opaque: &[&str], doc: &BTreeSet<String>) -> Vec<String> {
    let mut found = BTreeSet::new();
    keys(v, opaque, &mut found);
    assert!(
        found.len() > 3,
        "{what}: too few keys to be a real file: {found:?}"
    );
    found
        .into_iter()
        .filter(|k| !doc.contains(k))
        .map(|k| format!("{what}: {k}"))
        .collect()
}

#[test]
fn every_key_armcal_writes_is_documented() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/formats.md"))
        .expect("docs/formats.md");
    let doc = documented_names(&text);
    let mut missing = Vec::new();

    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("ds");
    let opts = SimDatasetOptions {
        world: WorldOptions {
            placements: 1,
            image: ImageSize {
                width: 160,
                height: 120,
            },
            ..WorldOptions::default()
        },
        seed: 5,
        poses: 1,
        test_poses: 1,
        corner_noise_px: Some(0.1),
        depth: true,
        tracker_poses: 3,
        // A real arm's error sources: the payload, `arm_errors` and per-capture truths.
        arm: ArmImperfections::realistic(&RobotModel::load("panda").expect("panda")),
        ..SimDatasetOptions::default()
    };
    write_dataset(&out, &opts, &|_, _| {}).expect("simulated dataset");
    let (mut ds, _) = Dataset::load(&out).expect("reads back");
    // The parts the simulator does not write: a recorded nominal table and a capture
    // with the controller's flange pose.
    ds.nominal = Some(nominal());
    let mut flange = ds.captures[0].clone();
    flange.id = "flange".into();
    flange.joints = None;
    flange.flange_pose = Some([
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.5],
        [0.0, 0.0, 0.0, 1.0],
    ]);
    ds.captures.push(flange);
    let v = serde_json::to_value(&ds).expect("dataset JSON");
    missing.extend(undocumented("dataset.json", &v, &[], &doc));

    let truth = Truth::load(&out).expect("truth").expect("written");
    assert!(truth.tracker.is_some(), "the tracker truth is written");
    assert!(
        truth.arm_errors.is_some() && !truth.captures.is_empty() && ds.payload.is_some(),
        "the imperfect arm's truth is written"
    );
    let v = serde_json::to_value(&truth).expect("truth JSON");
    missing.extend(undocumented("truth.json", &v, &[], &doc));

    let (_, problem) = armcal::experiments::corner_problem(&WorldOptions::default(), 3, 5, 2, 0.2)
        .expect("problem");
    let sol = solve(
        problem,
        Method::Ba,
        &SolveOptions::default(),
        &mut |_, _| {},
    )
    .expect("solve");
    let mut cal = Calibration::from_solution(&sol);
    cal.nominal = Some(nominal());
    let v = serde_json::to_value(&cal).expect("calibration JSON");
    assert!(v["report"]["per_image"][0].is_object(), "a full report");
    missing.extend(undocumented("calibration.json", &v, &["std"], &doc));

    assert!(
        missing.is_empty(),
        "keys without a row in docs/formats.md:\n  {}",
        missing.join("\n  ")
    );
}

#[test]
fn the_formats_are_linked_and_no_text_points_outside_the_repository() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for file in ["README.md", "ARCHITECTURE.md"] {
        let text = std::fs::read_to_string(root.join(file)).expect("top-level document");
        assert!(
            text.contains("docs/formats.md"),
            "{file} links docs/formats.md"
        );
    }
    // Spelled in pieces so that this file does not match itself.
    let outside = [["DES", "IGN"].concat(), ["../", "shared"].concat()];
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            // Third-party code (the dashboard test's npm packages) is not ours.
            if p.is_dir() && !p.ends_with("node_modules") {
                walk(&p, out);
            } else if p.is_file() {
                out.push(p);
            }
        }
    }
    let mut files: Vec<std::path::PathBuf> = [
        "README.md",
        "ARCHITECTURE.md",
        "BENCHMARKS.md",
        "RELIABILITY.md",
    ]
    .iter()
    .map(|f| root.join(f))
    .collect();
    for dir in [
        "src", "tests", "docs", "config", "scripts", "benches", "examples",
    ] {
        walk(&root.join(dir), &mut files);
    }
    let mut hits = Vec::new();
    for f in files {
        // Binary files (images, fixtures) are not text a user reads.
        let Ok(text) = std::fs::read_to_string(&f) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            if outside.iter().any(|o| line.contains(o.as_str())) {
                hits.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(
        hits.is_empty(),
        "text pointing at documents outside the repository (describe it in docs/ instead):\n  {}",
        hits.join("\n  ")
    );
}
