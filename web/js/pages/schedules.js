// @ts-check
// The Schedules page: the scheduled re-calibrations with their last run, and a form to
// add one (admin). A run's end is streamed (`schedule` events re-read the list); a
// schedule added or changed elsewhere shows when the page is shown again.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId, clearError, el } from "../view.js";
import { describeRun } from "./cell.js";

/** @typedef {import("../state.js").State} State */

/** Re-reads the schedules (an empty list when they cannot be read). */
export async function loadSchedules() {
  const has = await api.feature("schedules", "/schedules");
  if (!has) {
    store.set({ schedules: [] });
    return;
  }
  try {
    store.set({ schedules: await api.listSchedules() });
  } catch {
    store.set({ schedules: store.get().schedules ?? [] });
  }
}

/** A `schedule` event. */
export function onScheduleEvent() {
  loadSchedules();
}

/** @param {boolean | null} has */
function showAvailability(has) {
  byId("schedules-unavailable").hidden = has !== false;
  byId("schedule-form").hidden = has === false;
  byId("schedule-add-h").hidden = has === false;
  byId("schedules").hidden = has === false;
  document.body.dataset.schedules = String(has);
}

async function showPage() {
  showAvailability(await api.feature("schedules", "/schedules"));
  await loadSchedules();
}

/** @param {State} s */
function renderTable(s) {
  const tb = byId("schedules", HTMLTableElement).tBodies[0];
  const list = s.schedules || [];
  const rows = list.map((x) => el("tr", { "data-id": String(x.id) },
    el("th", { scope: "row", text: x.name }),
    el("td", { text: x.cron }),
    el("td", { text: x.method }),
    el("td", { text: x.enabled ? "yes" : "no" }),
    el("td", { text: x.last_run ? describeRun(x.last_run) : x.running ? "running now" : "not run yet" })));
  if (!rows.length) rows.push(el("tr", {}, el("td", { colspan: "5", text: "No schedules yet." })));
  tb.replaceChildren(...rows);
}

export function init() {
  store.subscribe(({ page }) => { if (page === "schedules") showPage(); }, ["page"]);
  store.subscribe(renderTable, ["schedules"]);
  const form = byId("schedule-form", HTMLFormElement);
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    act(button("schedule-add"), async () => {
      const f = new FormData(form);
      const body = {
        name: String(f.get("name") ?? ""),
        cron: String(f.get("cron") ?? ""),
        method: String(f.get("method") ?? "ba"),
        enabled: f.get("enabled") === "on",
      };
      try {
        const s = await api.createSchedule(body);
        byId("schedule-message").textContent = "Added schedule #" + s.id + " (" + s.name + ").";
      } catch (e) {
        if (e instanceof api.ApiError && e.status === 404 && e.code === "no_route") {
          api.missing("schedules");
          showAvailability(false);
          clearError();
          return;
        }
        throw e;
      }
      await loadSchedules();
    });
  });
}
