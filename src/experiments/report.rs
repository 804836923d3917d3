//! The report of `armcal experiments`: the paper's tables (and the sweeps, the solve
//! times, the validation move, the covariance honesty, the planner's curve) with the
//! paper's numbers beside ours, built once as a [`Document`] from the results and
//! written as `report.md` and `report.html` (self-contained: its figures are PNG data
//! URIs), with `results.json` and the figures as `plots/*.png` ([`super::figures`]).
//! It only reads [`ExperimentResults`]; [`super::run`] makes them.
//!
//! The cell is paper-like (Panda, D435-like camera, 7x5 board, 6 placements x 7
//! training poses, about 10 test poses per placement, 0.2 px corner noise), simulated
//! at the corner level ([`super::cell`]).
//!
//! About 600 lines of code; the rest of the file is its unit tests.

use super::cell::SIM_TOOL_IN_EE;
use super::document::{Block, Cell, Column, Document, Section, Table, html, markdown};
use super::figures::{FigureSection, ReportFigure, write_figures};
use super::fmt;
use super::paper::{self, PaperRow};
use super::plots::PlotError;
use super::reading::reading;
use super::results::{ExperimentResults, Sweep};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A row of one of the report's tables.
#[derive(Debug, Clone, Serialize)]
pub struct TableRow {
    /// What the row is.
    pub label: String,
    /// Name of the method configuration whose numbers it shows.
    pub method: String,
    /// The paper's numbers for the same case, where the paper has them.
    pub paper: Option<PaperRow>,
}

/// One of the paper's tables, reproduced.
#[derive(Debug, Clone, Serialize)]
pub struct TableSpec {
    /// Heading.
    pub title: String,
    /// Rows.
    pub rows: Vec<TableRow>,
    /// Whether to show solve times.
    pub show_time: bool,
}

