// @ts-check
// The calibration shown on the results page, as a list of sections, each a renderer of
// one part of the page: the summary, the model check (verdict, noise levels in words,
// reasons, robot poses that stand out), the two charts, the 3D view and the parameter
// table. A new part of the results is one more entry in SECTIONS with its markup in
// index.html.

import { store } from "../state.js";
import { renderCharts } from "../charts.js";
import { render3d } from "../view3d.js";
import { byId, el, fillDl, num, pill, when } from "../view.js";

/** @typedef {import("../types.js").CalibrationDetail} CalibrationDetail */
/** @typedef {import("../types.js").ModelVerdict} ModelVerdict */
/** @typedef {import("../types.js").NoiseReport} NoiseReport */
/** @typedef {import("../view.js").Kind} Kind */
/** @typedef {import("../types.js").BoardSpec} BoardSpec */

/**
 * @typedef {object} Context
 * @property {BoardSpec | null} board The board of the session shown, when known.
 */

/**
 * One part of the results page. `render` draws the calibration (again and again: it
 * replaces what it drew before); an `onScreen` section is sized by the layout, so it is
 * drawn only while the page is shown, and again each time it is shown.
 * @typedef {object} Section
 * @property {string} name
 * @property {boolean} onScreen
 * @property {(c: CalibrationDetail, ctx: Context) => void | Promise<void>} render
 */

/** @type {Section} */
const summary = {
  name: "summary",
  onScreen: false,
  render(c) {
    const cal = c.calibration;
    const n = (cal.report && cal.report.per_image) || [];
    const predicted = cal.report && cal.report.predicted_point_in_camera_rms_mm;
    fillDl(byId("calibration-summary"), [
      ["Method", c.method],
      ["Picture error (RMS, training)", num(c.rms_px) + " px"],
      ["Pictures used", n.filter((i) => i.split === "train").length + " for calibration, " + n.filter((i) => i.split === "test").length + " for checking"],
      ["Corners rejected", String(cal.residuals.outliers)],
      ["Predicted accuracy at 0.5 m", predicted != null ? num(predicted, 2) + " mm (RMS)" : "–"],
      ["Computed", when(c.created_at_ms)],
      ["In use since", c.active ? when(c.activated_at_ms) : "not in use"],
    ]);
  },
};

/** Each verdict's badge, colour and meaning. @type {Record<ModelVerdict, [string, Kind, string]>} */
const VERDICTS = {
  good: ["Good", "ok", "The pictures and the robot poses agree with the calibrated model and its noise levels."],
  check: ["Check", "warn", "Something deserves a look before this calibration is used (see why below)."],
  poor: ["Poor", "bad", "Do not use this calibration: the data do not agree with the model (see why below)."],
};

/** An estimated level to two significant digits ("0.34", "0.031"). @param {number | null | undefined} v */
const about = (v) => (v == null || !Number.isFinite(v) ? "–" : String(Number(v.toPrecision(2))));

/**
 * A solve's noise levels in a technician's words, one sentence each.
 * @param {NoiseReport} n
 * @returns {string[]}
 */
function noiseWords(n) {
  const robot = n.robot_mm == null
    ? "Robot poses were taken as exact (only the corners in the pictures were assumed to carry noise)."
    : n.estimated
      ? "The arm's poses are off by about " + about(n.robot_mm) + " mm and " + about(n.robot_deg) + "° beyond what its kinematic model explains (estimated from the data)."
      : "The arm's poses were taken to be off by " + about(n.robot_mm) + " mm and " + about(n.robot_deg) + "° beyond what its kinematic model explains (as configured, not estimated).";
  return [robot, "Corner noise about " + about(n.pixel_px) + " px (how far the detected corners sit from where the model puts them)."];
}

/** @type {Section} */
const modelCheck = {
  name: "model check",
  onScreen: false,
  render(c) {
    const mc = c.calibration.model_check;
    const verdict = c.verdict ?? (mc ? mc.verdict : null);
    const noise = c.noise ?? c.calibration.noise ?? null;
    const badge = byId("model-check-verdict");
    let meaning;
    if (verdict) {
      const [text, kind, words] = VERDICTS[verdict];
      pill(badge, text, kind);
      badge.dataset.verdict = verdict;
      meaning = words;
    } else {
      pill(badge, "Not checked", "idle");
      delete badge.dataset.verdict;
      meaning = noise
        ? "This calibration has no model check (its method has none)."
        : "This calibration predates the model check (or its method has none): no verdict or noise levels were stored with it. Compute it again from its session to get them.";
    }
    byId("model-check-meaning").textContent = meaning;
    byId("model-check-noise").replaceChildren(...(noise ? noiseWords(noise) : []).map((t) => el("li", { text: t })));
    const reasons = mc ? mc.reasons : [];
    byId("model-check-reasons-h").hidden = reasons.length === 0;
    byId("model-check-reasons").replaceChildren(...reasons.map((t) => el("li", { text: t })));
    const outliers = mc ? mc.pose_outliers : [];
    const message = byId("pose-outliers-message");
    if (!mc) message.textContent = "";
    else if (outliers.length) message.textContent = "Pictures whose robot pose stands out from the others:";
    else if (noise && noise.robot_mm != null) message.textContent = "No picture's robot pose stands out from the others.";
    else message.textContent = "The robot poses were not checked one by one (they were taken as exact).";
    byId("pose-outliers-box").hidden = outliers.length === 0;
    byId("pose-outliers", HTMLTableElement).tBodies[0].replaceChildren(...outliers.map((p) =>
      el("tr", { "data-capture": p.capture, "data-kind": p.left_out ? "bad" : "warn" },
        el("th", { scope: "row", text: p.capture }),
        el("td", { text: num(p.mm, 2) + " mm, " + num(p.deg, 3) + "°" }),
        el("td", { text: p.left_out ? "left out" : "kept" }))));
  },
};

