//! PNG charts of the experiments report, drawn with `plotters` into an RGB buffer and
//! encoded with `image`. This module knows nothing of the simulation: every function
//! takes plain labelled numbers and a path, and writes one PNG of a fixed size (the
//! `*_SIZE` constants, pixels).
//!
//! Text is rendered with DejaVu Sans embedded in the binary (`assets/fonts/`), so no
//! system font is needed (plotters 0.3.7's ab_glyph text places each glyph without its
//! side bearing: letter spacing is slightly uneven, words stay readable). Non-finite values (and, on a logarithmic axis, values that
//! are not positive) are skipped; a chart left with nothing to draw is
//! [`PlotError::NoData`], and a panel left empty says "no data". Nothing here panics on
//! its input.
//!
//! Why one long file: about 800 lines of code plus tests, because the four charts share the frame,
//! range, tick and font helpers, and splitting them apart would export those helpers
//! for no other user.

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::error::Error as StdError;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans 2.37 (Bitstream Vera / Arev licence, `assets/fonts/LICENSE-DejaVu.txt`).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Size of a [`line_chart`], pixels (width, height).
pub const LINE_CHART_SIZE: (u32, u32) = (900, 560);
/// Size of an [`error_bar_chart`], pixels.
pub const ERROR_BAR_CHART_SIZE: (u32, u32) = (1400, 1000);
/// Size of a [`histogram_chart`], pixels.
pub const HISTOGRAM_CHART_SIZE: (u32, u32) = (1200, 520);
/// Size of a [`scatter3d_chart`], pixels.
pub const SCATTER3D_CHART_SIZE: (u32, u32) = (1400, 760);

/// The background colour of every chart (white).
pub const BACKGROUND: [u8; 3] = [255, 255, 255];

/// Why a chart was not written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing finite to draw.
    #[error("{0}: nothing to plot (no finite values)")]
    NoData(String),
    /// The embedded font could not be registered.
    #[error("the embedded font could not be loaded")]
    Font,
    /// plotters failed while drawing.
    #[error("drawing {title}: {message}")]
    Draw {
        /// The chart's title.
        title: String,
        /// plotters' error.
        message: String,
    },
    /// The PNG could not be encoded.
    #[error("encoding {path}: {source}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: image::ImageError,
    },
    /// The PNG could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// A point of a curve, with an optional vertical interval (e.g. ± one standard
/// deviation), all in the chart's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Abscissa.
    pub x: f64,
    /// Ordinate.
    pub y: f64,
    /// Lower end of the interval.
    pub y_low: Option<f64>,
    /// Upper end of the interval.
    pub y_high: Option<f64>,
}

impl CurvePoint {
    /// A point with no interval.
    pub fn new(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            y_low: None,
            y_high: None,
        }
    }
    /// A point with the interval `y ± spread`.
    pub fn with_spread(x: f64, y: f64, spread: f64) -> Self {
        Self {
            x,
            y,
            y_low: Some(y - spread),
            y_high: Some(y + spread),
        }
    }
}

/// A labelled curve, drawn in the order of its points.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// Points.
    pub points: Vec<CurvePoint>,
}

/// Curves on shared axes.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    /// Title above the chart.
    pub title: String,
    /// Abscissa label (with its unit).
    pub x_label: String,
    /// Ordinate label (with its unit).
    pub y_label: String,
    /// Logarithmic ordinate.
    pub log_y: bool,
    /// The curves.
    pub curves: Vec<Curve>,
    /// Abscissae marked with a red cross at the bottom (e.g. where a run failed).
    pub failed_x: Vec<f64>,
}

/// One image's statistic: its mean and an interval around it, in the chart's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageSpread {
    /// The group (e.g. placement) it belongs to: its colour; images of one group should
    /// be adjacent.
    pub group: usize,
    /// Mean.
    pub mean: f64,
    /// Lower end of the bar.
    pub low: f64,
    /// Upper end of the bar.
    pub high: f64,
}

