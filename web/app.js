// armcal dashboard: plain JS, no build step. Talks only to /api/v1.
"use strict";
const $ = (id) => document.getElementById(id);
const tokenInput = $("token");
tokenInput.value = localStorage.getItem("armcal-token") || "";
tokenInput.addEventListener("change", () => {
  localStorage.setItem("armcal-token", tokenInput.value.trim());
  connectEvents();
  refreshCell();
});

let sessionId = null;
let calibrationId = null;
let shownCaptures = -1;

function headers(json) {
  const h = {};
  const t = tokenInput.value.trim();
  if (t) h["Authorization"] = "Bearer " + t;
  if (json) h["Content-Type"] = "application/json";
  return h;
}

async function api(method, path, body) {
  const r = await fetch("/api/v1" + path, {
    method, headers: headers(body !== undefined),
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = await r.json().catch(() => null);
  if (!r.ok) {
    const msg = data && data.message ? data.message : r.status + " " + r.statusText;
    $("error").textContent = msg;
    throw new Error(msg);
  }
  $("error").textContent = "";
  return data;
}

function row(dl, k, v) {
  const dt = document.createElement("dt"); dt.textContent = k;
  const dd = document.createElement("dd"); dd.textContent = v;
  dl.append(dt, dd);
}

async function refreshCell() {
  try {
    const c = await api("GET", "/cell");
    const dl = $("cell"); dl.replaceChildren();
    row(dl, "Robot", c.robot + (c.simulated ? " (simulated)" : ""));
    const st = c.robot_status.Ok || c.robot_status.ok || c.robot_status;
    row(dl, "Mode", st && st.mode ? JSON.stringify(st.mode) + ", safety " + JSON.stringify(st.safety) : JSON.stringify(c.robot_status));
    row(dl, "Camera", c.camera.width + "×" + c.camera.height + " " + c.camera.format);
    row(dl, "Placements", c.placements == null ? "–" : String(c.placements));
    row(dl, "Arm owner", c.motion_owner == null ? "free" : "session " + c.motion_owner);
    const a = c.active_calibration;
    row(dl, "Active calibration", a ? "#" + a.id + " v" + a.version + " " + a.method + ", RMS " + a.rms_px.toFixed(3) + " px" : "none");
  } catch (e) { /* shown in #error */ }
}

function showProgress(p) {
  if (!p || p.session !== sessionId) return;
  $("session-state").textContent = p.state + (p.current ? " — capturing " + p.current : "") + (p.message ? " — " + p.message : "");
  $("session-progress").max = Math.max(p.total, 1);
  $("session-progress").value = p.captured + p.skipped.length;
  const ul = $("skipped"); ul.replaceChildren();
  for (const s of p.skipped) {
    const li = document.createElement("li"); li.textContent = "skipped " + s.key + ": " + s.reason; ul.append(li);
  }
  if (p.captured !== shownCaptures) { shownCaptures = p.captured; refreshCaptures(); }
}

async function refreshSession() {
  if (sessionId == null) return;
  const s = await api("GET", "/sessions/" + sessionId);
  $("session-id").textContent = "#" + s.id + " " + s.name;
  if (s.progress) showProgress(s.progress); else $("session-state").textContent = s.state;
}

async function showImage(capture) {
  const r = await fetch(capture.image_url, { headers: headers(false) });
  if (!r.ok) return;
  const url = URL.createObjectURL(await r.blob());
  const img = $("latest");
  if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
  img.src = url;
  $("latest-caption").textContent = capture.key + (capture.detection && capture.detection.found ? " — board found" : " — no board");
}

async function refreshCaptures() {
  if (sessionId == null) return;
  const caps = await api("GET", "/sessions/" + sessionId + "/captures");
  const ol = $("captures"); ol.replaceChildren();
  for (const c of caps) {
    const li = document.createElement("li");
    const found = c.detection && c.detection.found;
    li.className = found ? "found" : "missing";
    li.textContent = c.key + " (" + c.split + ") " + (found ? "✓ board" : "✗ no board");
    ol.append(li);
  }
  if (caps.length) showImage(caps[caps.length - 1]);
}

$("new-session").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const body = {
    placements: Number(f.get("placements")),
    poses_per_placement: Number(f.get("poses_per_placement")),
    test_poses: Number(f.get("test_poses") || 0),
  };
  const s = await api("POST", "/sessions", body);
  sessionId = s.id; shownCaptures = -1;
  await api("POST", "/sessions/" + s.id + "/start");
  refreshSession(); refreshCell();
});

for (const action of ["pause", "resume", "abort"]) {
  $(action).addEventListener("click", async () => {
    if (sessionId == null) return;
    await api("POST", "/sessions/" + sessionId + "/" + action);
    refreshSession(); refreshCell();
  });
}

$("stop").addEventListener("click", async () => {
  await api("POST", "/robot/stop");
  refreshSession(); refreshCell();
});

$("solve").addEventListener("click", async () => {
  if (sessionId == null) return;
  const s = await api("POST", "/solves", { session_id: sessionId, method: "ba" });
  $("solve-state").textContent = "solve #" + s.id + ": " + s.status;
  pollSolve(s.id);
});

async function pollSolve(id) {
  const s = await api("GET", "/solves/" + id);
  $("solve-state").textContent = "solve #" + id + ": " + s.status + (s.error ? " — " + s.error : "");
  if (s.calibration_id != null) return showCalibration(s.calibration_id);
  if (s.status === "queued" || s.status === "running" || s.status === "done") setTimeout(() => pollSolve(id), 500);
}

function fmt(v) { return v == null ? "–" : v.toFixed(4); }

async function showCalibration(id) {
  const c = await api("GET", "/calibrations/" + id);
  calibrationId = id;
  $("solve-state").textContent = "calibration #" + id + " v" + c.version + " (" + c.method + "): RMS " + c.rms_px.toFixed(3) + " px" + (c.active ? ", active" : "");
  $("activate").disabled = c.active;
  const tb = document.querySelector("#params tbody"); tb.replaceChildren();
  for (const p of c.parameters) {
    const tr = document.createElement("tr");
    for (const v of [p.name + " [" + p.unit + "]", fmt(p.nominal), fmt(p.calibrated), fmt(p.delta), fmt(p.std), p.fixed ? "fixed: " + p.fixed : "free"]) {
      const td = document.createElement("td"); td.textContent = v; tr.append(td);
    }
    tb.append(tr);
  }
}

$("activate").addEventListener("click", async () => {
  if (calibrationId == null) return;
  await api("POST", "/calibrations/" + calibrationId + "/activate");
  showCalibration(calibrationId); refreshCell();
});

let source = null;
function connectEvents() {
  if (source) source.close();
  const t = tokenInput.value.trim();
  source = new EventSource("/api/v1/events" + (t ? "?access_token=" + encodeURIComponent(t) : ""));
  source.addEventListener("session", (e) => {
    const ev = JSON.parse(e.data);
    if (sessionId == null) sessionId = ev.session;
    showProgress(ev);
    if (ev.state !== "running") refreshCell();
  });
  source.addEventListener("solve", (e) => {
    const ev = JSON.parse(e.data);
    $("solve-state").textContent = "solve #" + ev.solve + ": " + ev.status + (ev.iteration != null ? " (iteration " + ev.iteration + ")" : "") + (ev.error ? " — " + ev.error : "");
    if (ev.calibration != null) showCalibration(ev.calibration);
  });
  source.addEventListener("robot", () => { refreshSession(); refreshCell(); });
}

connectEvents();
refreshCell();
setInterval(refreshCell, 5000);
