// armcal dashboard for technicians: plain JS, no build step. Talks only to /api/v1.
// Pages are hash routes (#cell, #session, #results, #validation, #schedules) of one
// page; the charts use the vendored uPlot (web/vendor/uplot), the 3D view the vendored
// three.js (web/vendor/three, loaded on first use through the page's import map).
"use strict";

const $ = (id) => document.getElementById(id);
const RANK = { viewer: 0, operator: 1, admin: 2 };
const PAGES = ["cell", "session", "results", "validation", "schedules"];
const PLACEMENT_COLOURS = ["#1f5fd1", "#d9480f", "#2b8a3e", "#9c36b5", "#c2255c", "#0b7285", "#5c940d", "#e67700"];

const app = {
  token: localStorage.getItem("armcal-token") || "",
  me: null, // {name, role} once signed in
  cell: null,
  sessionView: null, // GET /sessions/{id}
  progress: null, // latest SessionProgress of that session
  captures: [],
  shownCapture: null,
  calibrations: [],
  calibration: null, // GET /calibrations/{id}
  solveId: null,
  features: {}, // route name -> true | false (404 no_route)
  charts: [],
  view3d: null,
};

// ---------------------------------------------------------------- API

class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

function authHeaders(token = app.token) {
  return token ? { Authorization: "Bearer " + token } : {};
}

/** Calls /api/v1; throws ApiError. Unless `quiet`, shows the error in the alert line. */
async function api(method, path, body, { quiet = false, token = app.token } = {}) {
  const headers = authHeaders(token);
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let r;
  try {
    r = await fetch("/api/v1" + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    const err = new ApiError(0, "network", "The server does not answer (" + e.message + "). Check that armcal is running.");
    if (!quiet) showError(err.message);
    throw err;
  }
  const data = await r.json().catch(() => null);
  if (!r.ok) {
    const err = new ApiError(r.status, data && data.error, (data && data.message) || r.status + " " + r.statusText);
    if (r.status === 401 && token === app.token && app.me) signedOut("Your sign-in is no longer valid: " + err.message);
    if (!quiet) showError(err.message);
    throw err;
  }
  return data;
}

function showError(msg) { $("error").textContent = msg; }
function clearError() { $("error").textContent = ""; }

/** Runs a button's action: disables it meanwhile, shows errors, clears them on success. */
async function act(button, fn) {
  const was = button.disabled;
  button.disabled = true;
  try {
    await fn();
    clearError();
  } catch (e) {
    if (!(e instanceof ApiError)) showError(e.message);
  } finally {
    button.disabled = was;
    refreshButton(button);
  }
}

/** Whether a route group exists in this server version (false: 404 no_route). */
async function feature(name, probePath) {
  if (app.features[name] !== undefined) return app.features[name];
  try {
    await api("GET", probePath, undefined, { quiet: true });
    app.features[name] = true;
  } catch (e) {
    if (e.status === 404 && e.code === "no_route") app.features[name] = false;
    else if (e.status === 0 || e.status === 401) return null; // unknown yet
    else app.features[name] = true; // the route answers (405, 403, ...)
  }
  return app.features[name];
}

// ---------------------------------------------------------------- helpers

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function fillDl(dl, rows) {
  dl.replaceChildren();
  for (const [k, v] of rows) dl.append(el("dt", { text: k }), el("dd", { text: v }));
}

function pill(p, text, kind) {
  p.textContent = text;
  p.dataset.kind = kind; // ok | warn | bad | idle
}

const num = (v, digits = 3) => (v == null || !Number.isFinite(v) ? "–" : v.toFixed(digits));
const when = (ms) => (ms == null ? "–" : new Date(ms).toLocaleString());
const placementName = (p) => "position " + (p + 1);

function parseKey(key) {
  const m = /^p(\d+)-(\d+)$/.exec(key || "");
  return m ? { placement: Number(m[1]), index: Number(m[2]) } : null;
}

// ---------------------------------------------------------------- sign-in and roles

function roleAllows(button) {
  const need = button.dataset.needs;
  if (!need) return true;
  if (!app.me) return false;
  return (RANK[app.me.role] ?? -1) >= RANK[need];
}

/** A button is enabled when the role allows it and its own state does (data-ok). */
function refreshButton(button) {
  const allowed = roleAllows(button);
  button.disabled = !allowed || button.dataset.ok === "0";
  if (!allowed && button.dataset.needs) button.title = "Needs the " + button.dataset.needs + " role";
  else button.removeAttribute("title");
}

function setOk(button, ok) {
  button.dataset.ok = ok ? "1" : "0";
  refreshButton(button);
}

function applyRole() {
  for (const b of document.querySelectorAll("button[data-needs]")) refreshButton(b);
  const me = app.me;
  $("whoami").textContent = me ? "Signed in: " + me.name + " (" + me.role + ")" : "not signed in";
  document.body.dataset.role = me ? me.role : "";
  $("signin-open").hidden = !!me || currentPage() === "signin";
  $("signout").hidden = !me || !app.token;
}

async function checkSignIn() {
  try {
    app.me = await api("GET", "/whoami", undefined, { quiet: true });
  } catch (e) {
    app.me = null;
    if (e.status === 404 && e.code === "no_route") {
      // An older server without /whoami: leave the controls on; the server still checks.
      app.me = { name: app.token ? "token" : "anonymous", role: "admin" };
    }
  }
  applyRole();
  return app.me;
}

function signedOut(message) {
  app.me = null;
  applyRole();
  $("signin-message").textContent = message || "";
  location.hash = "#signin";
}

$("signin-open").addEventListener("click", () => { location.hash = "#signin"; });

$("signin-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const token = $("token").value.trim();
  try {
    const me = await api("GET", "/whoami", undefined, { quiet: true, token });
    app.token = token;
    localStorage.setItem("armcal-token", token);
    app.me = me;
    $("token").value = "";
    $("signin-message").textContent = "";
    clearError();
    applyRole();
    connectEvents();
    location.hash = "#cell";
    await loadAll();
    document.body.dataset.ready = "1";
  } catch (e) {
    $("signin-message").textContent = e.status === 401
      ? "This token was not accepted. Check it and try again."
      : "Could not sign in: " + e.message;
  }
});

