// @ts-check
// The armcal dashboard for technicians: ES modules, no build step; talks only to
// /api/v1. Pages are hash routes (#cell, #session, #results, #validation, #schedules,
// #signin) of one document; each page is a module under pages/ that renders from the
// store (state.js) and re-reads the API on the server's events (events.js). This module
// starts them, routes, and owns the header (who is signed in, the STOP button).

import * as api from "./api.js";
import * as events from "./events.js";
import { store } from "./state.js";
import { act, button, byId, refreshButtons } from "./view.js";
import * as calibration from "./pages/calibration.js";
import * as calibrations from "./pages/calibrations.js";
import * as cell from "./pages/cell.js";
import * as schedules from "./pages/schedules.js";
import * as session from "./pages/session.js";
import * as sessions from "./pages/sessions.js";
import * as signin from "./pages/signin.js";
import * as solves from "./pages/solves.js";
import * as validation from "./pages/validation.js";

/** @typedef {import("./state.js").Page} Page */
/** @typedef {import("./state.js").State} State */

/** @type {Page[]} */
const PAGES = ["signin", "cell", "session", "results", "validation", "schedules"];

/** @returns {Page} */
function hashPage() {
  const h = location.hash.replace(/^#/, "");
  return PAGES.find((p) => p === h) ?? "cell";
}

/** Shows the page's section and marks its tab. @param {Page} page */
function showSection(page) {
  for (const s of document.querySelectorAll(".page")) {
    if (s instanceof HTMLElement) s.hidden = s.id !== "page-" + page;
  }
  for (const a of document.querySelectorAll("nav a")) {
    if (!(a instanceof HTMLElement)) continue;
    if (a.dataset.page === page) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
}

/** @param {State} s */
function renderHeader(s) {
  refreshButtons();
  byId("whoami").textContent = s.me ? "Signed in: " + s.me.name + " (" + s.me.role + ")" : "not signed in";
  document.body.dataset.role = s.me ? s.me.role : "";
  button("signin-open").hidden = !!s.me || s.page === "signin";
  button("signout").hidden = !s.me || !s.token;
}

/** Everything the pages show, read once (after signing in, at start). */
async function loadAll() {
  await Promise.all([
    cell.refreshCell(),
    sessions.loadLatestSession().catch(() => {}),
    schedules.loadSchedules(),
    (async () => {
      await calibrations.loadCalibrations();
      const first = store.get().calibrations[0];
      if (first && !store.get().calibration) await calibrations.selectCalibration(first.id).catch(() => {});
    })(),
  ]);
}

/** The stream came back after a break: re-read what its events would have said. */
function resync() {
  cell.refreshCell();
  sessions.loadLatestSession().catch(() => {});
  solves.catchUp().catch(() => {});
  calibrations.loadCalibrations();
  validation.loadValidations();
  schedules.loadSchedules();
}

function connectEvents() {
  events.connect({
    session: (e) => { sessions.onSessionEvent(e); },
    solve: solves.onSolveEvent,
    validation: validation.onValidationEvent,
    robot: () => { sessions.refreshSession().catch(() => {}); cell.refreshCell(); },
    schedule: schedules.onScheduleEvent,
    // The first opening follows loadAll, which read everything just before.
    open: (first) => { if (!first) resync(); },
  });
}

async function signedIn() {
  connectEvents();
  await loadAll();
  document.body.dataset.ready = "1";
}

function init() {
  store.subscribe(({ page }) => showSection(page), ["page"]);
  store.subscribe(renderHeader, ["me", "token", "page"]);
  for (const b of document.querySelectorAll("button")) {
    if (b instanceof HTMLButtonElement && !b.dataset.ok) b.dataset.ok = "1";
  }
  signin.init({ signedIn, signOut: events.disconnect });
  cell.init();
  sessions.init();
  session.init();
  solves.init();
  calibrations.init();
  calibration.init();
  validation.init();
  schedules.init();
  api.onUnauthorized((err) => {
    if (!store.get().me) return;
    events.disconnect();
    signin.signedOut("Your sign-in is no longer valid: " + err.message);
  });
  window.addEventListener("hashchange", () => store.set({ page: hashPage() }));

  const stop = button("stop");
  stop.addEventListener("click", () => act(stop, async () => {
    const r = await api.stopRobot();
    byId("notice").textContent = "Robot stopped at " + new Date().toLocaleTimeString() +
      (r.paused_session != null ? "; session " + r.paused_session + " is paused (press Resume on New session to go on)" : "") + ".";
    await sessions.refreshSession();
    cell.refreshCell();
  }));
}

async function start() {
  init();
  const me = await signin.checkSignIn();
  if (!me) {
    byId("signin-message").textContent = store.get().token ? "Your saved token was not accepted; sign in again." : "";
    location.hash = "#signin";
    store.set({ page: "signin" });
    showSection("signin");
    return;
  }
  if (hashPage() === "signin") location.hash = "#cell";
  store.set({ page: hashPage() });
  showSection(hashPage());
  await signedIn();
}

start();