/// One panel of an [`ErrorBarChart`].
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorBarPanel {
    /// Panel caption.
    pub label: String,
    /// One bar per image, left to right.
    pub images: Vec<ImageSpread>,
}

/// Per-image error bars, one panel per method stacked vertically (each its own scale).
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorBarChart {
    /// Title above the panels.
    pub title: String,
    /// Abscissa label.
    pub x_label: String,
    /// Ordinate label (with its unit).
    pub y_label: String,
    /// What a group is, for the legend (`placement` gives `placement 1`, ...).
    pub group_name: String,
    /// The panels.
    pub panels: Vec<ErrorBarPanel>,
}

/// One panel of a [`HistogramChart`].
#[derive(Debug, Clone, PartialEq)]
pub struct HistogramPanel {
    /// Panel caption.
    pub label: String,
    /// The sample.
    pub values: Vec<f64>,
}

/// Histograms side by side, each with its own range.
#[derive(Debug, Clone, PartialEq)]
pub struct HistogramChart {
    /// Title above the panels.
    pub title: String,
    /// Abscissa label (with its unit).
    pub x_label: String,
    /// Number of bins per panel (at least 1 is used).
    pub bins: usize,
    /// The panels.
    pub panels: Vec<HistogramPanel>,
}

/// A labelled set of 3D points (one colour).
#[derive(Debug, Clone, PartialEq)]
pub struct PointGroup {
    /// Legend text.
    pub label: String,
    /// Points `[x, y, z]` in the chart's units; `z` is drawn upwards.
    pub points: Vec<[f64; 3]>,
}

/// One panel of a [`Scatter3dChart`].
#[derive(Debug, Clone, PartialEq)]
pub struct Scatter3dPanel {
    /// Panel caption.
    pub title: String,
    /// The point groups.
    pub groups: Vec<PointGroup>,
}

/// 3D scatter panels side by side on one cube of equal spans (so shapes are not
/// distorted and panels compare directly).
#[derive(Debug, Clone, PartialEq)]
pub struct Scatter3dChart {
    /// Title above the panels.
    pub title: String,
    /// Axis names (with their unit) of x, y and z.
    pub axis_labels: [String; 3],
    /// The panels.
    pub panels: Vec<Scatter3dPanel>,
}

/// Colours of series and groups (matplotlib's tab10), cycled.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn StdError>>;

fn register_font() -> Result<(), PlotError> {
    static OK: OnceLock<bool> = OnceLock::new();
    let ok = *OK.get_or_init(|| {
        ["sans-serif", "serif", "monospace"]
            .iter()
            .all(|f| plotters::style::register_font(f, FontStyle::Normal, FONT).is_ok())
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// Draws with `draw` on a white canvas of `size` and writes it to `path` as PNG (under a
/// temporary name, then renamed into place).
fn render(
    path: &Path,
    size: (u32, u32),
    title: &str,
    draw: impl FnOnce(&Area) -> DrawResult,
) -> Result<(), PlotError> {
    register_font()?;
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        title: title.to_string(),
        message: e.to_string(),
    };
    let (w, h) = size;
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&RGBColor(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2]))
            .map_err(|e| draw_err(&e))?;
        let body = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| draw_err(&e))?;
        draw(&body).map_err(|e| draw_err(&e))?;
        root.present().map_err(|e| draw_err(&e))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| PlotError::Draw {
        title: title.to_string(),
        message: "pixel buffer of the wrong size".into(),
    })?;
    let mut png = Vec::new();
    // Charts are flat colours: the best deflate level makes them a fraction of the size
    // (they are embedded in report.html as base64).
    let encoder = image::codecs::png::PngEncoder::new_with_quality(
        &mut png,
        image::codecs::png::CompressionType::Best,
        image::codecs::png::FilterType::Adaptive,
    );
    img.write_with_encoder(encoder)
        .map_err(|source| PlotError::Encode {
            path: path.to_path_buf(),
            source,
        })?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plot.png".into());
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let write_err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| PlotError::Write { path: p, source }
    };
    std::fs::write(&tmp, &png).map_err(write_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(write_err(path))
}