/// The paper's four tables: which results stand beside which of the paper's rows.
pub fn tables() -> Vec<TableSpec> {
    let row = |label: &str, method: &str, paper: Option<PaperRow>| TableRow {
        label: label.into(),
        method: method.into(),
        paper,
    };
    let paper_row = |method: &str, p: PaperRow| row(p.case, method, Some(p));
    vec![
        TableSpec {
            title: "Table 1: hand-eye only vs whole calibration".into(),
            rows: vec![
                paper_row("hand-eye", paper::HAND_EYE),
                row(
                    "hand-eye + arm (paper's method, Full)",
                    "paper-full",
                    Some(paper::FULL),
                ),
                row("hand-eye + arm (armcal ba)", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 2: RGB-D vs RGB".into(),
            rows: vec![
                paper_row("rgbd", paper::RGBD),
                row(
                    "RGB (paper's method, Full)",
                    "paper-full",
                    Some(paper::FULL),
                ),
                row("RGB (armcal ba)", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 3: laser tracker + hand-eye vs the proposed method".into(),
            rows: vec![
                paper_row("tracker", paper::TRACKER),
                row(
                    "proposed (paper's method, Full)",
                    "paper-full",
                    Some(paper::FULL),
                ),
                row("armcal ba", "ba", None),
            ],
            show_time: false,
        },
        TableSpec {
            title: "Table 4: Small / Medium / Full presets and solve times".into(),
            rows: vec![
                paper_row("paper-small", paper::SMALL),
                paper_row("paper-medium", paper::MEDIUM),
                row(paper::FULL_CASE, "paper-full", Some(paper::FULL)),
                row(
                    "armcal ba (kinematics, hand-eye, intrinsics, 6 per placement)",
                    "ba",
                    None,
                ),
            ],
            show_time: true,
        },
    ]
}

/// What the report does not measure yet.
const NOT_YET: [&str; 1] = [
    "Validation move in images: the simulated move is measured against the true board; the rendered end-pose image of paper Fig. 7 is not drawn.",
];

/// Why the report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A report file could not be written.
    #[error("writing {path}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `results.json` could not be serialised.
    #[error("serialising results.json")]
    Json(#[from] serde_json::Error),
    /// A chart could not be drawn or written.
    #[error("plot")]
    Plot(#[from] PlotError),
}

const DASH: &str = "—";

/// The columns of one of the paper's tables: ours beside the paper's.
fn table_columns(spec: &TableSpec) -> Vec<Column> {
    let mut c = vec![Column::new("case"), Column::new("method")];
    for what in ["2D err px", "3D err mm", "2D RMSE", "3D RMSE"] {
        c.push(Column::new(format!("{what} (ours)")));
        c.push(Column::quoted(format!("{what} (paper)")));
    }
    c.push(Column::new("seed spread 2D px / 3D mm"));
    c.push(Column::new("true point-in-camera mm mean / max"));
    c.push(Column::new("same placement mm mean / max"));
    if spec.show_time {
        c.push(Column::new("time (ours)"));
        c.push(Column::quoted("time (paper)"));
    }
    c
}

/// The cells of one table row, in [`table_columns`] order.
fn row_cells(r: &ExperimentResults, spec: &TableSpec, row: &TableRow) -> Vec<Cell> {
    let a = r.method(&row.method).map(|m| &m.aggregate);
    let p = row.paper;
    let quoted = |f: &dyn Fn(&PaperRow) -> String| p.as_ref().map_or_else(|| DASH.into(), f);
    let mut cells = vec![
        Cell::text(row.label.clone()),
        Cell::code(row.method.clone()),
    ];
    match a.filter(|a| a.ok > 0) {
        Some(a) => {
            let texts = [
                fmt::pm(a.err2d_mean, a.err2d_std),
                quoted(&|p| fmt::pm(p.err2d_px.0, p.err2d_px.1)),
                fmt::pm(a.err3d_mean, a.err3d_std),
                quoted(&|p| fmt::pm(p.err3d_mm.0, p.err3d_mm.1)),
                format!("{:.2}", a.err2d_rmse),
                quoted(&|p| format!("{:.2}", p.rmse2d_px)),
                format!("{:.2}", a.err3d_rmse),
                quoted(&|p| format!("{:.2}", p.rmse3d_mm)),
                format!("{:.2} / {:.2}", a.err2d_seed_std, a.err3d_seed_std),
                format!("{:.2} / {:.2}", a.pic_mean, a.pic_max),
                format!("{:.2} / {:.2}", a.pic_same_mean, a.pic_same_max),
            ];
            cells.extend(texts.into_iter().map(Cell::text));
            if spec.show_time {
                cells.push(Cell::text(fmt::time(a.time_ms_mean)));
                cells.push(Cell::text(p.and_then(|p| p.time).unwrap_or(DASH)));
            }
            if a.failed > 0 {
                cells[0].text.push_str(&format!(
                    " ({} of {} seeds failed)",
                    a.failed,
                    a.failed + a.ok
                ));
            }
        }
        None => {
            let why = r
                .method(&row.method)
                .and_then(|m| m.runs.iter().find_map(|x| x.error.clone()))
                .unwrap_or_else(|| "not run".into());
            cells.push(Cell::text(format!("failed: {why}")));
            let n = table_columns(spec).len();
            while cells.len() < n {
                cells.push(Cell::text(DASH));
            }
        }
    }
    cells
}

fn paper_table(r: &ExperimentResults, spec: &TableSpec) -> Table {
    Table {
        columns: table_columns(spec),
        rows: spec
            .rows
            .iter()
            .map(|row| row_cells(r, spec, row))
            .collect(),
    }
}

fn sweep_table(sw: &Sweep) -> Table {
    let opt = |v: Option<f64>| v.map_or_else(|| DASH.into(), |v| format!("{v:.3}"));
    Table {
        columns: [
            sw.x_label.as_str(),
            "mean mm",
            "std over seeds mm",
            "max mm",
            "unidentifiable fixed",
            "seeds ok",
            "failures",
        ]
        .into_iter()
        .map(Column::new)
        .collect(),
        rows: sw
            .points
            .iter()
            .map(|p| {
                vec![
                    Cell::text(p.x.to_string()),
                    Cell::text(opt(p.mean_mm)),
                    Cell::text(opt(p.std_mm)),
                    Cell::text(if p.pic_max_mm.is_empty() {
                        DASH.into()
                    } else {
                        format!("{:.3}", p.pic_max_mm.iter().cloned().fold(0.0, f64::max))
                    }),
                    Cell::text(
                        p.unidentifiable
                            .iter()
                            .map(|u| u.to_string())
                            .collect::<Vec<_>>()
                            .join(", "),
                    ),
                    Cell::text(p.pic_mean_mm.len().to_string()),
                    Cell::text(if p.failures.is_empty() {
                        DASH.into()
                    } else {
                        p.failures.join("; ")
                    }),
                ]
            })
            .collect(),
    }
}

/// Training images, poses per placement, one column per timed method.
fn solve_time_table(r: &ExperimentResults) -> Table {
    let methods = r.timed_methods();
    let mut keys: Vec<(usize, usize)> = r
        .solve_times
        .iter()
        .map(|t| (t.images, t.poses_per_placement))
        .collect();
    keys.dedup();
    let mut columns = vec![
        Column::new("training images"),
        Column::new("poses per placement"),
    ];
    columns.extend(methods.iter().map(|m| Column::new(*m)));
    let rows = keys
        .iter()
        .map(|&(images, poses)| {
            let mut row = vec![
                Cell::text(images.to_string()),
                Cell::text(poses.to_string()),
            ];
            for m in &methods {
                let t = r.solve_times.iter().find(|t| {
                    t.method == *m && t.images == images && t.poses_per_placement == poses
                });
                row.push(Cell::text(match t {
                    Some(t) => match (t.time_ms, &t.error) {
                        (Some(ms), _) => fmt::time(ms),
                        (None, e) => format!("failed: {}", e.as_deref().unwrap_or("?")),
                    },
                    None => DASH.into(),
                }));
            }
            row
        })
        .collect();
    Table { columns, rows }
}

/// The validation move: hand-eye only, the paper's full method, ba, with what the
/// paper's Fig. 7 shows.
fn validation_table(r: &ExperimentResults) -> Table {
    Table {
        columns: vec![
            Column::new("method"),
            Column::new("from normal line mm mean / max (ours)"),
            Column::new("from target mm mean (ours)"),
            Column::new("moves made / not made"),
            Column::quoted("paper"),
        ],
        rows: [
            ("hand-eye", paper::FIG7_HAND_EYE),
            ("paper-full", paper::FIG7_FULL),
            ("ba", DASH),
        ]
        .iter()
        .filter_map(|(m, paper)| {
            let a = &r.method(m)?.aggregate;
            Some(vec![
                Cell::text(*m),
                Cell::text(format!(
                    "{:.3} / {:.3}",
                    a.validation_normal_mean, a.validation_normal_max
                )),
                Cell::text(format!("{:.3}", a.validation_target_mean)),
                Cell::text(format!("{} / {}", a.validation_moves, a.validation_failed)),
                Cell::text(*paper),
            ])
        })
        .collect(),
    }
}

fn honesty_table(r: &ExperimentResults) -> Table {
    Table {
        columns: ["seed", "observed RMS mm", "predicted RMS mm", "ratio"]
            .into_iter()
            .map(Column::new)
            .collect(),
        rows: r
            .honesty
            .per_seed
            .iter()
            .map(|(seed, o, p)| {
                vec![
                    Cell::text(seed.to_string()),
                    Cell::text(format!("{o:.3}")),
                    Cell::text(format!("{p:.3}")),
                    Cell::text(format!("{:.2}", o / p)),
                ]
            })
            .collect(),
    }
}

/// The figures of `section`, in order, as blocks.
fn figure_blocks(figures: &[ReportFigure], section: &FigureSection) -> Vec<Block> {
    figures
        .iter()
        .filter(|f| f.section == *section)
        .map(|f| Block::Figure(f.figure.clone()))
        .collect()
}

/// A word with its first letter in capitals (a robot's name in a sentence).
fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

/// The report as a document: every table, figure and paragraph, in order.
pub fn document(r: &ExperimentResults, figures: &[ReportFigure]) -> Document {
    let o = &r.options;
    let c = &r.cell;
    let w = &c.world;
    let mut sections: Vec<Section> = tables()
        .iter()
        .map(|spec| Section::new(&spec.title, vec![Block::Table(paper_table(r, spec))]))
        .collect();
    let captures = figure_blocks(figures, &FigureSection::Captures);
    if !captures.is_empty() {
        sections.push(Section::new("Figures of one session", captures));
    }
    let mut sweep_methods: Vec<&str> = Vec::new();
    for sw in &r.sweeps {
        if !sweep_methods.contains(&sw.method.as_str()) {
            sweep_methods.push(&sw.method);
        }
    }
    sections.push(Section {
        title: format!(
            "Sensitivity sweeps ({}, true point-in-camera error)",
            sweep_methods.join(", ")
        ),
        blocks: vec![Block::Note(
            "Mean ± std over seeds; a red cross marks a point where a seed failed (the error is in the table).".into(),
        )],
        subsections: r
            .sweeps
            .iter()
            .map(|sw| {
                let mut blocks = vec![Block::Table(sweep_table(sw))];
                blocks.extend(figure_blocks(figures, &FigureSection::Sweep(sw.name)));
                Section::new(sw.title, blocks)
            })
            .collect(),
        side_by_side: true,
    });
    if !r.solve_times.is_empty() {
        let mut blocks = vec![Block::Table(solve_time_table(r))];
        blocks.extend(figure_blocks(figures, &FigureSection::SolveTime));
        sections.push(Section::new(
            "Solve time against the number of images",
            blocks,
        ));
    }
    sections.push(Section::new(
        "Validation move (paper Fig. 7)",
        vec![
            Block::Paragraph(format!(
                "At every placement: locate the board from one view with the calibration, move the tool centre (Franka Hand TCP, {} mm along the flange axis) {} mm above the board origin along its normal with a collision-checked IK solution, then measure the true tool centre against the true board. The distance from the normal line is gauge-free; the distance from the target also holds the along-axis error of the flange's d, which a wrist camera cannot see.",
                fmt::setting(SIM_TOOL_IN_EE[2] * 1e3),
                fmt::setting(paper::STANDOFF_M * 1e3)
            )),
            Block::Table(validation_table(r)),
        ],
    ));
    let ratio = |v: Option<f64>| v.map_or_else(|| DASH.into(), |v| format!("{v:.2}"));
    sections.push(Section::new(
        format!(
            "Honesty of the covariance ({})",
            if r.honesty.method.is_empty() {
                DASH
            } else {
                r.honesty.method.as_str()
            }
        ),
        vec![
            Block::Table(honesty_table(r)),
            Block::Paragraph(format!(
                "Observed / predicted RMS over all seeds: {}; mean of per-seed ratios: {}.",
                ratio(r.honesty.ratio_of_rms),
                ratio(r.honesty.mean_ratio)
            )),
        ],
    ));
    if let Some(c) = &r.planner_curve {
        sections.push(Section::new(
            "Pose planner: observability-driven vs random selection",
            vec![
                Block::Paragraph(format!(
                    "One board placement, {} simulated worlds, candidates from one pool; true point-in-camera RMSE (mm) of ba on held-out poses.",
                    c.trials
                )),
                Block::Preformatted(crate::planner::experiment::format_curve(c)),
            ],
        ));
    }
    sections.push(Section::new(
        "Not yet",
        vec![Block::List(NOT_YET.iter().map(|s| s.to_string()).collect())],
    ));
    sections.push(Section::new("Reading", vec![Block::List(reading(r))]));
    Document {
        title: "armcal experiments: the paper's tables on a simulated cell".into(),
        intro: vec![
            Block::Paragraph(format!(
                "Cell: {}, D435-like camera ({}x{}), {}x{} board, {} placements x {} training poses, {} test poses per placement, {} px corner noise; laser tracker {} poses. Seeds {:?}{}. armcal {}, {} threads, {:.1} s in all.",
                capitalised(&w.robot),
                w.image.width,
                w.image.height,
                w.board.cols,
                w.board.rows,
                w.placements,
                c.poses,
                c.test_poses,
                c.noise_px,
                c.tracker_poses,
                r.seeds,
                if o.quick { " (--quick)" } else { "" },
                r.armcal_version,
                r.threads,
                r.elapsed_s
            )),
            Block::Paragraph(
                "Errors are the paper's metric on the test captures (every ordered pair at the same placement; mean ± std over corners, averaged over seeds). \"Seed spread\" is the standard deviation over seeds of the per-seed mean. The true point-in-camera error (the point 0.5 m in front of the camera at one test capture, expressed in the camera at another, calibrated vs true model) is what only simulation can give: mean over seeds of the mean, and the largest over all seeds.".into(),
            ),
        ],
        sections,
    }
}

fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), ReportError> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| ReportError::Io { path: p, source }
    };
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))
}

