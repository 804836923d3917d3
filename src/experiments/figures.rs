//! The report's figures: turns measured results into the plain series of
//! [`super::plots`] and writes one PNG per figure into `DIR/plots/`.
//!
//! Per-capture figures (per-image error bars, error histograms, the Fig. 5-style 3D
//! views) are of the first seed's session; the sweeps and the solve-time curve are
//! over their own runs.

use super::document::Figure;
use super::plots::{
    self, Curve, CurvePoint, ErrorBarChart, ErrorBarPanel, HistogramChart, HistogramPanel,
    ImageSpread, LineChart, PlotError, PointGroup, Scatter3dChart, Scatter3dPanel,
};
use super::results::{ExperimentResults, Sweep};
use crate::calib::{ImageErrors, PaperMetricDetail, Stats};
use std::path::Path;

/// The directory of the PNGs, relative to the report's directory.
pub const PLOTS_DIR: &str = "plots";

/// The methods of the per-image error bars, one panel each.
pub const FIGURE_METHODS: [&str; 3] = ["hand-eye", "paper-full", "ba"];

/// Where a figure goes in the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FigureSection {
    /// The section of per-capture figures after the tables.
    Captures,
    /// Beside the sweep of this name ([`Sweep::name`]).
    Sweep(&'static str),
    /// The solve-time section.
    SolveTime,
}

/// One figure of the report and where it goes. Its PNG is `Err` with the reason when
/// there was nothing to plot (e.g. every solve it shows failed).
#[derive(Debug, Clone)]
pub struct ReportFigure {
    /// Where it belongs.
    pub section: FigureSection,
    /// The figure; its file is relative to the report directory (`plots/NAME.png`).
    pub figure: Figure,
}

/// Draws `draw` into `DIR/plots/NAME`; a chart with nothing to plot becomes a figure
/// that says so, any other failure is an error.
fn figure(
    dir: &Path,
    name: &str,
    title: String,
    caption: String,
    section: FigureSection,
    size: (u32, u32),
    draw: impl FnOnce(&Path) -> Result<(), PlotError>,
) -> Result<ReportFigure, PlotError> {
    let path = dir.join(PLOTS_DIR).join(name);
    let png = match draw(&path) {
        Ok(()) => Ok(std::fs::read(&path).map_err(|source| PlotError::Write {
            path: path.clone(),
            source,
        })?),
        Err(e @ PlotError::NoData(_)) => Err(e.to_string()),
        Err(e) => return Err(e),
    };
    Ok(ReportFigure {
        section,
        figure: Figure {
            file: format!("{PLOTS_DIR}/{name}"),
            title,
            caption,
            size,
            png,
        },
    })
}

/// Mean ± one standard deviation of a capture's errors; NaN if it has none.
fn spread(group: usize, v: &[f64]) -> ImageSpread {
    if v.is_empty() {
        return ImageSpread {
            group,
            mean: f64::NAN,
            low: f64::NAN,
            high: f64::NAN,
        };
    }
    let s = Stats::of(v);
    ImageSpread {
        group,
        mean: s.mean,
        low: s.mean - s.std,
        high: s.mean + s.std,
    }
}

/// A method's test captures ordered by placement.
fn by_placement(d: &PaperMetricDetail) -> Vec<&ImageErrors> {
    let mut v: Vec<&ImageErrors> = d.images.iter().collect();
    v.sort_by_key(|i| (i.placement, i.observation));
    v
}

/// The base-frame corners of `d`'s test captures in mm, one group per placement (or,
/// with `only`, one group per capture of that placement).
fn corner_groups(d: Option<&PaperMetricDetail>, only: Option<usize>) -> Vec<PointGroup> {
    let Some(d) = d else { return Vec::new() };
    let mm = |p: &[f64; 3]| [p[0] * 1e3, p[1] * 1e3, p[2] * 1e3];
    match only {
        None => {
            let n = d.lifted.iter().map(|l| l.placement + 1).max().unwrap_or(0);
            (0..n)
                .map(|p| PointGroup {
                    label: format!("placement {}", p + 1),
                    points: d
                        .lifted
                        .iter()
                        .filter(|l| l.placement == p)
                        .flat_map(|l| l.points_m.iter().map(mm))
                        .collect(),
                })
                .filter(|g| !g.points.is_empty())
                .collect()
        }
        Some(p) => d
            .lifted
            .iter()
            .filter(|l| l.placement == p)
            .enumerate()
            .map(|(k, l)| PointGroup {
                label: format!("test image {}", k + 1),
                points: l.points_m.iter().map(mm).collect(),
            })
            .collect(),
    }
}