/// The smallest and largest of the finite values, if any.
fn finite_range(v: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    v.into_iter()
        .filter(|x| x.is_finite())
        .fold(None, |acc, x| match acc {
            None => Some((x, x)),
            Some((a, b)) => Some((a.min(x), b.max(x))),
        })
}

/// `[lo, hi]` widened by `pad` of its span on each side; a single value gets a unit
/// (or relative) span.
fn padded(lo: f64, hi: f64, pad: f64) -> Range<f64> {
    if hi > lo {
        let d = (hi - lo) * pad;
        lo - d..hi + d
    } else {
        let d = if lo.abs() > 0.0 { lo.abs() * 0.1 } else { 1.0 };
        lo - d..hi + d
    }
}

/// A linear range for non-negative quantities: from 0 (or below, if a value is) to a
/// little above the largest.
fn from_zero(lo: f64, hi: f64) -> Range<f64> {
    let lo = lo.min(0.0);
    let hi = if hi > lo { hi } else { lo + 1.0 };
    lo..hi + (hi - lo) * 0.08
}

/// Decades enclosing `[lo, hi]` (both positive).
fn log_range(lo: f64, hi: f64) -> Range<f64> {
    let a = lo.log10().floor();
    let b = hi.log10().ceil();
    let b = if b > a { b } else { a + 1.0 };
    10f64.powf(a)..10f64.powf(b)
}

/// A tick label with no more decimals than it needs (`15`, `0.25`, `1e-05` stays
/// readable as `0.00001`).
fn tick(v: &f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

fn no_data(area: &Area, label: &str) -> DrawResult {
    let (w, h) = area.dim_in_pixel();
    area.draw(&Text::new(
        format!("{label}: no data"),
        (w as i32 / 2 - 80, h as i32 / 2),
        ("sans-serif", 18).into_font().color(&BLACK),
    ))?;
    Ok(())
}

/// Writes curves on shared axes (e.g. a sensitivity sweep, or solve time against the
/// number of images) to `path` as a PNG of [`LINE_CHART_SIZE`].
pub fn line_chart(path: &Path, chart: &LineChart) -> Result<(), PlotError> {
    let ok_y = |y: f64| y.is_finite() && (!chart.log_y || y > 0.0);
    let curves: Vec<(usize, &Curve, Vec<CurvePoint>)> = chart
        .curves
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let pts = c
                .points
                .iter()
                .filter(|p| p.x.is_finite() && ok_y(p.y))
                .map(|p| CurvePoint {
                    y_low: p.y_low.filter(|v| v.is_finite()),
                    y_high: p.y_high.filter(|&v| ok_y(v)),
                    ..*p
                })
                .collect();
            (i, c, pts)
        })
        .collect();
    let all = || curves.iter().flat_map(|c| c.2.iter());
    let Some((x0, x1)) = finite_range(all().map(|p| p.x).chain(chart.failed_x.iter().copied()))
    else {
        return Err(PlotError::NoData(chart.title.clone()));
    };
    let ys = all().flat_map(|p| [Some(p.y), p.y_high, p.y_low.filter(|&v| ok_y(v))]);
    let Some((y0, y1)) = finite_range(ys.flatten()) else {
        return Err(PlotError::NoData(chart.title.clone()));
    };
    let xr = padded(x0, x1, 0.05);
    render(path, LINE_CHART_SIZE, &chart.title, |area| {
        if chart.log_y {
            let yr = log_range(y0, y1);
            let bottom = yr.start;
            draw_curves(area, chart, &curves, xr, yr.log_scale(), bottom)
        } else {
            let yr = from_zero(y0, y1);
            let bottom = yr.start;
            draw_curves(area, chart, &curves, xr, yr, bottom)
        }
    })
}