/// `results.json`: the contract keys (`table1`..`table4`, `validation`; see the
/// experiments issue) first, then everything measured under `details`, with the
/// report's table layout (`tables`), its open items (`not_yet`) and its reading.
pub fn results_json(r: &ExperimentResults) -> Result<serde_json::Value, ReportError> {
    use serde_json::{Value, json};
    let m = |name: &str| -> Value {
        let Some(a) = r.method(name).map(|m| &m.aggregate) else {
            return Value::Null;
        };
        json!({
            "err2d_px": {"mean": a.err2d_mean, "std": a.err2d_std, "rmse": a.err2d_rmse},
            "err3d_mm": {"mean": a.err3d_mean, "std": a.err3d_std, "rmse": a.err3d_rmse},
            "point_in_camera_mm": {"mean": a.pic_mean, "max": a.pic_max},
            "seconds": a.time_ms_mean / 1e3,
            "runs_ok": a.ok,
            "runs_failed": a.failed,
        })
    };
    let v = |name: &str| -> Value {
        let Some(a) = r.method(name).map(|m| &m.aggregate) else {
            return Value::Null;
        };
        json!({
            "from_normal_mm": {"mean": a.validation_normal_mean, "max": a.validation_normal_max},
            "from_target_mm": {"mean": a.validation_target_mean},
            "moves": a.validation_moves,
            "failed": a.validation_failed,
        })
    };
    let mut details = serde_json::to_value(r)?;
    if let Value::Object(d) = &mut details {
        d.insert("tables".into(), serde_json::to_value(tables())?);
        d.insert("not_yet".into(), json!(NOT_YET));
        d.insert("reading".into(), json!(reading(r)));
    }
    Ok(json!({
        "table1": {"hand_eye_only": m("hand-eye"), "whole": m("paper-full"), "ba": m("ba")},
        "table2": {"rgbd": m("rgbd"), "rgb": m("paper-full")},
        "table3": {"tracker": m("tracker"), "proposed": m("paper-full")},
        "table4": {
            "small": m("paper-small"),
            "medium": m("paper-medium"),
            "full": m("paper-full"),
            "ba": m("ba"),
        },
        "validation": {
            "standoff_mm": paper::STANDOFF_M * 1e3,
            "hand_eye_only": v("hand-eye"),
            "whole": v("paper-full"),
            "ba": v("ba"),
        },
        "details": details,
    }))
}

