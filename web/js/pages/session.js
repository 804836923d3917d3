// @ts-check
// The shown session on the "New session" page: its state in words, the buttons it
// allows, the board-placement prompt, progress per board position and per pose, and
// the latest picture with its detected corners drawn over it. Before the first capture
// the picture box says so instead of showing an empty image.

import * as api from "../api.js";
import { store } from "../state.js";
import { act, button, byId, el, placementName, setOk } from "../view.js";
import { refreshCell } from "./cell.js";
import { showSessionView } from "./sessions.js";

/** @typedef {import("../types.js").SessionState} SessionState */
/** @typedef {import("../types.js").CaptureView} CaptureView */
/** @typedef {import("../state.js").State} State */
/** @typedef {import("../view.js").Kind} Kind */

/**
 * The session's state as shown: the stored one, except `pausing`, the dashboard's own
 * name for a session stored `paused` whose runner still reports `running` (it finishes
 * its current picture first; resuming before it has stopped would race with that
 * picture), and the runner's final state before the stored one has been re-read.
 * @typedef {SessionState | "pausing"} ShownState
 */

/** @type {Record<ShownState, string>} */
const STATE_WORDS = {
  created: "Ready to start",
  running: "Taking pictures",
  pausing: "Pausing after the current picture…",
  paused: "Paused",
  done: "Finished",
  aborted: "Aborted",
  failed: "Failed",
};

/** @type {SessionState[]} */
const FINAL = ["done", "failed", "aborted"];

/** @param {State} s @returns {ShownState | null} */
export function shownState(s) {
  const stored = s.session && s.session.state;
  const runner = s.progress && s.progress.state;
  if (stored === "paused" && runner === "running") return "pausing";
  if (stored === "running" && runner && FINAL.includes(runner)) return runner;
  return stored || runner || null;
}

/** Capture keys are `p{placement}-{index}`. @param {string | null | undefined} key */
function parseKey(key) {
  const m = /^p(\d+)-(\d+)$/.exec(key || "");
  return m ? { placement: Number(m[1]), index: Number(m[2]) } : null;
}

/** @param {State} s */
function render(s) {
  const state = shownState(s);
  const stateEl = byId("session-state");
  stateEl.dataset.state = state || "";
  setOk(button("pause"), state === "running");
  setOk(button("resume"), state === "paused");
  setOk(button("abort"), state === "running" || state === "pausing" || state === "paused" || state === "created");
  setOk(button("solve"), (state === "done" || state === "paused" || state === "aborted") && s.captures.length >= 2);
  setOk(button("start"), !(state === "running" || state === "pausing" || state === "paused"));
  const session = s.session;
  if (!session || !state) {
    stateEl.textContent = "no session yet";
    byId("placement-prompt").hidden = true;
    return;
  }
  byId("session-id").textContent = "#" + session.id + " " + session.name;
  const plan = session.parameters && session.parameters.placements ? session.parameters : null;
  const per = plan ? plan.poses_per_placement + plan.test_poses : 0;
  const total = plan ? plan.placements * per : 0;
  const p = s.progress;
  const skipped = new Map(((p && p.skipped) || []).map((k) => [k.key, k.reason]));
  const byKey = new Map(s.captures.map((c) => [c.key, c]));
  const current = p && p.current;
  const cur = parseKey(current);
  let words = STATE_WORDS[state];
  if (state === "running" && cur) words += " at board " + placementName(cur.placement) + ", picture " + (cur.index + 1) + " of " + per;
  if (state === "done") words += ": " + s.captures.length + " pictures" + (skipped.size ? ", " + skipped.size + " skipped" : "");
  if (p && p.message) words += " — " + p.message;
  stateEl.textContent = words;

  // The technician's prompt: place the board, then confirm.
  const waiting = p != null && p.awaiting_placement != null && state === "running";
  byId("placement-prompt").hidden = !waiting;
  if (p && waiting && p.awaiting_placement != null) {
    byId("placement-prompt-text").textContent =
      "Place the board at position " + (p.awaiting_placement + 1) + " so the camera can see it, then press the button.";
    button("confirm-placement").dataset.placement = String(p.awaiting_placement);
  }
  const progress = byId("session-progress", HTMLProgressElement);
  progress.max = Math.max(total, 1);
  progress.value = Math.min(s.captures.length + skipped.size, total);
  progress.setAttribute("aria-valuetext", s.captures.length + " of " + total + " pictures");

  const ul = byId("placement-progress");
  const tbody = byId("pose-table", HTMLTableElement).tBodies[0];
  /** @type {HTMLElement[]} */
  const items = [];
  /** @type {HTMLElement[]} */
  const poses = [];
  for (let placement = 0; plan && placement < plan.placements; placement++) {
    let got = 0, skip = 0;
    for (let i = 0; i < per; i++) {
      const key = "p" + placement + "-" + i;
      const c = byKey.get(key);
      if (c) got++;
      if (skipped.has(key)) skip++;
      /** @type {[string, Kind]} */
      const [status, kind] =
        c && c.detection && c.detection.found ? ["captured, board found", "ok"]
        : c ? ["captured, no board found (not used)", "warn"]
        : skipped.has(key) ? ["skipped: " + skipped.get(key), "bad"]
        : key === current ? ["taking it now…", "now"]
        : ["waiting", "idle"];
      poses.push(el("tr", { "data-kind": kind, "data-key": key },
        el("td", { text: key }),
        el("td", { text: plan && i < plan.poses_per_placement ? "calibration" : "check" }),
        el("td", { text: status })));
    }
    const done = got + skip === per;
    const here = cur != null && cur.placement === placement && state === "running";
    items.push(el("li", { "data-kind": done ? "ok" : here ? "now" : "idle" },
      el("strong", { text: "Board " + placementName(placement) + ": " }),
      el("span", { text: got + " of " + per + " pictures" + (skip ? ", " + skip + " skipped" : "") + (done ? " — done" : here ? " — working here now" : "") })));
  }
  ul.replaceChildren(...items);
  tbody.replaceChildren(...poses);
}