fn draw_curves<Y>(
    area: &Area,
    chart: &LineChart,
    curves: &[(usize, &Curve, Vec<CurvePoint>)],
    xr: Range<f64>,
    yr: Y,
    bottom: f64,
) -> DrawResult
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut c = ChartBuilder::on(area)
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(xr, yr)?;
    c.configure_mesh()
        .x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(BLACK.mix(0.06))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .draw()?;
    for (i, curve, pts) in curves {
        let col = color(*i);
        let line = c.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.x, p.y)),
            col.stroke_width(2),
        ))?;
        if !curve.label.is_empty() {
            line.label(curve.label.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
            });
        }
        c.draw_series(pts.iter().map(|p| Circle::new((p.x, p.y), 4, col.filled())))?;
        c.draw_series(pts.iter().filter_map(|p| {
            let (lo, hi) = (p.y_low?, p.y_high?);
            Some(ErrorBar::new_vertical(
                p.x,
                lo.max(bottom),
                p.y,
                hi,
                col.stroke_width(1),
                10,
            ))
        }))?;
    }
    let failed: Vec<f64> = chart
        .failed_x
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    if !failed.is_empty() {
        c.draw_series(
            failed
                .iter()
                .map(|&x| Cross::new((x, bottom), 7, RED.stroke_width(3))),
        )?
        .label("failed run")
        .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
    }
    if curves.iter().any(|c| !c.1.label.is_empty()) || !failed.is_empty() {
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 15))
            .draw()?;
    }
    Ok(())
}

/// Writes per-image error bars, one panel per entry of `chart.panels`, to `path` as a
/// PNG of [`ERROR_BAR_CHART_SIZE`]: a dot at each image's mean, a bar from its `low`
/// to its `high`, coloured by group, with a dashed line between groups.
pub fn error_bar_chart(path: &Path, chart: &ErrorBarChart) -> Result<(), PlotError> {
    let ok = |s: &&ImageSpread| s.mean.is_finite();
    let any = chart.panels.iter().any(|p| p.images.iter().any(|s| ok(&s)));
    if !any {
        return Err(PlotError::NoData(chart.title.clone()));
    }
    let groups: Vec<usize> = {
        let mut g: Vec<usize> = chart
            .panels
            .iter()
            .flat_map(|p| p.images.iter().map(|s| s.group))
            .collect();
        g.sort_unstable();
        g.dedup();
        g
    };
    render(path, ERROR_BAR_CHART_SIZE, &chart.title, |area| {
        // A strip on the right holds the groups' legend, clear of the data.
        let (w, _) = area.dim_in_pixel();
        let (area, strip) = area.split_horizontally(w.saturating_sub(150));
        for (gi, &g) in groups.iter().enumerate() {
            let y = 40 + 22 * gi as i32;
            strip.draw(&Circle::new((16, y), 5, color(gi).filled()))?;
            strip.draw(&Text::new(
                format!("{} {}", chart.group_name, g + 1),
                (28, y - 8),
                ("sans-serif", 14).into_font().color(&BLACK),
            ))?;
        }
        let panels = area.split_evenly((chart.panels.len().max(1), 1));
        for (k, (panel, sub)) in chart.panels.iter().zip(&panels).enumerate() {
            // Indices keep their place even where a value is skipped.
            let pts: Vec<(usize, &ImageSpread)> = panel
                .images
                .iter()
                .enumerate()
                .filter(|(_, s)| ok(s))
                .collect();
            let Some((_, y1)) = finite_range(pts.iter().flat_map(|(_, s)| [s.mean, s.high, s.low]))
            else {
                no_data(sub, &panel.label)?;
                continue;
            };
            let n = panel.images.len() as f64;
            let mut c = ChartBuilder::on(sub)
                .caption(panel.label.as_str(), ("sans-serif", 17))
                .margin(10)
                .x_label_area_size(if k + 1 == chart.panels.len() { 44 } else { 28 })
                .y_label_area_size(72)
                .build_cartesian_2d(-0.5..n - 0.5, from_zero(0.0, y1))?;
            let mut mesh = c.configure_mesh();
            mesh.y_desc(chart.y_label.as_str())
                .label_style(("sans-serif", 13))
                .axis_desc_style(("sans-serif", 15))
                .light_line_style(BLACK.mix(0.05))
                .y_label_formatter(&tick)
                .x_labels(panel.images.len().clamp(2, 30))
                .x_label_formatter(&|x| {
                    // 1-based image numbers at whole positions only.
                    if (x - x.round()).abs() < 1e-6 {
                        format!("{:.0}", x + 1.0)
                    } else {
                        String::new()
                    }
                });
            if k + 1 == chart.panels.len() {
                mesh.x_desc(chart.x_label.as_str());
            }
            mesh.draw()?;
            // Group boundaries.
            let y_top = from_zero(0.0, y1).end;
            for w in panel.images.windows(2).enumerate() {
                if w.1[0].group != w.1[1].group {
                    let x = w.0 as f64 + 0.5;
                    c.draw_series(DashedLineSeries::new(
                        [(x, 0.0), (x, y_top)],
                        6,
                        4,
                        BLACK.mix(0.35).stroke_width(1),
                    ))?;
                }
            }
            for (gi, &g) in groups.iter().enumerate() {
                let col = color(gi);
                let mine: Vec<&(usize, &ImageSpread)> =
                    pts.iter().filter(|(_, s)| s.group == g).collect();
                if mine.is_empty() {
                    continue;
                }
                c.draw_series(mine.iter().map(|(i, s)| {
                    let lo = if s.low.is_finite() {
                        s.low.max(0.0)
                    } else {
                        s.mean
                    };
                    let hi = if s.high.is_finite() { s.high } else { s.mean };
                    ErrorBar::new_vertical(*i as f64, lo, s.mean, hi, col.stroke_width(2), 6)
                }))?;
                c.draw_series(
                    mine.iter()
                        .map(|(i, s)| Circle::new((*i as f64, s.mean), 3, col.filled())),
                )?;
            }
        }
        Ok(())
    })
}