$("signout").addEventListener("click", () => {
  app.token = "";
  localStorage.removeItem("armcal-token");
  if (app.source) app.source.close();
  signedOut("Signed out.");
});

// ---------------------------------------------------------------- pages

function currentPage() {
  const h = location.hash.replace(/^#/, "");
  return h === "signin" || PAGES.includes(h) ? h : "cell";
}

function showPage() {
  const page = currentPage();
  applyRole();
  for (const s of document.querySelectorAll(".page")) s.hidden = s.id !== "page-" + page;
  for (const a of document.querySelectorAll("nav a")) {
    if (a.dataset.page === page) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  if (page === "results") renderResults();
  if (page === "validation") showValidationPage();
  if (page === "schedules") showSchedulesPage();
  if (page === "cell") refreshCell();
}
window.addEventListener("hashchange", showPage);

// ---------------------------------------------------------------- cell

async function refreshCell() {
  if (!app.me) return;
  let c;
  try { c = await api("GET", "/cell", undefined, { quiet: true }); } catch (e) { return; }
  app.cell = c;
  const st = c.robot_status && (c.robot_status.Ok || c.robot_status.ok);
  const err = c.robot_status && (c.robot_status.Err || c.robot_status.err);
  if (err) pill($("robot-state"), "Not reachable", "bad");
  else if (st && st.safety && st.safety !== "Normal") pill($("robot-state"), "Safety: " + st.safety, "bad");
  else if (st && st.error) pill($("robot-state"), "Error: " + st.error, "bad");
  else if (c.motion_owner != null) pill($("robot-state"), "Moving for session " + c.motion_owner, "warn");
  else pill($("robot-state"), "Ready", "ok");
  fillDl($("robot-info"), [
    ["Model", c.robot + (c.simulated ? " (simulated cell)" : "")],
    ["Mode", st ? String(st.mode) : "–"],
    ["Safety", st ? String(st.safety) : "–"],
    ["Problem", err ? String(err) : st && st.error ? String(st.error) : "none"],
    ["Board positions", c.placements == null ? "–" : String(c.placements)],
  ]);
  fillDl($("camera-info"), [
    ["Picture size", c.camera.width + " × " + c.camera.height],
    ["Format", String(c.camera.format)],
    ["Depth", c.camera.has_depth ? "yes" : "no"],
  ]);
  const a = c.active_calibration;
  if (a) {
    pill($("active-state"), "Calibration #" + a.id + " (version " + a.version + ")", "ok");
    fillDl($("active-info"), [
      ["Method", a.method],
      ["Picture error (RMS)", num(a.rms_px) + " px"],
      ["From session", a.session == null ? "–" : "#" + a.session],
      ["In use since", when(a.activated_at_ms)],
    ]);
  } else {
    pill($("active-state"), "No calibration in use", "warn");
    fillDl($("active-info"), []);
  }
  const placements = $("placements");
  if (c.placements != null) placements.max = String(c.placements);
  refreshDrift();
}

function describeRun(run) {
  if (run == null) return null;
  if (typeof run === "number") return "ran " + when(run);
  if (typeof run === "string") return run;
  const parts = [];
  const at = run.at_ms ?? run.finished_at_ms ?? run.started_at_ms ?? run.at;
  if (at != null) parts.push(typeof at === "number" ? when(at) : String(at));
  if (run.verdict) parts.push(String(run.verdict));
  else if (run.status) parts.push(String(run.status));
  else if (run.finished_at_ms === null) parts.push("running");
  if (run.drift_mm != null) parts.push("drift " + num(run.drift_mm, 2) + " mm");
  if (run.rms_px != null) parts.push("RMS " + num(run.rms_px) + " px");
  if (run.message) parts.push(String(run.message));
  return parts.length ? parts.join(", ") : JSON.stringify(run);
}

async function refreshDrift() {
  const p = $("drift-state");
  const has = await feature("schedules", "/schedules");
  if (!has) { pill(p, "No scheduled run yet", "idle"); return; }
  let list;
  try { list = await api("GET", "/schedules", undefined, { quiet: true }); } catch (e) { pill(p, "No scheduled run yet", "idle"); return; }
  const runs = (Array.isArray(list) ? list : []).filter((s) => s.last_run != null);
  if (!runs.length) { pill(p, "No scheduled run yet", "idle"); return; }
  const stamp = (s) => (typeof s.last_run === "number" ? s.last_run : s.last_run.at_ms ?? s.last_run.finished_at_ms ?? 0);
  runs.sort((x, y) => stamp(y) - stamp(x));
  const r = runs[0];
  const bad = r.last_run && (r.last_run.status === "failed" || r.last_run.verdict === "failed" || r.last_run.verdict === "drift" || r.last_run.drift === true || r.last_run.ok === false);
  pill(p, r.name + ": " + describeRun(r.last_run), bad ? "bad" : "ok");
}

$("stop").addEventListener("click", (ev) => act(ev.currentTarget, async () => {
  const r = await api("POST", "/robot/stop");
  $("notice").textContent = "Robot stopped at " + new Date().toLocaleTimeString() +
    (r.paused_session != null ? "; session " + r.paused_session + " is paused (press Resume on New session to go on)" : "") + ".";
  await refreshSession();
  refreshCell();
}));

// ---------------------------------------------------------------- sessions

function plan() {
  const p = app.sessionView && app.sessionView.parameters;
  return p && p.placements ? p : null;
}

async function loadLatestSession() {
  const list = await api("GET", "/sessions", undefined, { quiet: true });
  if (list.length) await openSession(list[0].id);
  else renderSession();
}

async function openSession(id) {
  app.sessionView = await api("GET", "/sessions/" + id, undefined, { quiet: true });
  app.progress = app.sessionView.progress;
  await loadCaptures();
}

async function refreshSession() {
  if (app.sessionView) await openSession(app.sessionView.id);
}

async function loadCaptures() {
  if (!app.sessionView) return;
  app.captures = await api("GET", "/sessions/" + app.sessionView.id + "/captures", undefined, { quiet: true });
  renderSession();
  const last = app.captures[app.captures.length - 1];
  if (last && (!app.shownCapture || app.shownCapture.id !== last.id)) showCapture(last);
}

/** The stored state, except "pausing" while the runner still finishes its current
 * picture after a pause (resuming before it has stopped would race with that picture). */
function sessionState() {
  const stored = app.sessionView && app.sessionView.state;
  const runner = app.progress && app.progress.state;
  if (stored === "paused" && runner === "running") return "pausing";
  if (stored === "running" && ["done", "failed", "aborted"].includes(runner)) return runner;
  return stored || runner || null;
}

const STATE_WORDS = {
  created: "Ready to start",
  running: "Taking pictures",
  pausing: "Pausing after the current picture…",
  paused: "Paused",
  done: "Finished",
  aborted: "Aborted",
  failed: "Failed",
};

function renderSession() {
  const s = app.sessionView;
  const state = sessionState();
  const stateEl = $("session-state");
  stateEl.dataset.state = state || "";
  setOk($("pause"), state === "running");
  setOk($("resume"), state === "paused");
  setOk($("abort"), ["running", "pausing", "paused", "created"].includes(state));
  setOk($("solve"), (state === "done" || state === "paused" || state === "aborted") && app.captures.length >= 2);
  setOk($("start"), !["running", "pausing", "paused"].includes(state));
  if (!s) { stateEl.textContent = "no session yet"; return; }
  $("session-id").textContent = "#" + s.id + " " + s.name;
  const pl = plan();
  const per = pl ? pl.poses_per_placement + pl.test_poses : 0;
  const total = pl ? pl.placements * per : 0;
  const p = app.progress;
  const skipped = new Map(((p && p.skipped) || []).map((k) => [k.key, k.reason]));
  const byKey = new Map(app.captures.map((c) => [c.key, c]));
  const current = p && p.current;
  const cur = parseKey(current);
  let words = STATE_WORDS[state] || state;
  if (state === "running" && cur) words += " at board " + placementName(cur.placement) + ", picture " + (cur.index + 1) + " of " + per;
  if (state === "done") words += ": " + app.captures.length + " pictures" + (skipped.size ? ", " + skipped.size + " skipped" : "");
  if (p && p.message) words += " — " + p.message;
  stateEl.textContent = words;
  // The technician's prompt: place the board, then confirm.
  const waiting = p && p.awaiting_placement != null && state === "running";
  $("placement-prompt").hidden = !waiting;
  if (waiting) {
    $("placement-prompt-text").textContent =
      "Place the board at position " + (p.awaiting_placement + 1) + " so the camera can see it, then press the button.";
    $("confirm-placement").dataset.placement = String(p.awaiting_placement);
  }
  const progress = $("session-progress");
  progress.max = Math.max(total, 1);
  progress.value = Math.min(app.captures.length + skipped.size, total);
  progress.setAttribute("aria-valuetext", app.captures.length + " of " + total + " pictures");

  // Per placement.
  const ul = $("placement-progress");
  ul.replaceChildren();
  const tbody = document.querySelector("#pose-table tbody");
  tbody.replaceChildren();
  if (!pl) return;
  for (let placement = 0; placement < pl.placements; placement++) {
    let got = 0, skip = 0;
    for (let i = 0; i < per; i++) {
      const key = "p" + placement + "-" + i;
      const c = byKey.get(key);
      if (c) got++;
      if (skipped.has(key)) skip++;
      let status, kind;
      if (c && c.detection && c.detection.found) { status = "captured, board found"; kind = "ok"; }
      else if (c) { status = "captured, no board found (not used)"; kind = "warn"; }
      else if (skipped.has(key)) { status = "skipped: " + skipped.get(key); kind = "bad"; }
      else if (key === current) { status = "taking it now…"; kind = "now"; }
      else { status = "waiting"; kind = "idle"; }
      const tr = el("tr", { "data-kind": kind, "data-key": key },
        el("td", { text: key }),
        el("td", { text: i < pl.poses_per_placement ? "calibration" : "check" }),
        el("td", { text: status }));
      tbody.append(tr);
    }
    const done = got + skip === per;
    const here = cur && cur.placement === placement && state === "running";
    const li = el("li", { "data-kind": done ? "ok" : here ? "now" : "idle" },
      el("strong", { text: "Board " + placementName(placement) + ": " }),
      el("span", { text: got + " of " + per + " pictures" + (skip ? ", " + skip + " skipped" : "") + (done ? " — done" : here ? " — working here now" : "") }));
    ul.append(li);
  }
}

async function showCapture(c) {
  app.shownCapture = c;
  let r;
  try { r = await fetch(c.image_url, { headers: authHeaders() }); } catch (e) { return; }
  if (!r.ok) return;
  const url = URL.createObjectURL(await r.blob());
  const img = $("latest");
  const old = img.src;
  img.onload = () => {
    drawOverlay(c);
    if (old.startsWith("blob:")) URL.revokeObjectURL(old);
  };
  img.src = url;
  const found = c.detection && c.detection.found;
  $("latest-caption").textContent = "Picture " + c.key + " (board " + placementName(c.placement) + "): " +
    (found ? "board found, " + c.detection.corners.length + " corners marked" : "no board found");
}

/** Detected corners over the picture, in detection order (first corner ringed). */
function drawOverlay(c) {
  const img = $("latest");
  const cv = $("overlay");
  cv.width = img.naturalWidth;
  cv.height = img.naturalHeight;
  const g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  const corners = (c.detection && c.detection.found && c.detection.corners) || [];
  cv.dataset.corners = String(corners.length);
  if (!corners.length) return;
  const s = Math.max(2, cv.width / 400);
  g.lineWidth = s;
  g.strokeStyle = "#00c853";
  g.beginPath();
  corners.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
  g.stroke();
  g.fillStyle = "#ff1744";
  for (const [x, y] of corners) { g.beginPath(); g.arc(x, y, 2 * s, 0, 2 * Math.PI); g.fill(); }
  g.strokeStyle = "#ffd600";
  g.lineWidth = 1.5 * s;
  g.beginPath(); g.arc(corners[0][0], corners[0][1], 5 * s, 0, 2 * Math.PI); g.stroke();
}

$("new-session").addEventListener("submit", (ev) => {
  ev.preventDefault();
  act($("start"), async () => {
    const f = new FormData(ev.target);
    const body = {
      placements: Number(f.get("placements")),
      poses_per_placement: Number(f.get("poses_per_placement")),
      test_poses: Number(f.get("test_poses") || 0),
      confirm_placements: f.get("confirm_placements") === "on",
    };
    const s = await api("POST", "/sessions", body);
    app.sessionView = s; app.progress = null; app.captures = []; app.shownCapture = null;
    await api("POST", "/sessions/" + s.id + "/start");
    await openSession(s.id);
    refreshCell();
  });
});

$("confirm-placement").addEventListener("click", (ev) => act(ev.currentTarget, async () => {
  if (!app.sessionView) return;
  const n = ev.currentTarget.dataset.placement;
  const v = await api("POST", "/sessions/" + app.sessionView.id + "/placements/" + n + "/confirm");
  app.sessionView = v;
  app.progress = v.progress || app.progress;
  renderSession();
}));

for (const action of ["pause", "resume", "abort"]) {
  $(action).addEventListener("click", (ev) => act(ev.currentTarget, async () => {
    if (!app.sessionView) return;
    if (action === "abort" && !confirm("Abort this session? Pictures taken so far are kept.")) return;
    const v = await api("POST", "/sessions/" + app.sessionView.id + "/" + action);
    app.sessionView = v;
    app.progress = v.progress || app.progress;
    renderSession();
    refreshCell();
  }));
}

$("solve").addEventListener("click", (ev) => act(ev.currentTarget, async () => {
  if (!app.sessionView) return;
  const s = await api("POST", "/solves", { session_id: app.sessionView.id, method: "ba" });
  app.solveId = s.id;
  setSolveState("Computing the calibration (job #" + s.id + ")…", "running");
  location.hash = "#results";
  pollSolve(s.id);
}));

// ---------------------------------------------------------------- results

function setSolveState(text, state) {
  $("solve-state").textContent = text;
  $("solve-state").dataset.state = state;
}

async function pollSolve(id) {
  let s;
  try { s = await api("GET", "/solves/" + id, undefined, { quiet: true }); } catch (e) { return; }
  if (s.calibration_id != null) return solveFinished(s.calibration_id);
  if (s.status === "failed") return setSolveState("The calculation failed: " + (s.error || "unknown error"), "failed");
  setTimeout(() => { if (app.solveId === id) pollSolve(id); }, 700);
}

async function solveFinished(calId) {
  if (app.calibration && app.calibration.id === calId && app.solveId == null) return;
  app.solveId = null;
  await loadCalibrations();
  await selectCalibration(calId);
}

async function loadCalibrations() {
  let list;
  try { list = await api("GET", "/calibrations", undefined, { quiet: true }); } catch (e) { return; }
  list.sort((a, b) => b.id - a.id);
  app.calibrations = list;
  const sel = $("calibration-select");
  const keep = sel.value;
  sel.replaceChildren(...list.map((c) => el("option", { value: String(c.id), text: "#" + c.id + " version " + c.version + " (" + c.method + ")" + (c.active ? " — in use" : "") })));
  if (keep && list.some((c) => String(c.id) === keep)) sel.value = keep;
}

async function selectCalibration(id) {
  if (id == null) return;
  $("calibration-select").value = String(id);
  app.calibration = await api("GET", "/calibrations/" + id, undefined, { quiet: true });
  renderResults();
}

$("calibration-select").addEventListener("change", (ev) => selectCalibration(Number(ev.target.value)));

$("activate").addEventListener("click", (ev) => act(ev.currentTarget, async () => {
  if (!app.calibration) return;
  await api("POST", "/calibrations/" + app.calibration.id + "/activate");
  await loadCalibrations();
  await selectCalibration(app.calibration.id);
  refreshCell();
}));

function renderResults() {
  const c = app.calibration;
  setOk($("activate"), !!c && !c.active);
  if (!c) return;
  const cal = c.calibration;
  const n = (cal.report && cal.report.per_image) || [];
  setSolveState("Calibration #" + c.id + " (version " + c.version + ")" + (c.active ? " is in use" : " is ready: check it, then press “Use this calibration”"), c.active ? "active" : "done");
  fillDl($("calibration-summary"), [
    ["Method", c.method],
    ["Picture error (RMS, training)", num(c.rms_px) + " px"],
    ["Pictures used", String(n.filter((i) => i.split === "train").length) + " for calibration, " + n.filter((i) => i.split === "test").length + " for checking"],
    ["Corners rejected", String(cal.residuals.outliers)],
    ["Predicted accuracy at 0.5 m", cal.report && cal.report.predicted_point_in_camera_rms_mm != null ? num(cal.report.predicted_point_in_camera_rms_mm, 2) + " mm (RMS)" : "–"],
    ["Computed", when(c.created_at_ms)],
    ["In use since", c.active ? when(c.activated_at_ms) : "not in use"],
  ]);
  renderParams(c);
  if (!$("page-results").hidden) {
    renderCharts(cal);
    render3d(cal);
  }
}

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

/** ZYX angles (R = Rz(gamma) Ry(beta) Rx(alpha)) of a row-major 4x4, radians. */
function eulerZyx(m) {
  return {
    rx: Math.atan2(m[2][1], m[2][2]),
    ry: Math.asin(Math.max(-1, Math.min(1, -m[2][0]))),
    rz: Math.atan2(m[1][0], m[0][0]),
  };
}

function renderParams(c) {
  const cal = c.calibration;
  const fixed = new Map(cal.fixed.map((f) => [f.name, f.reason]));
  const tb = document.querySelector("#params tbody");
  tb.replaceChildren();
  const group = (title) => tb.append(el("tr", { class: "group" }, el("th", { scope: "rowgroup", colspan: "7", text: title })));
  group("Arm (joint geometry)");
  for (const p of c.parameters) tb.append(paramRow("kinematics", p.name, p.unit, p.nominal, p.calibrated, p.delta, p.std, p.fixed, 4));
  group("Camera lens (intrinsics)");
  for (const [k, v] of Object.entries(cal.intrinsics)) {
    const name = "intrinsics." + k;
    tb.append(paramRow("intrinsics", name, /^[fc]/.test(k) ? "px" : "", null, v, null, cal.std[name], fixed.get(name), /^[fc]/.test(k) ? 2 : 5));
  }
  group("Camera mount on the flange (hand-eye)");
  const he = cal.hand_eye;
  const eul = eulerZyx(he);
  for (const [k, i] of [["tx", 0], ["ty", 1], ["tz", 2]]) {
    const name = "hand_eye." + k;
    const std = cal.std[name];
    tb.append(paramRow("hand_eye", name, "mm", null, he[i][3] * 1e3, null, std == null ? null : std * 1e3, fixed.get(name), 3));
  }
  for (const k of ["rx", "ry", "rz"]) {
    const name = "hand_eye." + k;
    const std = cal.std[name];
    const deg = 180 / Math.PI;
    tb.append(paramRow("hand_eye", name, "deg", null, eul[k] * deg, null, std == null ? null : std * deg, fixed.get(name), 4));
  }
}

function destroyCharts() {
  for (const ch of app.charts) ch.destroy();
  app.charts = [];
}

function chartWidth(div) {
  return Math.max(280, Math.min(div.clientWidth || div.parentElement.clientWidth || 600, 900));
}

function renderCharts(cal) {
  destroyCharts();
  const rows = (cal.report && cal.report.per_image) || [];
  const perDiv = $("per-image-chart");
  const histDiv = $("histogram-chart");
  if (!rows.length || typeof uPlot === "undefined") {
    perDiv.textContent = histDiv.textContent = typeof uPlot === "undefined" ? "charts could not be loaded" : "this calibration has no per-picture errors";
    return;
  }
  perDiv.replaceChildren();
  histDiv.replaceChildren();
  const bars = uPlot.paths.bars({ size: [0.7, 80] });
  const xs = rows.map((_, i) => i);
  const ids = rows.map((r) => r.id);
  const train = rows.map((r) => (r.split === "train" ? r.rms_px : null));
  const test = rows.map((r) => (r.split === "test" ? r.rms_px : null));
  const ymax = Math.max(1e-6, ...rows.map((r) => r.rms_px || 0)) * 1.15;
  app.charts.push(new uPlot({
    width: chartWidth(perDiv), height: 280,
    legend: { show: true },
    cursor: { drag: { x: false, y: false } },
    scales: { x: { time: false, range: [-0.6, rows.length - 0.4] }, y: { range: [0, ymax] } },
    axes: [
      { label: "picture", incrs: [1, 2, 5, 10, 20, 50], values: (u, splits) => splits.map((v) => ids[v] ?? "") },
      { label: "RMS error (px)", size: 60 },
    ],
    series: [
      { label: "picture", value: (u, v) => (v == null ? "–" : ids[v] ?? "") },
      { label: "calibration pictures", fill: "#1f5fd1", stroke: "#1f5fd1", paths: bars, points: { show: false } },
      { label: "check pictures", fill: "#e8890c", stroke: "#e8890c", paths: bars, points: { show: false } },
    ],
  }, [xs, train, test], perDiv));

  const residuals = rows.filter((r) => r.split === "train").flatMap((r) => r.residuals_px);
  const sorted = [...residuals].sort((a, b) => a - b);
  const top = sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(sorted.length * 0.995))] : 1;
  const nb = 24;
  const w = (top || 1e-6) / nb * (nb / (nb - 1));
  const counts = new Array(nb).fill(0);
  for (const r of residuals) counts[Math.min(nb - 1, Math.floor(r / w))]++;
  const centres = counts.map((_, i) => (i + 0.5) * w);
  app.charts.push(new uPlot({
    width: chartWidth(histDiv), height: 280,
    cursor: { drag: { x: false, y: false } },
    scales: { x: { time: false, range: [0, nb * w] }, y: { range: [0, Math.max(...counts) * 1.1 + 1] } },
    axes: [
      { label: "corner error (px)", values: (u, splits) => splits.map((v) => v.toPrecision(2)) },
      { label: "corners", size: 60 },
    ],
    series: [
      { label: "error", value: (u, v) => (v == null ? "–" : v.toPrecision(3) + " px") },
      { label: "corners", fill: "#2b8a3e", stroke: "#2b8a3e", paths: uPlot.paths.bars({ size: [0.95, 100] }), points: { show: false } },
    ],
  }, [centres, counts], histDiv));
  perDiv.dataset.drawn = histDiv.dataset.drawn = "1";
}

