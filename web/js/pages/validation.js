// @ts-check
// The Validation page: runs the approach validation move (POST /validations answers
// when the move is done), shows its result, and lists the earlier moves made with the
// calibration in use, newest first. `validation` events (a move run from here or from
// elsewhere) re-read the list.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId, clearError, el, fillDl, num, when } from "../view.js";

/** @typedef {import("../types.js").ValidationView} ValidationView */
/** @typedef {import("../types.js").ValidationStatus} ValidationStatus */
/** @typedef {import("../state.js").State} State */
/** @typedef {import("../view.js").Kind} Kind */

/** @type {Record<ValidationStatus, [string, Kind]>} */
const STATUS = {
  passed: ["passed", "ok"],
  failed: ["failed: out of tolerance", "bad"],
  error: ["could not be measured", "warn"],
};

/** Re-reads the active calibration's validations (quietly). */
export async function loadValidations() {
  if (store.get().features.validations === false) return;
  try {
    const list = await api.listValidations();
    store.set({ validations: [...list].sort((a, b) => b.id - a.id) });
  } catch {
    // Kept.
  }
}

/** A `validation` event. */
export function onValidationEvent() {
  loadValidations();
}

async function showPage() {
  const has = await api.feature("validations", "/validations");
  byId("validation-unavailable").hidden = has !== false;
  byId("validation-form").hidden = has === false;
  byId("validation-history-box").hidden = has === false;
  document.body.dataset.validations = String(has);
  if (has) await loadValidations();
}

/** On the simulated cell the arm can first go to a view of a chosen board. @param {State} s */
function renderPlacements(s) {
  const sel = byId("validation-placement", HTMLSelectElement);
  const n = s.cell && s.cell.simulated ? s.cell.placements || 0 : 0;
  if (sel.options.length !== n + 1) {
    sel.replaceChildren(new Option("the board the camera sees now", ""));
    for (let i = 0; i < n; i++) sel.add(new Option("position " + (i + 1), String(i)));
  }
}

/** The camera's distance from the board's normal line, in words. @param {ValidationView} v */
function fromNormal(v) {
  const cam = v.result.camera;
  return cam && cam.from_normal_mm != null ? num(cam.from_normal_mm, 2) + " mm" : "not measured";
}

/** The result of the move just made. @param {ValidationView} v */
function renderResult(v) {
  const r = v.result;
  const cam = r.camera || {};
  const truth = r.truth || {};
  const st = byId("validation-state");
  st.dataset.state = v.status;
  st.textContent = "Validation #" + v.id + ": " + STATUS[v.status][0] + (r.error ? " — " + r.error : "");
  /** @type {[string, string][]} */
  const rows = [
    ["Tool distance from the board's normal line (camera)", fromNormal(v)],
    ["Tool distance from the target point (camera)", cam.from_target_mm != null ? num(cam.from_target_mm, 2) + " mm" : "not measured"],
  ];
  if (truth.from_normal_mm != null) rows.push(["Simulated truth: distance from the normal line", num(truth.from_normal_mm, 2) + " mm"]);
  if (truth.from_target_mm != null) rows.push(["Simulated truth: distance from the target", num(truth.from_target_mm, 2) + " mm"]);
  if (r.pass_mm != null) rows.push(["Pass when within", num(r.pass_mm, 2) + " mm of the line"]);
  fillDl(byId("validation-result"), rows);
}

/** @param {State} s */
function renderHistory(s) {
  const tb = byId("validation-history", HTMLTableElement).tBodies[0];
  const rows = s.validations.map((v) => {
    const [words, kind] = STATUS[v.status];
    return el("tr", { "data-id": String(v.id), "data-kind": kind },
      el("th", { scope: "row", text: "#" + v.id }),
      el("td", { text: when(v.created_at_ms) }),
      el("td", { text: "#" + v.calibration_id }),
      el("td", { text: v.result.standoff_mm != null ? num(v.result.standoff_mm, 0) + " mm" : "–" }),
      el("td", { text: fromNormal(v) }),
      el("td", { text: words + (v.result.error ? " — " + v.result.error : "") }));
  });
  if (!rows.length) rows.push(el("tr", {}, el("td", { colspan: "6", text: "No validation moves with the calibration in use yet." })));
  tb.replaceChildren(...rows);
}

export function init() {
  store.subscribe(({ page }) => { if (page === "validation") showPage(); }, ["page"]);
  store.subscribe(renderHistory, ["validations"]);
  store.subscribe(renderPlacements, ["cell"]);
  renderHistory(store.get());

  const form = byId("validation-form", HTMLFormElement);
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    act(button("validate"), async () => {
      const mm = Number(byId("standoff", HTMLInputElement).value);
      const st = byId("validation-state");
      byId("validation-result").replaceChildren();
      st.textContent = "Moving the tool to " + mm + " mm above the board…";
      st.dataset.state = "running";
      /** @type {{standoff_m: number, placement?: number}} */
      const body = { standoff_m: mm / 1000 };
      const p = byId("validation-placement", HTMLSelectElement).value;
      if (p !== "") body.placement = Number(p);
      let v;
      try {
        v = await api.createValidation(body);
      } catch (e) {
        st.textContent = "";
        st.dataset.state = "";
        if (e instanceof api.ApiError && e.status === 404 && e.code === "no_route") {
          api.missing("validations");
          await showPage();
          clearError();
          return;
        }
        throw e;
      }
      renderResult(v);
      await loadValidations();
    });
  });
}