/// Writes histograms side by side, one per entry of `chart.panels`, each over the
/// range of its own finite values, to `path` as a PNG of [`HISTOGRAM_CHART_SIZE`]. A
/// panel's caption gives its sample size, mean and how many values were skipped.
pub fn histogram_chart(path: &Path, chart: &HistogramChart) -> Result<(), PlotError> {
    let finite: Vec<Vec<f64>> = chart
        .panels
        .iter()
        .map(|p| p.values.iter().copied().filter(|v| v.is_finite()).collect())
        .collect();
    if finite.iter().all(|v| v.is_empty()) {
        return Err(PlotError::NoData(chart.title.clone()));
    }
    let bins = chart.bins.max(1);
    render(path, HISTOGRAM_CHART_SIZE, &chart.title, |area| {
        let panels = area.split_evenly((1, chart.panels.len().max(1)));
        for (k, ((panel, values), sub)) in chart.panels.iter().zip(&finite).zip(&panels).enumerate()
        {
            let Some((lo, hi)) = finite_range(values.iter().copied()) else {
                no_data(sub, &panel.label)?;
                continue;
            };
            let xr = from_zero(lo, hi);
            let width = (xr.end - xr.start) / bins as f64;
            let mut counts = vec![0usize; bins];
            for &v in values {
                let b = ((v - xr.start) / width).floor();
                let b = if b.is_finite() && b > 0.0 {
                    b as usize
                } else {
                    0
                };
                counts[b.min(bins - 1)] += 1;
            }
            let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
            let skipped = panel.values.len() - values.len();
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let caption = format!(
                "{} (n = {}, mean {:.3}{})",
                panel.label,
                values.len(),
                mean,
                if skipped > 0 {
                    format!(", {skipped} non-finite skipped")
                } else {
                    String::new()
                }
            );
            let mut c = ChartBuilder::on(sub)
                .caption(caption, ("sans-serif", 16))
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(64)
                .build_cartesian_2d(xr.clone(), 0.0..top * 1.08)?;
            c.configure_mesh()
                .x_desc(chart.x_label.as_str())
                .y_desc("count")
                .label_style(("sans-serif", 13))
                .axis_desc_style(("sans-serif", 15))
                .light_line_style(BLACK.mix(0.05))
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .draw()?;
            let col = color(k);
            c.draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, n)| **n > 0)
                    .map(|(b, &n)| {
                        let x = xr.start + b as f64 * width;
                        Rectangle::new([(x, 0.0), (x + width, n as f64)], col.mix(0.75).filled())
                    }),
            )?;
            c.draw_series(std::iter::once(PathElement::new(
                vec![(mean, 0.0), (mean, top * 1.08)],
                BLACK.stroke_width(1),
            )))?
            .label("mean")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
            c.configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .label_font(("sans-serif", 13))
                .draw()?;
        }
        Ok(())
    })
}