window.addEventListener("resize", () => {
  if (!$("page-results").hidden && app.calibration) renderCharts(app.calibration.calibration);
});

// ---------------------------------------------------------------- 3D view (paper Fig. 5)

async function loadThree() {
  if (!app.three) {
    app.three = Promise.all([import("three"), import("/vendor/three/OrbitControls.js")]);
  }
  return app.three;
}

function matrix4(THREE, rows) {
  const m = new THREE.Matrix4();
  m.set(...rows[0], ...rows[1], ...rows[2], ...rows[3]);
  return m;
}

function checkerTexture(THREE, cols, rows) {
  // cols x rows inner corners: (cols + 1) x (rows + 1) squares.
  const px = 16;
  const cv = document.createElement("canvas");
  cv.width = (cols + 1) * px;
  cv.height = (rows + 1) * px;
  const g = cv.getContext("2d");
  for (let j = 0; j <= rows; j++) for (let i = 0; i <= cols; i++) {
    g.fillStyle = (i + j) % 2 ? "#ffffff" : "#222222";
    g.fillRect(i * px, j * px, px, px);
  }
  const t = new THREE.CanvasTexture(cv);
  t.magFilter = THREE.NearestFilter;
  t.colorSpace = THREE.SRGBColorSpace;
  return t;
}

