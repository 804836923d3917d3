//! Shared CLI helpers: loading datasets into calibration problems.

use super::hint;
use armcal::calib::{Problem, Skipped};
use armcal::dataset::Dataset;
use std::path::{Path, PathBuf};

/// A dataset loaded as a calibration problem.
pub struct Loaded {
    pub dir: PathBuf,
    pub problem: Problem,
    pub skipped: Vec<Skipped>,
    /// The dataset's own nominal table, if it recorded one.
    pub nominal: Option<armcal::kinematics::NominalTable>,
}

/// Reads a dataset, its robot model and the corners of every capture.
pub fn load_problem(path: &Path, with_depth: bool) -> anyhow::Result<Loaded> {
    let (dataset, dir) = Dataset::load(path).map_err(|e| {
        hint(
            e,
            "pass a dataset directory containing dataset.json (its format: docs/formats.md)",
        )
    })?;
    let model = dataset.model().map_err(|e| {
        hint(
            e,
            "the dataset's \"robot\" must name a built-in model or a model file",
        )
    })?;
    let mut corners = Vec::with_capacity(dataset.captures.len());
    let mut missing = Vec::new();
    for c in &dataset.captures {
        match &c.corners {
            Some(k) => corners.push(Some(k.clone())),
            None => {
                let img = dir.join(&c.image);
                match super::detect::detect_file(&img, dataset.board.cols, dataset.board.rows) {
                    Ok(found) => corners.push(found),
                    Err(e) => {
                        missing.push(Skipped {
                            id: c.id.clone(),
                            reason: format!("image {}: {e}", c.image),
                        });
                        corners.push(None);
                    }
                }
            }
        }
    }
    let (mut problem, mut skipped) = Problem::from_dataset(&dataset, model, corners);
    if with_depth {
        for ob in &mut problem.observations {
            let Some(rel) = dataset
                .captures
                .iter()
                .find(|c| c.id == ob.id)
                .and_then(|c| c.depth.clone())
            else {
                continue;
            };
            let p = dir.join(&rel);
            match image::open(&p) {
                Ok(img) => ob.depth = Some(std::sync::Arc::new(img.into_luma16())),
                Err(e) => skipped.push(Skipped {
                    id: ob.id.clone(),
                    reason: format!("depth image {rel}: {e}"),
                }),
            }
        }
    }
    let tracker = dir.join("tracker.csv");
    if tracker.exists() {
        let text = std::fs::read_to_string(&tracker)?;
        problem.tracker =
            armcal::calib::parse_tracker_csv(&text, problem.model.joints()).map_err(|e| {
                hint(
                    anyhow::anyhow!(e),
                    "tracker.csv rows are q1..qn,x_mm,y_mm,z_mm (docs/formats.md)",
                )
            })?;
    }
    // Report unreadable images rather than "no board".
    for m in missing {
        if let Some(s) = skipped.iter_mut().find(|s| s.id == m.id) {
            s.reason = m.reason;
        }
    }
    Ok(Loaded {
        dir,
        problem,
        skipped,
        nominal: dataset.nominal,
    })
}

/// Blocks a fake controller's command until it should stop: standard input closes
/// (`stdin`, for a parent process to end it), `seconds` pass, or forever (Ctrl-C).
/// Flushes stdout first so a parent reading the ports line sees it.
pub fn run_until_told(stdin: bool, seconds: Option<f64>) {
    use std::io::Write;
    use std::time::{Duration, Instant};
    let _ = std::io::stdout().flush();
    if stdin {
        let reader = std::thread::spawn(|| {
            let mut sink = Vec::new();
            let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
        });
        let deadline = seconds.map(Duration::from_secs_f64);
        let t0 = Instant::now();
        while !reader.is_finished() && deadline.is_none_or(|d| t0.elapsed() < d) {
            std::thread::sleep(Duration::from_millis(50));
        }
    } else if let Some(s) = seconds {
        std::thread::sleep(Duration::from_secs_f64(s));
    } else {
        loop {
            std::thread::sleep(Duration::from_secs(3600));
        }
    }
}