// ---------------------------------------------------------------- the latest picture

/** The capture shown (or being loaded), and its object URL. */
let shown = /** @type {{id: number, url: string} | null} */ (null);

/** @param {CaptureView[]} captures */
function renderPicture(captures) {
  const last = captures[captures.length - 1];
  if (!last) {
    showPlaceholder();
    return;
  }
  if (!shown || shown.id !== last.id) showCapture(last);
}

/** No capture yet: no image element is shown and nothing is requested. */
function showPlaceholder() {
  if (shown && shown.url) URL.revokeObjectURL(shown.url);
  shown = null;
  const img = byId("latest", HTMLImageElement);
  img.hidden = true;
  img.removeAttribute("src");
  const overlay = byId("overlay", HTMLCanvasElement);
  overlay.hidden = true;
  overlay.dataset.corners = "0";
  byId("latest-placeholder").hidden = false;
  byId("latest-caption").textContent = "no picture yet";
}

/** @param {CaptureView} c */
async function showCapture(c) {
  const loading = { id: c.id, url: "" };
  shown = loading;
  let url;
  try {
    url = await api.imageObjectUrl(c.image_url);
  } catch {
    if (shown === loading) shown = null; // tried again with the next capture
    return;
  }
  if (shown !== loading) {
    URL.revokeObjectURL(url); // a newer capture (or none) took its place meanwhile
    return;
  }
  const img = byId("latest", HTMLImageElement);
  const old = img.getAttribute("src");
  img.addEventListener("load", () => {
    if (old && old.startsWith("blob:")) URL.revokeObjectURL(old);
    if (shown !== loading) return;
    byId("latest-placeholder").hidden = true;
    img.hidden = false;
    byId("overlay").hidden = false;
    drawOverlay(img, c);
  }, { once: true });
  loading.url = url;
  img.src = url;
  const found = c.detection && c.detection.found;
  byId("latest-caption").textContent = "Picture " + c.key + " (board " + placementName(c.placement) + "): " +
    (found && c.detection && c.detection.corners ? "board found, " + c.detection.corners.length + " corners marked" : "no board found");
}

/** Detected corners over the picture, in detection order (first corner ringed). @param {HTMLImageElement} img @param {CaptureView} c */
function drawOverlay(img, c) {
  const cv = byId("overlay", HTMLCanvasElement);
  cv.width = img.naturalWidth;
  cv.height = img.naturalHeight;
  const g = cv.getContext("2d");
  const corners = (c.detection && c.detection.found && c.detection.corners) || [];
  cv.dataset.corners = String(corners.length);
  if (!g) return;
  g.clearRect(0, 0, cv.width, cv.height);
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

// ---------------------------------------------------------------- controls

export function init() {
  store.subscribe(render, ["session", "progress", "captures", "me"]);
  store.subscribe(({ captures }) => renderPicture(captures), ["captures"]);
  showPlaceholder();
  render(store.get());

  const confirm = button("confirm-placement");
  confirm.addEventListener("click", () => act(confirm, async () => {
    const s = store.get().session;
    if (!s) return;
    showSessionView(await api.confirmPlacement(s.id, Number(confirm.dataset.placement)));
  }));
  for (const action of /** @type {const} */ (["pause", "resume", "abort"])) {
    const b = button(action);
    b.addEventListener("click", () => act(b, async () => {
      const s = store.get().session;
      if (!s) return;
      if (action === "abort" && !window.confirm("Abort this session? Pictures taken so far are kept.")) return;
      showSessionView(await api.controlSession(s.id, action));
      refreshCell();
    }));
  }
}
