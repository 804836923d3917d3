// @ts-check
// The Cell page: robot state, camera, the calibration in use and the last scheduled
// drift check. The robot's mode, safety state and errors are not streamed (the event
// stream only says when the arm was stopped through the API), nor is an activation, so
// this page polls GET /cell while it is shown; the drift check comes from the
// schedules, which `schedule` events keep current.

import * as api from "../api.js";
import { store } from "../state.js";
import { byId, enumText, fillDl, num, pill, when } from "../view.js";

/** @typedef {import("../types.js").CellStatus} CellStatus */
/** @typedef {import("../types.js").ScheduleView} ScheduleView */
/** @typedef {import("../types.js").RunSummary} RunSummary */
/** @typedef {import("../view.js").Kind} Kind */

/** How often the shown Cell page re-reads GET /cell, ms. */
const POLL_MS = 5000;

/** Re-reads the cell (quietly: the page keeps its last state when the server does not answer). */
export async function refreshCell() {
  if (!store.get().me) return;
  try {
    store.set({ cell: await api.getCell() });
  } catch {
    // Shown at the next answer.
  }
}

/** @param {CellStatus} c */
function renderCell(c) {
  const status = c.robot_status;
  const st = "Ok" in status ? status.Ok : null;
  const err = "Err" in status ? status.Err : null;
  const robot = byId("robot-state");
  const safety = st ? enumText(st.safety) : null;
  if (err) pill(robot, "Not reachable", "bad");
  else if (st && safety !== "Normal") pill(robot, "Safety: " + safety, "bad");
  else if (st && st.error) pill(robot, "Error: " + st.error, "bad");
  else if (c.motion_owner != null) pill(robot, "Moving for session " + c.motion_owner, "warn");
  else pill(robot, "Ready", "ok");
  fillDl(byId("robot-info"), [
    ["Model", c.robot + (c.simulated ? " (simulated cell)" : "")],
    ["Mode", st ? enumText(st.mode) : "–"],
    ["Safety", safety ?? "–"],
    ["Problem", err ?? (st && st.error) ?? "none"],
    ["Board positions", c.placements == null ? "–" : String(c.placements)],
  ]);
  fillDl(byId("camera-info"), [
    ["Picture size", c.camera.width + " × " + c.camera.height],
    ["Format", c.camera.format],
    ["Depth", c.camera.has_depth ? "yes" : "no"],
  ]);
  const a = c.active_calibration;
  if (a) {
    pill(byId("active-state"), "Calibration #" + a.id + " (version " + a.version + ")", "ok");
    fillDl(byId("active-info"), [
      ["Method", a.method],
      ["Picture error (RMS)", num(a.rms_px) + " px"],
      ["From session", a.session == null ? "–" : "#" + a.session],
      ["In use since", when(a.activated_at_ms)],
    ]);
  } else {
    pill(byId("active-state"), "No calibration in use", "warn");
    fillDl(byId("active-info"), []);
  }
}

/** A run in words: when, verdict (or running), drift, why. @param {RunSummary} run */
export function describeRun(run) {
  const parts = [when(run.at_ms), run.verdict ?? (run.finished_at_ms == null ? "running" : "no verdict")];
  if (run.drift_mm != null) parts.push("drift " + num(run.drift_mm, 2) + " mm");
  if (run.message) parts.push(run.message);
  return parts.join(", ");
}

/** @type {Record<import("../types.js").Verdict, Kind>} */
const VERDICT_KIND = { ok: "ok", drift: "bad", failed: "bad", skipped: "warn" };

/** @param {ScheduleView[] | null} schedules null: not loaded yet. */
function renderDrift(schedules) {
  const p = byId("drift-state");
  if (schedules === null && store.get().features.schedules !== false) return; // still "loading…"
  const runs = (schedules || []).filter((s) => s.last_run != null);
  if (!runs.length) {
    pill(p, "No scheduled run yet", "idle");
    return;
  }
  const at = (/** @type {ScheduleView} */ s) => (s.last_run ? s.last_run.at_ms : 0);
  const latest = runs.reduce((a, b) => (at(b) > at(a) ? b : a));
  const run = /** @type {RunSummary} */ (latest.last_run);
  pill(p, latest.name + ": " + describeRun(run), run.verdict ? VERDICT_KIND[run.verdict] : "idle");
}

export function init() {
  store.subscribe(({ cell }) => { if (cell) renderCell(cell); }, ["cell"]);
  store.subscribe(({ schedules }) => renderDrift(schedules), ["schedules", "features"]);
  store.subscribe(({ page }) => { if (page === "cell") refreshCell(); }, ["page"]);
  window.setInterval(() => {
    if (!document.hidden && store.get().page === "cell") refreshCell();
  }, POLL_MS);
}