async function render3d(cal) {
  const box = $("view3d");
  const msg = $("view3d-message");
  const rows = (cal.report && cal.report.per_image) || [];
  let THREE, OrbitControls;
  try {
    const [t, oc] = await loadThree();
    THREE = t; OrbitControls = oc.OrbitControls;
  } catch (e) {
    msg.textContent = "The 3D view could not be loaded: " + e.message;
    return;
  }
  if (app.view3d) { app.view3d.dispose(); app.view3d = null; }
  box.replaceChildren();
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    msg.textContent = "The 3D view needs WebGL, which this browser does not offer.";
    return;
  }
  const width = Math.max(300, box.clientWidth || 600);
  const height = Math.round(Math.min(520, Math.max(320, width * 0.6)));
  renderer.setPixelRatio(Math.min(2, window.devicePixelRatio || 1));
  renderer.setSize(width, height);
  renderer.setClearColor(0xf3f5f8);
  box.append(renderer.domElement);
  renderer.domElement.setAttribute("aria-hidden", "true");

  const scene = new THREE.Scene();
  scene.add(new THREE.AmbientLight(0xffffff, 2.5));
  const grid = new THREE.GridHelper(2, 20, 0x9aa3ad, 0xd5dae0);
  grid.rotation.x = Math.PI / 2; // the base frame's z is up
  scene.add(grid);
  scene.add(new THREE.AxesHelper(0.25));
  const base = new THREE.Mesh(new THREE.CylinderGeometry(0.08, 0.1, 0.06, 24), new THREE.MeshBasicMaterial({ color: 0x6c757d }));
  base.rotation.x = Math.PI / 2;
  base.position.z = 0.03;
  scene.add(base);

  const points = [new THREE.Vector3()];
  const board = app.sessionView && app.sessionView.board ? app.sessionView.board : { cols: 7, rows: 5, square_mm: 30 };
  const sq = board.square_mm / 1000;
  const tex = checkerTexture(THREE, board.cols, board.rows);
  cal.boards.forEach((b, i) => {
    const colour = PLACEMENT_COLOURS[i % PLACEMENT_COLOURS.length];
    const g = new THREE.Group();
    const w = (board.cols + 1) * sq, h = (board.rows + 1) * sq;
    const plane = new THREE.Mesh(new THREE.PlaneGeometry(w, h), new THREE.MeshBasicMaterial({ map: tex, side: THREE.DoubleSide }));
    // Inner corners run from (0, 0) to ((cols-1) sq, (rows-1) sq) in the board frame.
    plane.position.set((board.cols - 1) * sq / 2, (board.rows - 1) * sq / 2, 0);
    g.add(plane);
    const edge = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.PlaneGeometry(w * 1.06, h * 1.1)), new THREE.LineBasicMaterial({ color: colour }));
    edge.position.copy(plane.position);
    g.add(edge);
    g.applyMatrix4(matrix4(THREE, b));
    scene.add(g);
    points.push(new THREE.Vector3().setFromMatrixPosition(matrix4(THREE, b)));
  });

  // Camera poses: small frustums looking along the camera's +z.
  const f = 0.045;
  const corners = [[-1, -0.6], [1, -0.6], [1, 0.6], [-1, 0.6]].map(([x, y]) => new THREE.Vector3(x * f * 0.8, y * f * 0.8, f * 1.4));
  const frustum = [];
  for (let i = 0; i < 4; i++) frustum.push(new THREE.Vector3(), corners[i], corners[i], corners[(i + 1) % 4]);
  const frustumGeom = new THREE.BufferGeometry().setFromPoints(frustum);
  for (const r of rows) {
    if (!r.t_base_cam) continue;
    const colour = PLACEMENT_COLOURS[r.placement % PLACEMENT_COLOURS.length];
    const mat = r.split === "test"
      ? new THREE.LineDashedMaterial({ color: colour, dashSize: 0.008, gapSize: 0.006 })
      : new THREE.LineBasicMaterial({ color: colour });
    const l = new THREE.LineSegments(frustumGeom, mat);
    if (r.split === "test") l.computeLineDistances();
    l.applyMatrix4(matrix4(THREE, r.t_base_cam));
    scene.add(l);
    points.push(new THREE.Vector3().setFromMatrixPosition(l.matrix));
  }

  const bounds = new THREE.Box3().setFromPoints(points);
  const centre = bounds.getCenter(new THREE.Vector3());
  const radius = Math.max(0.3, bounds.getSize(new THREE.Vector3()).length() / 2);
  const camera = new THREE.PerspectiveCamera(45, width / height, 0.01, 50);
  camera.up.set(0, 0, 1);
  camera.position.copy(centre).add(new THREE.Vector3(1.6, -1.9, 1.3).multiplyScalar(radius));
  camera.lookAt(centre);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(centre);
  controls.update();
  const draw = () => renderer.render(scene, camera);
  controls.addEventListener("change", draw);
  draw();
  box.dataset.drawn = "1";
  msg.textContent = cal.boards.length + " board positions (coloured outlines), " + rows.length +
    " camera poses (solid: calibration pictures, dashed: check pictures), robot base at the axes (x red, y green, z blue).";
  app.view3d = {
    dispose() { controls.dispose(); renderer.dispose(); tex.dispose(); frustumGeom.dispose(); },
  };
}