/// Writes `results.json`, the figures (`plots/*.png`), `report.md` and `report.html`
/// into `dir` (created if missing) and returns the figures. Each file is written under
/// a temporary name and renamed into place, so a reader never sees a half-written
/// file.
pub fn write_report(
    results: &ExperimentResults,
    dir: &Path,
) -> Result<Vec<ReportFigure>, ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let json = serde_json::to_vec_pretty(&results_json(results)?)?;
    write_atomic(dir, "results.json", &json)?;
    let figures = write_figures(results, dir)?;
    let doc = document(results, &figures);
    write_atomic(dir, "report.md", markdown::render(&doc).as_bytes())?;
    write_atomic(dir, "report.html", html::render(&doc).as_bytes())?;
    Ok(figures)
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::figures::FIGURE_METHODS;
    use crate::experiments::options::{
        ExperimentOptions, MAIN_METHODS, Methods, SweepOptions, TIMING_METHODS,
    };
    use crate::experiments::run::run_experiments;

    /// A tiny configuration end to end: every table heading and the paper's numbers in
    /// both report files, every text of the document in both, and ba far more accurate
    /// than hand-eye only (the kinematic error of the default cell is several mm at the
    /// camera; ba removes most of it).
    #[test]
    fn tiny_run_writes_complete_report() {
        let opts = ExperimentOptions {
            seeds: 1,
            first_seed: 3,
            placements: 6,
            poses: 4,
            test_poses: 3,
            tracker_poses: 30,
            sweep_seeds: 1,
            sweep_test_poses: 2,
            sweeps: SweepOptions {
                noise_px: vec![0.1, 1.0],
                kinematic_scale: vec![0.5, 2.0],
                placements: vec![2, 4],
                poses: vec![3, 5],
            },
            quick: true,
            planner_trials: 0,
            timing_poses: vec![2, 3],
            ..ExperimentOptions::default()
        };
        let r = run_experiments(&opts, &opts.main_cell(), &Methods::default(), &|_| {}).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let figures = write_report(&r, dir.path()).unwrap();
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("results.json")).unwrap())
                .unwrap();
        assert!(json["details"]["methods"].as_array().unwrap().len() == MAIN_METHODS.len());
        for (table, keys) in [
            ("table1", &["hand_eye_only", "whole", "ba"][..]),
            ("table2", &["rgbd", "rgb"][..]),
            ("table3", &["tracker", "proposed"][..]),
            ("table4", &["small", "medium", "full", "ba"][..]),
        ] {
            for k in keys {
                let m = &json[table][k];
                for f in ["err2d_px", "err3d_mm"] {
                    for g in ["mean", "std", "rmse"] {
                        assert!(m[f][g].is_f64(), "{table}.{k}.{f}.{g}");
                    }
                }
                assert!(m["point_in_camera_mm"]["max"].is_f64() && m["seconds"].is_f64());
            }
        }
        // The validation move: the full calibration on the normal line, hand-eye off it.
        let val = &json["validation"];
        let whole = val["whole"]["from_normal_mm"]["max"].as_f64().unwrap();
        let he = val["hand_eye_only"]["from_normal_mm"]["mean"]
            .as_f64()
            .unwrap();
        assert!(val["whole"]["moves"].as_u64().unwrap() >= 4, "{val}");
        assert!(whole < 0.5 && he > 2.0 * whole, "{val}");
        // One document, the same content in both files.
        let doc = document(&r, &figures);
        assert_eq!(md, markdown::render(&doc));
        assert_eq!(html, html::render(&doc));
        let texts = doc.texts();
        assert!(texts.len() > 200, "{} texts", texts.len());
        for t in texts {
            assert!(
                md.contains(t) || md.contains(&markdown::cell(t)),
                "report.md lacks {t:?}"
            );
            assert!(html.contains(&html::escape(t)), "report.html lacks {t:?}");
        }
        assert_eq!(
            json["details"]["tables"].as_array().map(|a| a.len()),
            Some(tables().len())
        );
        assert_eq!(
            json["details"]["reading"].as_array().map(|a| a.len()),
            Some(reading(&r).len())
        );
        for text in [&md, &html] {
            for spec in tables() {
                assert!(
                    text.contains(&html::escape(&spec.title)),
                    "missing {}",
                    spec.title
                );
            }
            for heading in [
                "Sweep: corner noise",
                "Honesty of the covariance",
                "Validation move (paper Fig. 7)",
                "Not yet",
                "Reading",
            ] {
                assert!(text.contains(heading), "missing {heading}");
            }
            for row in paper::ROWS {
                assert!(
                    text.contains(&fmt::pm(row.err2d_px.0, row.err2d_px.1)),
                    "{}",
                    row.case
                );
                assert!(
                    text.contains(&fmt::pm(row.err3d_mm.0, row.err3d_mm.1)),
                    "{}",
                    row.case
                );
                if let Some(t) = row.time {
                    assert!(text.contains(t), "{t}");
                }
            }
        }
        assert!(!html.contains("<script"));
        // Per-capture data of the first seed for every figure method.
        for m in FIGURE_METHODS {
            let d = r
                .figures
                .method(m)
                .unwrap_or_else(|| panic!("no figure data for {m}"));
            assert_eq!(d.images.len(), opts.placements * opts.test_poses, "{m}");
            assert_eq!(d.lifted.len(), d.images.len(), "{m}");
        }
        assert_eq!(
            r.solve_times.len(),
            opts.timing_poses.len() * TIMING_METHODS.len()
        );
        assert!(
            r.solve_times.iter().all(|t| t.time_ms.is_some()),
            "{:?}",
            r.solve_times
        );
        assert_eq!(
            json["details"]["solve_times"].as_array().map(|a| a.len()),
            Some(r.solve_times.len())
        );
        // Every PNG: present, decodable, of its chart's size, not blank; linked from the
        // markdown and embedded in the HTML.
        use crate::experiments::plots::{
            ERROR_BAR_CHART_SIZE, HISTOGRAM_CHART_SIZE, LINE_CHART_SIZE, SCATTER3D_CHART_SIZE,
        };
        let expected = [
            ("per_image_2d_error.png", ERROR_BAR_CHART_SIZE),
            ("error_histogram_2d.png", HISTOGRAM_CHART_SIZE),
            ("error_histogram_3d.png", HISTOGRAM_CHART_SIZE),
            ("fig5_corners_3d.png", SCATTER3D_CHART_SIZE),
            ("fig5_corners_3d_placement1.png", SCATTER3D_CHART_SIZE),
            ("solve_time.png", LINE_CHART_SIZE),
            ("sweep_noise.png", LINE_CHART_SIZE),
            ("sweep_kinematic_error.png", LINE_CHART_SIZE),
            ("sweep_placements.png", LINE_CHART_SIZE),
            ("sweep_poses.png", LINE_CHART_SIZE),
        ];
        assert_eq!(figures.len(), expected.len());
        let pngs_on_disk = std::fs::read_dir(dir.path().join("plots"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .map(|e| e.file_name().to_string_lossy().ends_with(".png"))
                    .unwrap_or(false)
            })
            .count();
        assert_eq!(pngs_on_disk, expected.len(), "stray or temporary files");
        for (name, size) in expected {
            let file = format!("plots/{name}");
            let f = &figures
                .iter()
                .find(|f| f.figure.file == file)
                .unwrap()
                .figure;
            assert!(f.png.is_ok(), "{file}: {:?}", f.png.as_ref().err());
            let img = image::open(dir.path().join(&file))
                .unwrap_or_else(|e| panic!("{file}: {e}"))
                .to_rgb8();
            assert_eq!(img.dimensions(), size, "{file}");
            assert_eq!(f.size, size, "{file}");
            let mut colours = std::collections::HashSet::new();
            let mut ink = 0usize;
            for p in img.pixels() {
                colours.insert(p.0);
                if p.0 != crate::experiments::plots::BACKGROUND {
                    ink += 1;
                }
            }
            let ink = ink as f64 / (size.0 * size.1) as f64;
            assert!(
                colours.len() > 30 && ink > 0.01,
                "{file}: {} colours, {ink:.4} of pixels drawn",
                colours.len()
            );
            assert!(
                md.contains(&format!("]({file})")),
                "report.md does not link {file}"
            );
        }
        assert_eq!(
            html.matches("src=\"data:image/png;base64,").count(),
            expected.len()
        );
        let ba = r.method("ba").unwrap().aggregate.clone();
        let he = r.method("hand-eye").unwrap().aggregate.clone();
        assert_eq!((ba.ok, he.ok), (1, 1));
        assert!(
            he.pic_mean > 5.0 * ba.pic_mean,
            "hand-eye {} mm vs ba {} mm",
            he.pic_mean,
            ba.pic_mean
        );
    }
}
