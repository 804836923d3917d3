// @ts-check
// The calibration chooser of the results page: every stored calibration, newest first,
// and "Use this calibration" for the one shown. The list changes when a solve stores a
// calibration (a `solve` event) and when one is activated from here; an activation from
// elsewhere shows at the next reload.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId, el, setOk } from "../view.js";
import { refreshCell } from "./cell.js";

/** @typedef {import("../state.js").State} State */

/** Re-reads the list (quietly: it stays as it was when the server does not answer). */
export async function loadCalibrations() {
  try {
    const list = await api.listCalibrations();
    store.set({ calibrations: [...list].sort((a, b) => b.id - a.id) });
  } catch {
    // Kept.
  }
}

/** Requests of a calibration, so only the latest answer is shown. */
let asked = 0;

/** Shows calibration `id` on the results page. @param {number} id */
export async function selectCalibration(id) {
  const n = ++asked;
  byId("calibration-select", HTMLSelectElement).value = String(id);
  const detail = await api.getCalibration(id);
  if (n === asked) store.set({ calibration: detail });
}

/** @param {State} s */
function renderList(s) {
  const sel = byId("calibration-select", HTMLSelectElement);
  const keep = s.calibration ? String(s.calibration.id) : sel.value;
  sel.replaceChildren(...s.calibrations.map((c) => el("option", {
    value: String(c.id),
    text: "#" + c.id + " version " + c.version + " (" + c.method + ")" + (c.active ? " — in use" : ""),
  })));
  if (keep && s.calibrations.some((c) => String(c.id) === keep)) sel.value = keep;
}

export function init() {
  store.subscribe(renderList, ["calibrations", "calibration"]);
  store.subscribe(({ calibration }) => setOk(button("activate"), !!calibration && !calibration.active), ["calibration", "me"]);
  setOk(button("activate"), false);

  const sel = byId("calibration-select", HTMLSelectElement);
  sel.addEventListener("change", () => {
    const solve = store.get().solve;
    // The technician looks at another calibration: an ended solve's line gives way.
    if (solve && solve.status !== "queued" && solve.status !== "running") store.set({ solve: null });
    selectCalibration(Number(sel.value)).catch(() => {});
  });

  const activate = button("activate");
  activate.addEventListener("click", () => act(activate, async () => {
    const c = store.get().calibration;
    if (!c) return;
    await api.activateCalibration(c.id);
    await loadCalibrations();
    await selectCalibration(c.id);
    refreshCell();
  }));
}