// ---------------------------------------------------------------- validation

async function showValidationPage() {
  const has = await feature("validations", "/validations");
  $("validation-unavailable").hidden = has !== false;
  $("validation-form").hidden = has === false;
  document.body.dataset.validations = String(has);
  // On the simulated cell the arm can first go to a view of a chosen board.
  const sel = $("validation-placement");
  const n = app.cell && app.cell.simulated ? app.cell.placements || 0 : 0;
  if (sel.options.length !== n + 1) {
    sel.replaceChildren(new Option("the board the camera sees now", ""));
    for (let i = 0; i < n; i++) sel.add(new Option("position " + (i + 1), String(i)));
  }
}

const FINAL = ["done", "failed", "error", "succeeded", "passed", "aborted"];

$("validation-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  act($("validate"), async () => {
    const mm = Number($("standoff").value);
    $("validation-result").replaceChildren();
    $("validation-state").textContent = "Moving the tool to " + mm + " mm above the board…";
    $("validation-state").dataset.state = "running";
    let v;
    try {
      const body = { standoff_m: mm / 1000 };
      const p = $("validation-placement").value;
      if (p !== "") body.placement = Number(p);
      v = await api("POST", "/validations", body);
    } catch (e) {
      if (e.status === 404 && e.code === "no_route") {
        app.features.validations = false;
        showValidationPage();
        clearError();
      }
      $("validation-state").textContent = "";
      throw e;
    }
    const deadline = Date.now() + 120000;
    while (!FINAL.includes(v.status) && !v.result && Date.now() < deadline) {
      await new Promise((r) => setTimeout(r, 500));
      v = await api("GET", "/validations/" + v.id, undefined, { quiet: true });
    }
    renderValidation(v);
  });
});

