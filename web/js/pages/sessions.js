// @ts-check
// Which session the "New session" page shows, and how it stays current: the latest
// session is loaded at start, a new one is created and started from the form, and
// `session` events (the runner's progress) update it. Captures are not streamed one by
// one: an event whose latest capture changed is the cue to re-read the list.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId } from "../view.js";
import { refreshCell } from "./cell.js";

/** @typedef {import("../types.js").SessionEvent} SessionEvent */
/** @typedef {import("../types.js").SessionView} SessionView */

/** Requests of the capture list, so only the latest answer is kept. */
let capturesAsked = 0;

/** Shows the newest session, or none. */
export async function loadLatestSession() {
  const list = await api.listSessions();
  if (list.length) await openSession(list[0].id);
  else store.set({ session: null, progress: null, captures: [] });
}

/** @param {number} id */
export async function openSession(id) {
  const view = await api.getSession(id);
  const switched = store.get().session?.id !== view.id;
  store.set({ session: view, progress: view.progress ?? null, ...(switched ? { captures: [] } : {}) });
  await loadCaptures();
}

/** Re-reads the shown session (its stored state) and its captures. */
export async function refreshSession() {
  const s = store.get().session;
  if (s) await openSession(s.id);
}

/** A session view answered by a control call: stored state and, if any, progress. @param {SessionView} view */
export function showSessionView(view) {
  store.set({ session: view, progress: view.progress ?? store.get().progress });
}

async function loadCaptures() {
  const s = store.get().session;
  if (!s) return;
  const asked = ++capturesAsked;
  const captures = await api.listCaptures(s.id);
  if (asked === capturesAsked && store.get().session?.id === s.id) store.set({ captures });
}

/** @param {SessionEvent} ev */
export async function onSessionEvent(ev) {
  const shown = store.get().session;
  // A newer session (started here or elsewhere) takes over the page.
  if (!shown || ev.session > shown.id) await openSession(ev.session).catch(() => {});
  const s = store.get().session;
  if (!s || ev.session !== s.id) return;
  const before = store.get().progress;
  store.set({ progress: ev });
  if (!before || before.last_capture !== ev.last_capture || before.captured !== ev.captured) {
    await loadCaptures().catch(() => {});
  }
  // The stored state changes with the runner's (pause, end): re-read it.
  if (ev.state !== "running" || (before && before.state !== ev.state)) {
    const view = await api.getSession(ev.session).catch(() => null);
    if (view && store.get().session?.id === view.id) store.set({ session: view });
    refreshCell();
  }
}

export function init() {
  const form = byId("new-session", HTMLFormElement);
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    act(button("start"), async () => {
      const f = new FormData(form);
      const s = await api.createSession({
        placements: Number(f.get("placements")),
        poses_per_placement: Number(f.get("poses_per_placement")),
        test_poses: Number(f.get("test_poses") || 0),
        confirm_placements: f.get("confirm_placements") === "on",
      });
      store.set({ session: s, progress: null, captures: [] });
      await api.controlSession(s.id, "start");
      await openSession(s.id);
      refreshCell();
    });
  });
  // The form cannot ask for more board positions than the cell has.
  store.subscribe(({ cell }) => {
    if (cell && cell.placements != null) byId("placements", HTMLInputElement).max = String(cell.placements);
  }, ["cell"]);
}
