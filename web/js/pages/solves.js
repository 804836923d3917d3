// @ts-check
// Computing a calibration: "Compute calibration" on the session page queues a solve,
// the results page follows it through `solve` events (no polling) and shows the
// calibration it stored. The state line of the results page is drawn here: the solve's
// progress while one runs or after it failed, otherwise the shown calibration's status.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId } from "../view.js";
import { loadCalibrations, selectCalibration } from "./calibrations.js";

/** @typedef {import("../types.js").SolveProgress} SolveProgress */
/** @typedef {import("../types.js").SolveView} SolveView */
/** @typedef {import("../state.js").State} State */

/** The method the dashboard solves with. */
const METHOD = "ba";

/** @param {SolveProgress} p */
async function apply(p) {
  const mine = store.get().solve;
  if (!mine || mine.solve !== p.solve) {
    // Someone else's solve (another dashboard, a schedule): only the list changes.
    if (p.calibration != null) await loadCalibrations();
    return;
  }
  if (mine.calibration != null) return; // already shown
  try {
    if (p.calibration != null) {
      // The line turns to the calibration once it is shown, not before.
      await loadCalibrations();
      await selectCalibration(p.calibration);
    }
  } finally {
    store.set({ solve: p });
  }
}

/** A `solve` event. @param {SolveProgress} ev */
export function onSolveEvent(ev) {
  apply(ev).catch(() => {});
}

/**
 * Reads the followed solve once: it may have ended while the stream was down, or
 * before its id was known here (a quick solve's last event can arrive before the
 * answer of POST /solves).
 */
export async function catchUp() {
  const mine = store.get().solve;
  if (!mine || mine.status === "done" || mine.status === "failed" || mine.status === "cancelled") return;
  /** @type {SolveView} */
  let s;
  try {
    s = await api.getSolve(mine.solve);
  } catch {
    return;
  }
  await apply({
    solve: s.id,
    status: s.calibration_id != null ? "done" : s.status,
    iteration: s.progress ? s.progress.iteration : null,
    calibration: s.calibration_id ?? null,
    error: s.error ?? (s.progress ? s.progress.error : null),
  });
}

/** @param {State} s */
function renderState(s) {
  const line = byId("solve-state");
  /** @param {string} text @param {string} state */
  const set = (text, state) => { line.textContent = text; line.dataset.state = state; };
  const p = s.solve;
  if (p && (p.status === "queued" || p.status === "running")) {
    set("Computing the calibration (job #" + p.solve + ")" + (p.iteration != null ? ", step " + p.iteration : "") + "…", "running");
  } else if (p && p.status === "failed") {
    set("The calculation failed: " + (p.error || "unknown error"), "failed");
  } else if (p && p.status === "cancelled") {
    set("The calculation (job #" + p.solve + ") was cancelled", "cancelled");
  } else if (s.calibration) {
    const c = s.calibration;
    set("Calibration #" + c.id + " (version " + c.version + ")" +
      (c.active ? " is in use" : " is ready: check it, then press “Use this calibration”"), c.active ? "active" : "done");
  } else {
    set("no calibration computed yet", "");
  }
}

export function init() {
  store.subscribe(renderState, ["solve", "calibration"]);
  renderState(store.get());
  const solve = button("solve");
  solve.addEventListener("click", () => act(solve, async () => {
    const session = store.get().session;
    if (!session) return;
    const s = await api.createSolve(session.id, METHOD);
    store.set({ solve: { solve: s.id, status: s.status } });
    location.hash = "#results";
    await catchUp();
  }));
}