/** @type {() => void} */
let freeCharts = () => {};

/** @type {Section} */
const charts = {
  name: "charts",
  onScreen: true,
  render(c) {
    freeCharts();
    freeCharts = renderCharts(byId("per-image-chart"), byId("histogram-chart"), (c.calibration.report && c.calibration.report.per_image) || []);
  },
};

/** @type {() => void} */
let free3d = () => {};
/** Drawings of the 3D view started, so a slower earlier one is thrown away. */
let drawings3d = 0;

/** @type {Section} */
const view3d = {
  name: "view3d",
  onScreen: true,
  async render(c, ctx) {
    const n = ++drawings3d;
    free3d();
    free3d = () => {};
    const free = await render3d(byId("view3d"), byId("view3d-message"), c.calibration, ctx.board);
    if (n === drawings3d) free3d = free;
    else free();
  },
};

/**
 * A row of the parameter table.
 * @param {string} group @param {string} name @param {string} unit
 * @param {number | null} nominal @param {number} calibrated @param {number | null} delta
 * @param {number | null | undefined} std @param {string | null | undefined} fixed @param {number} digits
 */
function paramRow(group, name, unit, nominal, calibrated, delta, std, fixed, digits) {
  return el("tr", { "data-group": group, "data-fixed": fixed ? "1" : "0" },
    el("th", { scope: "row", text: name }),
    el("td", { text: unit }),
    el("td", { text: num(nominal, digits) }),
    el("td", { text: num(calibrated, digits) }),
    el("td", { text: num(delta, digits) }),
    el("td", { text: num(std, digits) }),
    el("td", { class: "why", text: fixed ? "fixed: " + fixed : "estimated" }));
}

/** ZYX angles (R = Rz(gamma) Ry(beta) Rx(alpha)) of a row-major 4x4, radians. @param {number[][]} m */
function eulerZyx(m) {
  return {
    rx: Math.atan2(m[2][1], m[2][2]),
    ry: Math.asin(Math.max(-1, Math.min(1, -m[2][0]))),
    rz: Math.atan2(m[1][0], m[0][0]),
  };
}

/** @type {Section} */
const parameters = {
  name: "parameters",
  onScreen: false,
  render(c) {
    const cal = c.calibration;
    const fixed = new Map(cal.fixed.map((f) => [f.name, f.reason]));
    const tb = byId("params", HTMLTableElement).tBodies[0];
    /** @type {HTMLTableRowElement[]} */
    const rows = [];
    /** @param {string} title */
    const group = (title) => rows.push(el("tr", { class: "group" }, el("th", { scope: "rowgroup", colspan: "7", text: title })));
    group("Arm (joint geometry)");
    for (const p of c.parameters) rows.push(paramRow("kinematics", p.name, p.unit, p.nominal, p.calibrated, p.delta, p.std, p.fixed, 4));
    group("Camera lens (intrinsics)");
    for (const [k, v] of Object.entries(cal.intrinsics)) {
      const name = "intrinsics." + k;
      const px = /^[fc]/.test(k);
      rows.push(paramRow("intrinsics", name, px ? "px" : "", null, v, null, cal.std[name], fixed.get(name), px ? 2 : 5));
    }
    group("Camera mount on the flange (hand-eye)");
    const he = cal.hand_eye;
    const eul = eulerZyx(he);
    for (const [k, i] of /** @type {[string, number][]} */ ([["tx", 0], ["ty", 1], ["tz", 2]])) {
      const name = "hand_eye." + k;
      const std = cal.std[name];
      rows.push(paramRow("hand_eye", name, "mm", null, he[i][3] * 1e3, null, std == null ? null : std * 1e3, fixed.get(name), 3));
    }
    const deg = 180 / Math.PI;
    for (const k of /** @type {const} */ (["rx", "ry", "rz"])) {
      const name = "hand_eye." + k;
      const std = cal.std[name];
      rows.push(paramRow("hand_eye", name, "deg", null, eul[k] * deg, null, std == null ? null : std * deg, fixed.get(name), 4));
    }
    tb.replaceChildren(...rows);
  },
};

/** The results page, top to bottom. */
const SECTIONS = [summary, modelCheck, charts, view3d, parameters];

/**
 * Draws the shown calibration when it changes or the page is shown; the layout-sized
 * sections only while the page is on screen.
 * @param {import("../state.js").State} s
 * @param {Set<keyof import("../state.js").State>} changed
 */
function render(s, changed) {
  const c = s.calibration;
  const visible = s.page === "results";
  if (!c || (!changed.has("calibration") && !visible)) return;
  /** @type {Context} */
  const ctx = { board: s.session ? s.session.board : null };
  for (const section of SECTIONS) {
    if (section.onScreen && !visible) continue;
    Promise.resolve(section.render(c, ctx)).catch((e) => console.error("armcal: the " + section.name + " section failed", e));
  }
}

export function init() {
  store.subscribe(render, ["calibration", "page"]);
  // The charts follow the page's width; the 3D view keeps the size it was drawn with.
  window.addEventListener("resize", () => {
    const s = store.get();
    if (s.page === "results" && s.calibration) charts.render(s.calibration, { board: null });
  });
}