function renderValidation(v) {
  const r = v.result || {};
  const cam = r.camera || {};
  const truth = r.truth || {};
  const st = $("validation-state");
  st.dataset.state = v.status || "";
  st.textContent = "Validation #" + v.id + ": " + (v.status || "?") + (r.error ? " — " + r.error : "");
  const rows = [
    ["Tool distance from the board's normal line (camera)", cam.from_normal_mm != null ? num(cam.from_normal_mm, 2) + " mm" : "not measured"],
    ["Tool distance from the target point (camera)", cam.from_target_mm != null ? num(cam.from_target_mm, 2) + " mm" : "not measured"],
  ];
  if (truth.from_normal_mm != null) rows.push(["Simulated truth: distance from the normal line", num(truth.from_normal_mm, 2) + " mm"]);
  if (truth.from_target_mm != null) rows.push(["Simulated truth: distance from the target", num(truth.from_target_mm, 2) + " mm"]);
  if (r.pass_mm != null) rows.push(["Pass when within", num(r.pass_mm, 2) + " mm of the line"]);
  fillDl($("validation-result"), rows);
  $("validation-picture").hidden = true;
}

// ---------------------------------------------------------------- schedules

async function showSchedulesPage() {
  const has = await feature("schedules", "/schedules");
  $("schedules-unavailable").hidden = has !== false;
  $("schedule-form").hidden = has === false;
  $("schedule-add-h").hidden = has === false;
  document.querySelector("#schedules").hidden = has === false;
  document.body.dataset.schedules = String(has);
  if (has) loadSchedules();
}