/// Writes 3D scatter panels side by side on one shared cube (equal spans on the three
/// axes, `z` up) to `path` as a PNG of [`SCATTER3D_CHART_SIZE`], each group in its own
/// colour.
pub fn scatter3d_chart(path: &Path, chart: &Scatter3dChart) -> Result<(), PlotError> {
    let finite = |p: &&[f64; 3]| p.iter().all(|v| v.is_finite());
    let pts = || {
        chart
            .panels
            .iter()
            .flat_map(|p| p.groups.iter().flat_map(|g| g.points.iter()))
            .filter(finite)
    };
    let ranges: Vec<Option<(f64, f64)>> =
        (0..3).map(|a| finite_range(pts().map(|p| p[a]))).collect();
    let [Some(rx), Some(ry), Some(rz)] = [ranges[0], ranges[1], ranges[2]] else {
        return Err(PlotError::NoData(chart.title.clone()));
    };
    let half = [rx, ry, rz]
        .iter()
        .map(|r| (r.1 - r.0) / 2.0)
        .fold(0.0, f64::max)
        .max(1e-9)
        * 1.08;
    let axis = |r: (f64, f64)| {
        let mid = (r.0 + r.1) / 2.0;
        mid - half..mid + half
    };
    let (ax, ay, az) = (axis(rx), axis(ry), axis(rz));
    let groups: Vec<String> = {
        let mut seen: Vec<String> = Vec::new();
        for g in chart.panels.iter().flat_map(|p| &p.groups) {
            if !seen.contains(&g.label) {
                seen.push(g.label.clone());
            }
        }
        seen
    };
    render(path, SCATTER3D_CHART_SIZE, &chart.title, |area| {
        let panels = area.split_evenly((1, chart.panels.len().max(1)));
        for (panel, sub) in chart.panels.iter().zip(&panels) {
            // plotters' 3D y axis is the vertical one: data (x, y, z) -> chart (x, z, y).
            let mut c = ChartBuilder::on(sub)
                .caption(panel.title.as_str(), ("sans-serif", 17))
                .margin(16)
                .build_cartesian_3d(ax.clone(), az.clone(), ay.clone())?;
            c.with_projection(|mut p| {
                p.yaw = 0.65;
                p.pitch = 0.4;
                p.scale = 0.78;
                p.into_matrix()
            });
            c.configure_axes()
                .light_grid_style(BLACK.mix(0.08))
                .max_light_lines(4)
                .label_style(("sans-serif", 12))
                .x_formatter(&tick)
                .y_formatter(&tick)
                .z_formatter(&tick)
                .draw()?;
            let style = ("sans-serif", 14).into_font().color(&BLACK);
            c.draw_series([
                Text::new(
                    chart.axis_labels[0].clone(),
                    (ax.end, az.start, ay.start),
                    style.clone(),
                ),
                Text::new(
                    chart.axis_labels[1].clone(),
                    (ax.start, az.start, ay.end),
                    style.clone(),
                ),
                Text::new(
                    chart.axis_labels[2].clone(),
                    (ax.start, az.end, ay.start),
                    style.clone(),
                ),
            ])?;
            for g in &panel.groups {
                let gi = groups.iter().position(|l| *l == g.label).unwrap_or(0);
                let col = color(gi);
                c.draw_series(
                    g.points
                        .iter()
                        .filter(finite)
                        .map(|p| Circle::new((p[0], p[2], p[1]), 2, col.filled())),
                )?
                .label(g.label.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, col.filled()));
            }
            if panel
                .groups
                .iter()
                .all(|g| !g.points.iter().any(|p| finite(&p)))
            {
                no_data(sub, &panel.title)?;
                continue;
            }
            c.configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .label_font(("sans-serif", 13))
                .draw()?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes a PNG; returns its size, number of distinct colours and the share of
    /// pixels that are not the background.
    fn inspect(path: &Path) -> ((u32, u32), usize, f64) {
        let img = image::open(path).unwrap().to_rgb8();
        let mut colours = std::collections::HashSet::new();
        let mut ink = 0usize;
        for p in img.pixels() {
            colours.insert(p.0);
            if p.0 != BACKGROUND {
                ink += 1;
            }
        }
        let n = (img.width() * img.height()) as f64;
        (img.dimensions(), colours.len(), ink as f64 / n)
    }

    fn line(curves: Vec<Curve>, log_y: bool) -> LineChart {
        LineChart {
            title: "test curve".into(),
            x_label: "x (units)".into(),
            y_label: "y (mm)".into(),
            log_y,
            curves,
            failed_x: vec![],
        }
    }

    #[test]
    fn line_chart_draws_curves_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("line.png");
        let chart = LineChart {
            failed_x: vec![4.0],
            ..line(
                vec![
                    Curve {
                        label: "ba".into(),
                        points: (1..5)
                            .map(|i| CurvePoint::with_spread(i as f64, 0.1 * i as f64, 0.02))
                            .collect(),
                    },
                    Curve {
                        label: "paper-full".into(),
                        points: vec![CurvePoint::new(1.0, 2.0), CurvePoint::new(3.0, 40.0)],
                    },
                ],
                true,
            )
        };
        line_chart(&path, &chart).unwrap();
        let (size, colours, ink) = inspect(&path);
        assert_eq!(size, LINE_CHART_SIZE);
        // Antialiased text and two series colours give many distinct colours.
        assert!(colours > 20, "{colours} colours");
        assert!(ink > 0.01 && ink < 0.6, "ink {ink}");
    }

    #[test]
    fn empty_and_nan_inputs_are_errors_or_skipped_never_panics() {
        let dir = tempfile::tempdir().unwrap();
        let p = |n: &str| dir.path().join(n);
        // Empty: a clear error, no file.
        let e = line_chart(&p("a.png"), &line(vec![], false)).unwrap_err();
        assert!(matches!(e, PlotError::NoData(_)), "{e}");
        assert!(!p("a.png").exists());
        let nan = Curve {
            label: "nan".into(),
            points: vec![
                CurvePoint::new(f64::NAN, 1.0),
                CurvePoint::new(1.0, f64::NAN),
                CurvePoint::new(2.0, f64::INFINITY),
            ],
        };
        assert!(matches!(
            line_chart(&p("b.png"), &line(vec![nan.clone()], false)),
            Err(PlotError::NoData(_))
        ));
        // Non-positive values on a log axis are skipped; the rest is drawn.
        let mixed = Curve {
            label: "mixed".into(),
            points: vec![
                CurvePoint::new(1.0, 0.0),
                CurvePoint::new(2.0, -1.0),
                CurvePoint {
                    y_low: Some(f64::NAN),
                    ..CurvePoint::with_spread(3.0, 0.5, 1.0)
                },
                CurvePoint::new(4.0, 0.7),
            ],
        };
        line_chart(&p("c.png"), &line(vec![nan, mixed], true)).unwrap();
        assert_eq!(inspect(&p("c.png")).0, LINE_CHART_SIZE);
        // A single point.
        line_chart(
            &p("d.png"),
            &line(
                vec![Curve {
                    label: String::new(),
                    points: vec![CurvePoint::new(5.0, 5.0)],
                }],
                false,
            ),
        )
        .unwrap();

        let bars = |images: Vec<ImageSpread>| ErrorBarChart {
            title: "bars".into(),
            x_label: "image".into(),
            y_label: "px".into(),
            group_name: "placement".into(),
            panels: vec![
                ErrorBarPanel {
                    label: "empty".into(),
                    images: vec![],
                },
                ErrorBarPanel {
                    label: "data".into(),
                    images,
                },
            ],
        };
        assert!(matches!(
            error_bar_chart(&p("e.png"), &bars(vec![])),
            Err(PlotError::NoData(_))
        ));
        let s = |group, mean, low, high| ImageSpread {
            group,
            mean,
            low,
            high,
        };
        error_bar_chart(
            &p("f.png"),
            &bars(vec![
                s(0, 1.0, 0.5, 1.5),
                s(0, f64::NAN, 0.0, 1.0),
                s(1, 2.0, f64::NAN, f64::INFINITY),
                s(1, 0.3, -1.0, 0.6),
            ]),
        )
        .unwrap();
        assert_eq!(inspect(&p("f.png")).0, ERROR_BAR_CHART_SIZE);

        let hist = |values: Vec<f64>, bins| HistogramChart {
            title: "hist".into(),
            x_label: "px".into(),
            bins,
            panels: vec![
                HistogramPanel {
                    label: "a".into(),
                    values,
                },
                HistogramPanel {
                    label: "b".into(),
                    values: vec![f64::NAN],
                },
            ],
        };
        assert!(matches!(
            histogram_chart(&p("g.png"), &hist(vec![], 10)),
            Err(PlotError::NoData(_))
        ));
        // Zero bins, one repeated value, NaN and infinities.
        histogram_chart(
            &p("h.png"),
            &hist(vec![2.0, 2.0, f64::NAN, f64::NEG_INFINITY], 0),
        )
        .unwrap();
        let (size, _, ink) = inspect(&p("h.png"));
        assert_eq!(size, HISTOGRAM_CHART_SIZE);
        assert!(ink > 0.005, "ink {ink}");

        let cloud = |points: Vec<[f64; 3]>| Scatter3dChart {
            title: "cloud".into(),
            axis_labels: ["x mm".into(), "y mm".into(), "z mm".into()],
            panels: vec![
                Scatter3dPanel {
                    title: "before".into(),
                    groups: vec![PointGroup {
                        label: "one".into(),
                        points,
                    }],
                },
                Scatter3dPanel {
                    title: "after".into(),
                    groups: vec![],
                },
            ],
        };
        assert!(matches!(
            scatter3d_chart(&p("i.png"), &cloud(vec![[f64::NAN, 0.0, 0.0]])),
            Err(PlotError::NoData(_))
        ));
        // One point only: a degenerate cube.
        scatter3d_chart(&p("j.png"), &cloud(vec![[1.0, 2.0, 3.0]])).unwrap();
        assert_eq!(inspect(&p("j.png")).0, SCATTER3D_CHART_SIZE);
    }

    #[test]
    fn scatter3d_draws_groups() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.png");
        let grid = |dx: f64| -> Vec<[f64; 3]> {
            (0..35)
                .map(|k| [dx + (k % 7) as f64 * 30.0, (k / 7) as f64 * 30.0, 100.0])
                .collect()
        };
        let chart = Scatter3dChart {
            title: "boards".into(),
            axis_labels: ["x mm".into(), "y mm".into(), "z mm".into()],
            panels: ["before", "after"]
                .iter()
                .map(|t| Scatter3dPanel {
                    title: t.to_string(),
                    groups: vec![
                        PointGroup {
                            label: "placement 1".into(),
                            points: grid(0.0),
                        },
                        PointGroup {
                            label: "placement 2".into(),
                            points: grid(400.0),
                        },
                    ],
                })
                .collect(),
        };
        scatter3d_chart(&path, &chart).unwrap();
        let (size, colours, ink) = inspect(&path);
        assert_eq!(size, SCATTER3D_CHART_SIZE);
        assert!(colours > 20 && ink > 0.01, "{colours} colours, ink {ink}");
    }
}
