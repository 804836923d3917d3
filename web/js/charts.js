// @ts-check
// The results page's two bar charts, drawn with the vendored uPlot
// (web/vendor/uplot, a classic script that defines the global `uPlot`): the RMS error of
// every picture (calibration and check pictures in two colours) and the histogram of
// the training corners' errors.

/** @typedef {import("./types.js").PerImage} PerImage */

/** Bins of the histogram. */
const BINS = 24;
/** The histogram's range ends at this quantile, so a few outliers do not squash it. */
const TOP_QUANTILE = 0.995;

/** @param {HTMLElement} div */
function chartWidth(div) {
  return Math.max(280, Math.min(div.clientWidth || (div.parentElement && div.parentElement.clientWidth) || 600, 900));
}

/**
 * Draws both charts into their boxes (replacing what they held).
 * @param {HTMLElement} perDiv
 * @param {HTMLElement} histDiv
 * @param {PerImage[]} rows
 * @returns {() => void} Frees the charts.
 */
export function renderCharts(perDiv, histDiv, rows) {
  if (typeof uPlot === "undefined" || !rows.length) {
    perDiv.textContent = histDiv.textContent = typeof uPlot === "undefined"
      ? "charts could not be loaded"
      : "this calibration has no per-picture errors";
    return () => {};
  }
  perDiv.replaceChildren();
  histDiv.replaceChildren();
  const charts = [perImageChart(perDiv, rows), histogramChart(histDiv, rows)];
  perDiv.dataset.drawn = histDiv.dataset.drawn = "1";
  return () => { for (const c of charts) c.destroy(); };
}

/** @param {HTMLElement} div @param {PerImage[]} rows */
function perImageChart(div, rows) {
  const bars = uPlot.paths.bars({ size: [0.7, 80] });
  const xs = rows.map((_, i) => i);
  const ids = rows.map((r) => r.id);
  const train = rows.map((r) => (r.split === "train" ? r.rms_px : null));
  const test = rows.map((r) => (r.split === "test" ? r.rms_px : null));
  const ymax = Math.max(1e-6, ...rows.map((r) => r.rms_px || 0)) * 1.15;
  return new uPlot({
    width: chartWidth(div), height: 280,
    legend: { show: true },
    cursor: { drag: { x: false, y: false } },
    scales: { x: { time: false, range: [-0.6, rows.length - 0.4] }, y: { range: [0, ymax] } },
    axes: [
      { label: "picture", incrs: [1, 2, 5, 10, 20, 50], values: (_u, splits) => splits.map((v) => ids[v] ?? "") },
      { label: "RMS error (px)", size: 60 },
    ],
    series: [
      { label: "picture", value: (_u, v) => (v == null ? "–" : ids[v] ?? "") },
      { label: "calibration pictures", fill: "#1f5fd1", stroke: "#1f5fd1", paths: bars, points: { show: false } },
      { label: "check pictures", fill: "#e8890c", stroke: "#e8890c", paths: bars, points: { show: false } },
    ],
  }, [xs, train, test], div);
}

/** @param {HTMLElement} div @param {PerImage[]} rows */
function histogramChart(div, rows) {
  const residuals = rows.filter((r) => r.split === "train").flatMap((r) => r.residuals_px);
  const sorted = [...residuals].sort((a, b) => a - b);
  const top = sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(sorted.length * TOP_QUANTILE))] : 1;
  const w = (top || 1e-6) / BINS * (BINS / (BINS - 1));
  const counts = new Array(BINS).fill(0);
  for (const r of residuals) counts[Math.min(BINS - 1, Math.floor(r / w))]++;
  const centres = counts.map((_, i) => (i + 0.5) * w);
  return new uPlot({
    width: chartWidth(div), height: 280,
    cursor: { drag: { x: false, y: false } },
    scales: { x: { time: false, range: [0, BINS * w] }, y: { range: [0, Math.max(...counts) * 1.1 + 1] } },
    axes: [
      { label: "corner error (px)", values: (_u, splits) => splits.map((v) => v.toPrecision(2)) },
      { label: "corners", size: 60 },
    ],
    series: [
      { label: "error", value: (_u, v) => (v == null ? "–" : v.toPrecision(3) + " px") },
      { label: "corners", fill: "#2b8a3e", stroke: "#2b8a3e", paths: uPlot.paths.bars({ size: [0.95, 100] }), points: { show: false } },
    ],
  }, [centres, counts], div);
}