fn sweep_chart(sw: &Sweep) -> LineChart {
    LineChart {
        title: format!("{} ({})", sw.title, sw.method),
        x_label: sw.x_label.to_string(),
        y_label: "true point-in-camera error, mm (log)".into(),
        log_y: true,
        curves: vec![Curve {
            label: format!("{}: mean ± std over seeds", sw.method),
            points: sw
                .points
                .iter()
                .filter_map(|p| {
                    Some(CurvePoint::with_spread(
                        p.x,
                        p.mean_mm?,
                        p.std_mm.unwrap_or(0.0),
                    ))
                })
                .collect(),
        }],
        failed_x: sw
            .points
            .iter()
            .filter(|p| !p.failures.is_empty())
            .map(|p| p.x)
            .collect(),
    }
}

/// Writes every figure of `r` into `dir/plots/` (created if missing) and returns them
/// in report order.
pub fn write_figures(r: &ExperimentResults, dir: &Path) -> Result<Vec<ReportFigure>, PlotError> {
    let plots_dir = dir.join(PLOTS_DIR);
    std::fs::create_dir_all(&plots_dir).map_err(|source| PlotError::Write {
        path: plots_dir.clone(),
        source,
    })?;
    let seed = r
        .figures
        .seed
        .map_or_else(|| "—".to_string(), |s| s.to_string());
    let detail = |m: &str| r.figures.method(m);
    let mut out = Vec::new();

    // Per-image 2D error bars.
    let chart = ErrorBarChart {
        title: format!("Test 2D error per image (seed {seed})"),
        x_label: "test image, ordered by placement".into(),
        y_label: "2D error, px".into(),
        group_name: "placement".into(),
        panels: FIGURE_METHODS
            .iter()
            .map(|&m| ErrorBarPanel {
                label: format!("{m}: mean ± std over the image's corners in all its pairs"),
                images: detail(m)
                    .map(|d| {
                        by_placement(d)
                            .iter()
                            .map(|i| spread(i.placement, &i.err2d_px))
                            .collect()
                    })
                    .unwrap_or_default(),
            })
            .collect(),
    };
    out.push(figure(
        dir,
        "per_image_2d_error.png",
        "Test 2D error per image".into(),
        format!(
            "The paper's 2D error of each test image (seed {seed}): for image i, the distance between its detected corners and the corners of every other test image j at the same placement lifted to the base frame and projected into camera i; dot the mean, bar ± one standard deviation over those corners; colours are placements, dashed lines separate them. Each panel has its own scale."
        ),
        FigureSection::Captures,
        plots::ERROR_BAR_CHART_SIZE,
        |p| plots::error_bar_chart(p, &chart),
    )?);

    // Histograms of per-corner errors, hand-eye only vs ba.
    for (name, title, unit, pick) in [
        (
            "error_histogram_2d.png",
            "2D error",
            "px",
            (|i: &ImageErrors| &i.err2d_px) as fn(&ImageErrors) -> &Vec<f64>,
        ),
        (
            "error_histogram_3d.png",
            "3D error",
            "mm",
            (|i: &ImageErrors| &i.err3d_mm) as fn(&ImageErrors) -> &Vec<f64>,
        ),
    ] {
        let chart = HistogramChart {
            title: format!("Per-corner test {title} (seed {seed})"),
            x_label: format!("{title}, {unit}"),
            bins: 40,
            panels: ["hand-eye", "ba"]
                .iter()
                .map(|&m| HistogramPanel {
                    label: m.to_string(),
                    values: detail(m)
                        .map(|d| {
                            d.images
                                .iter()
                                .flat_map(|i| pick(i).iter().copied())
                                .collect()
                        })
                        .unwrap_or_default(),
                })
                .collect(),
        };
        out.push(figure(
            dir,
            name,
            format!("Per-corner test {title}"),
            format!(
                "Distribution of the paper's per-corner {title} ({unit}) over all ordered test pairs at the same placement (seed {seed}): hand-eye only on nominal kinematics against ba; each panel has its own range, the black line is the mean."
            ),
            FigureSection::Captures,
            plots::HISTOGRAM_CHART_SIZE,
            |p| plots::histogram_chart(p, &chart),
        )?);
    }

    // Fig. 5: base-frame corners of every test image, before and after.
    let axes = || {
        [
            "base x, mm".into(),
            "base y, mm".into(),
            "base z, mm".into(),
        ]
    };
    let chart = Scatter3dChart {
        title: format!("Test corners in the base frame, every placement (seed {seed})"),
        axis_labels: axes(),
        panels: vec![
            Scatter3dPanel {
                title: "before: hand-eye only, nominal kinematics".into(),
                groups: corner_groups(detail("hand-eye"), None),
            },
            Scatter3dPanel {
                title: "after: ba".into(),
                groups: corner_groups(detail("ba"), None),
            },
        ],
    };
    out.push(figure(
        dir,
        "fig5_corners_3d.png",
        "Test corners in the base frame (paper Fig. 5)".into(),
        format!(
            "As the paper's Fig. 5: the board corners of every test image (seed {seed}), each lifted to the robot base frame by PnP under the calibrated intrinsics and the calibrated camera pose at its joint angles, coloured by placement; before (hand-eye only on nominal kinematics) and after calibration (ba), on the same axes. At this scale the before-smear of a few mm is thin; the next figure zooms on one placement."
        ),
        FigureSection::Captures,
        plots::SCATTER3D_CHART_SIZE,
        |p| plots::scatter3d_chart(p, &chart),
    )?);
    let chart = Scatter3dChart {
        title: format!("Test corners in the base frame, placement 1 (seed {seed})"),
        axis_labels: axes(),
        panels: vec![
            Scatter3dPanel {
                title: "before: hand-eye only, nominal kinematics".into(),
                groups: corner_groups(detail("hand-eye"), Some(0)),
            },
            Scatter3dPanel {
                title: "after: ba".into(),
                groups: corner_groups(detail("ba"), Some(0)),
            },
        ],
    };
    out.push(figure(
        dir,
        "fig5_corners_3d_placement1.png",
        "Test corners of placement 1 in the base frame".into(),
        format!(
            "The same for placement 1 alone, one colour per test image (seed {seed}): before calibration the views disagree on where the board is (a smeared board); after, they collapse onto one board."
        ),
        FigureSection::Captures,
        plots::SCATTER3D_CHART_SIZE,
        |p| plots::scatter3d_chart(p, &chart),
    )?);

    // Solve time against the number of images.
    let chart = LineChart {
        title: "Solve time against the number of training images".into(),
        x_label: "training images".into(),
        y_label: "initialisation + solve, s (log)".into(),
        log_y: true,
        curves: r
            .timed_methods()
            .into_iter()
            .map(|m| Curve {
                label: m.to_string(),
                points: r
                    .solve_times
                    .iter()
                    .filter(|t| t.method == m)
                    .filter_map(|t| Some(CurvePoint::new(t.images as f64, t.time_ms? / 1e3)))
                    .collect(),
            })
            .collect(),
        failed_x: r
            .solve_times
            .iter()
            .filter(|t| t.time_ms.is_none())
            .map(|t| t.images as f64)
            .collect(),
    };
    out.push(figure(
        dir,
        "solve_time.png",
        "Solve time against the number of images".into(),
        format!(
            "Wall-clock of initialisation + solve, one solve at a time, on sessions of the main cell's {} placements with {} training poses per placement (seed {}); red crosses mark failed solves.",
            r.cell.world.placements,
            r.options
                .timing_poses
                .iter()
                .map(|p| p.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            r.options.first_seed
        ),
        FigureSection::SolveTime,
        plots::LINE_CHART_SIZE,
        |p| plots::line_chart(p, &chart),
    )?);

    // One chart per sensitivity sweep.
    for sw in &r.sweeps {
        let chart = sweep_chart(sw);
        out.push(figure(
            dir,
            &format!("sweep_{}.png", sw.name),
            sw.title.to_string(),
            format!("{}'s true point-in-camera error against the swept value: mean ± std over seeds, log scale; red crosses mark points where a seed failed.", sw.method),
            FigureSection::Sweep(sw.name),
            plots::LINE_CHART_SIZE,
            |p| plots::line_chart(p, &chart),
        )?);
    }
    Ok(out)
}