async function loadSchedules() {
  let list;
  try { list = await api("GET", "/schedules", undefined, { quiet: true }); } catch (e) { return; }
  const tb = document.querySelector("#schedules tbody");
  tb.replaceChildren(...(Array.isArray(list) ? list : []).map((s) => el("tr", { "data-id": String(s.id) },
    el("th", { scope: "row", text: s.name }),
    el("td", { text: s.cron }),
    el("td", { text: s.method }),
    el("td", { text: s.enabled ? "yes" : "no" }),
    el("td", { text: describeRun(s.last_run) || "not run yet" }))));
  if (!list.length) tb.append(el("tr", {}, el("td", { colspan: "5", text: "No schedules yet." })));
}

$("schedule-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  act($("schedule-add"), async () => {
    const f = new FormData(ev.target);
    const body = { name: f.get("name"), cron: f.get("cron"), method: f.get("method"), enabled: f.get("enabled") === "on" };
    try {
      const s = await api("POST", "/schedules", body);
      $("schedule-message").textContent = "Added schedule #" + s.id + " (" + s.name + ").";
    } catch (e) {
      if (e.status === 404 && e.code === "no_route") { app.features.schedules = false; showSchedulesPage(); clearError(); }
      throw e;
    }
    await loadSchedules();
    refreshDrift();
  });
});

// ---------------------------------------------------------------- events

function connectEvents() {
  if (app.source) app.source.close();
  const q = app.token ? "?access_token=" + encodeURIComponent(app.token) : "";
  const source = new EventSource("/api/v1/events" + q);
  app.source = source;
  source.addEventListener("session", async (e) => {
    const ev = JSON.parse(e.data);
    if (!app.sessionView || ev.session > app.sessionView.id) {
      await openSession(ev.session).catch(() => {});
    }
    if (!app.sessionView || ev.session !== app.sessionView.id) return;
    const before = app.progress;
    app.progress = ev;
    if (!before || before.last_capture !== ev.last_capture || before.captured !== ev.captured) await loadCaptures().catch(() => {});
    else renderSession();
    if (ev.state !== "running" || (before && before.state !== ev.state)) {
      app.sessionView = await api("GET", "/sessions/" + ev.session, undefined, { quiet: true }).catch(() => app.sessionView);
      renderSession();
      refreshCell();
    }
  });
  source.addEventListener("solve", (e) => {
    const ev = JSON.parse(e.data);
    if (ev.status === "failed") setSolveState("The calculation failed: " + (ev.error || "unknown error"), "failed");
    else if (ev.calibration != null) solveFinished(ev.calibration);
    else setSolveState("Computing the calibration (job #" + ev.solve + ")" + (ev.iteration != null ? ", step " + ev.iteration : "") + "…", "running");
  });
  source.addEventListener("robot", () => { refreshSession(); refreshCell(); });
}

// ---------------------------------------------------------------- start

async function loadAll() {
  await Promise.all([
    refreshCell(),
    loadLatestSession().catch(() => {}),
    loadCalibrations().then(() => {
      const first = app.calibrations[0];
      if (first && !app.calibration) return selectCalibration(first.id);
    }),
  ]);
}

async function start() {
  for (const b of document.querySelectorAll("button")) if (!b.dataset.ok) b.dataset.ok = "1";
  renderSession();
  const me = await checkSignIn();
  if (!me) {
    $("signin-message").textContent = app.token ? "Your saved token was not accepted; sign in again." : "";
    location.hash = "#signin";
    showPage();
    return;
  }
  if (currentPage() === "signin") location.hash = "#cell";
  showPage();
  connectEvents();
  await loadAll();
  document.body.dataset.ready = "1";
}

setInterval(() => { if (!document.hidden && currentPage() === "cell") refreshCell(); }, 5000);
start();
