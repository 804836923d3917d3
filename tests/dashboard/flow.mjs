// Drives the armcal dashboard in headless Chromium (run by tests/daemon/dashboard.rs):
// sign in (a viewer first: controls disabled; then an admin), run a small capture
// session with pause and resume, compute the calibration, check that the charts, the
// 3D view and the corner overlay really drew pixels and that the model check shows the
// verdict and the noise levels in words (for this solve, whose arm pose error the cell
// estimates, and for the calibrations stored beforehand: one with exact poses, one
// from before the check), activate it, then validation and schedules when the server
// has those routes. Throughout: the security headers are on
// the page and the API's answers, the Content-Security-Policy is enforced and nothing
// of the dashboard or the API docs violates it, no request answers 404 (no broken
// picture before the first capture), and the solve is followed by events, not polled.
// Screenshots go to $ARTIFACTS.
//
// Environment: BASE_URL (http://127.0.0.1:PORT), ARTIFACTS (directory), CHROMIUM
// (default /usr/bin/chromium), ARMCAL_ADMIN_TOKEN and ARMCAL_VIEWER_TOKEN (unset: the
// server runs with --no-auth), ARMCAL_EXACT_CALIBRATION and ARMCAL_OLD_CALIBRATION (ids
// of the stored calibrations solved with exact poses and without a model check; unset:
// those checks are skipped). Exit code 0 = every step passed.
import { chromium } from "playwright-core";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";

const BASE = process.env.BASE_URL;
const ARTIFACTS = process.env.ARTIFACTS || "dashboard-artifacts";
const CHROMIUM = process.env.CHROMIUM || "/usr/bin/chromium";
const ADMIN = process.env.ARMCAL_ADMIN_TOKEN || "";
const VIEWER = process.env.ARMCAL_VIEWER_TOKEN || "";
const EXACT_CALIBRATION = process.env.ARMCAL_EXACT_CALIBRATION || "";
const OLD_CALIBRATION = process.env.ARMCAL_OLD_CALIBRATION || "";
if (!BASE) { console.error("BASE_URL is not set"); process.exit(2); }
fs.mkdirSync(ARTIFACTS, { recursive: true });

const t0 = Date.now();
const log = (...a) => console.log(`[${((Date.now() - t0) / 1000).toFixed(1)}s]`, ...a);
function check(cond, msg) { if (!cond) throw new Error("check failed: " + msg); }

const userData = fs.mkdtempSync(path.join(os.tmpdir(), "armcal-chromium-"));
const context = await chromium.launchPersistentContext(userData, {
  executablePath: CHROMIUM,
  headless: true,
  viewport: { width: 1280, height: 900 },
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
const page = context.pages()[0] || await context.newPage();
page.setDefaultTimeout(30000);
const pageErrors = [];
page.on("pageerror", (e) => pageErrors.push(e.message));
// Content-Security-Policy violations, as the page's `securitypolicyviolation` events
// and as the console messages Chromium writes for them.
const violations = [];
const cspConsole = [];
await page.exposeFunction("armcalCspViolation", (v) => violations.push(v));
await page.addInitScript(() => {
  document.addEventListener("securitypolicyviolation", (e) => {
    window.armcalCspViolation({ directive: e.violatedDirective, blocked: e.blockedURI, source: e.sourceFile, line: e.lineNumber, sample: e.sample });
  });
});
// 401s before signing in are expected; other errors are logged.
page.on("console", (m) => {
  if (/Content[- ]Security[- ]Policy/i.test(m.text())) cspConsole.push(m.text());
  else if (m.type() === "error" && !/status of 401/.test(m.text())) log("browser console error:", m.text());
});
// Every 404 (a missing picture, favicon or route) and every request of a capture or a
// solve, to check what the page asked for and when.
const notFound = [];
const captureRequests = [];
const solveRequests = [];
page.on("response", (r) => { if (r.status() === 404) notFound.push(r.request().method() + " " + r.url()); });
page.on("request", (r) => {
  const u = new URL(r.url());
  if (u.pathname.startsWith("/api/v1/captures/")) captureRequests.push(u.pathname);
  if (r.method() === "GET" && /^\/api\/v1\/solves\/\d+$/.test(u.pathname)) solveRequests.push(u.pathname);
});
page.on("dialog", (d) => d.accept());

let shot = 0;
async function screenshot(name) {
  shot += 1;
  const file = path.join(ARTIFACTS, String(shot).padStart(2, "0") + "-" + name + ".png");
  await page.screenshot({ path: file, fullPage: true });
  log("screenshot", file);
}

/** Counts pixels of a canvas (WebGL ones are copied to a 2D canvas first). */
async function canvasPixels(selector, { rgb = null, tol = 40, background = null } = {}) {
  return page.$eval(selector, (cv, o) => {
    const c = document.createElement("canvas");
    c.width = cv.width; c.height = cv.height;
    const g = c.getContext("2d");
    g.drawImage(cv, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (d[i + 3] === 0) continue;
      const px = [d[i], d[i + 1], d[i + 2]];
      if (o.rgb) { if (px.every((v, k) => Math.abs(v - o.rgb[k]) <= o.tol)) n++; }
      else if (o.background) { if (px.some((v, k) => Math.abs(v - o.background[k]) > o.tol)) n++; }
      else n++;
    }
    return { count: n, total: c.width * c.height, dataUrlLength: cv.toDataURL().length };
  }, { rgb, tol, background });
}

async function apiStatus(p) {
  return page.evaluate(async ({ p, token }) => {
    const r = await fetch("/api/v1" + p, { headers: token ? { Authorization: "Bearer " + token } : {} });
    const body = await r.json().catch(() => ({}));
    return { status: r.status, error: body.error };
  }, { p, token: ADMIN });
}

/** The security headers every answer carries (`what` names the answer in messages). */
function checkSecurityHeaders(headers, what) {
  const csp = headers["content-security-policy"] || "";
  for (const directive of ["default-src 'self'", "script-src 'self'", "style-src 'self'", "img-src 'self' data: blob:",
    "connect-src 'self'", "frame-ancestors 'none'", "base-uri 'none'", "form-action 'self'"]) {
    check(csp.split(";").some((d) => d.trim().startsWith(directive)), `${what}: the policy has ${directive} (${csp})`);
  }
  check(!/unsafe-|\*/.test(csp), `${what}: the policy allows no unsafe source or wildcard (${csp})`);
  check(headers["x-frame-options"] === "DENY", `${what}: X-Frame-Options DENY (${headers["x-frame-options"]})`);
  check(headers["x-content-type-options"] === "nosniff", `${what}: X-Content-Type-Options nosniff`);
}

/** The session page shows a placeholder, not a broken picture, before the first capture. */
async function checkNoCapturePlaceholder(what) {
  const p = await page.evaluate(() => {
    const visible = (e) => !!e && e.offsetParent !== null;
    const broken = [...document.querySelectorAll("#page-session img")].filter((i) => visible(i) && (!i.complete || i.naturalWidth === 0));
    return {
      placeholder: visible(document.getElementById("latest-placeholder")) ? document.getElementById("latest-placeholder").textContent : null,
      picture: visible(document.getElementById("latest")),
      src: document.getElementById("latest").getAttribute("src"),
      broken: broken.length,
    };
  });
  check(p.placeholder && /No capture yet/.test(p.placeholder), `${what}: the picture box says no capture yet (${JSON.stringify(p)})`);
  check(!p.picture && !p.src && p.broken === 0, `${what}: no picture element is shown or loading (${JSON.stringify(p)})`);
}

async function apiJson(p) {
  return page.evaluate(async ({ p, token }) => {
    const r = await fetch("/api/v1" + p, { headers: token ? { Authorization: "Bearer " + token } : {} });
    return r.json();
  }, { p, token: ADMIN });
}

/** What the results page's model check section shows. */
async function modelCheckShown() {
  return page.evaluate(() => {
    const items = (id) => [...document.querySelectorAll("#" + id + " li")].map((li) => li.textContent);
    const badge = document.getElementById("model-check-verdict");
    return {
      badge: badge.textContent,
      kind: badge.dataset.kind,
      verdict: badge.dataset.verdict || null,
      meaning: document.getElementById("model-check-meaning").textContent,
      noise: items("model-check-noise"),
      reasons: items("model-check-reasons"),
      outliersMessage: document.getElementById("pose-outliers-message").textContent,
      outliers: [...document.querySelectorAll("#pose-outliers tbody tr")].map((r) => [...r.cells].map((c) => c.textContent)),
      outliersShown: !document.getElementById("pose-outliers-box").hidden,
    };
  });
}

const BADGES = { good: ["Good", "ok"], check: ["Check", "warn"], poor: ["Poor", "bad"] };

/** The section shows calibration `id`'s verdict as its badge, its reasons and pose outliers. */
async function checkModelCheck(id, what) {
  const d = await apiJson("/calibrations/" + id);
  const mc = d.calibration.model_check;
  const shown = await modelCheckShown();
  const json = JSON.stringify(shown);
  check(BADGES[d.verdict], `${what}: the API gives a verdict (${d.verdict})`);
  check(shown.verdict === d.verdict && shown.badge === BADGES[d.verdict][0] && shown.kind === BADGES[d.verdict][1],
    `${what}: the badge shows the verdict ${d.verdict} (${json})`);
  check(shown.reasons.length === mc.reasons.length && shown.reasons.every((r, i) => r === mc.reasons[i]), `${what}: the reasons are listed (${json})`);
  check(shown.outliers.length === mc.pose_outliers.length && shown.outliersShown === (mc.pose_outliers.length > 0),
    `${what}: one row per pose outlier (${json})`);
  mc.pose_outliers.forEach((p, i) => check(shown.outliers[i][0] === p.capture && shown.outliers[i][2] === (p.left_out ? "left out" : "kept"),
    `${what}: outlier ${p.capture} is named with whether it was left out (${json})`));
  check(shown.noise.some((t) => /^Corner noise about \d+(\.\d+)? px/.test(t)), `${what}: the corner noise in words (${json})`);
  return shown;
}

/** Shows calibration `id` on the results page, through the chooser. */
async function showCalibration(id) {
  await page.locator("#calibration-select").selectOption(String(id));
  await page.waitForFunction((id) => new RegExp("^Calibration #" + id + " ").test(document.getElementById("solve-state").textContent), String(id));
}

async function signIn(token, role) {
  await page.goto(BASE + "/#signin");
  await page.getByLabel("Access token", { exact: true }).fill(token);
  await page.locator("#signin-form").getByRole("button", { name: "Sign in" }).click();
  await page.waitForSelector(`body[data-role="${role}"]`);
  await page.waitForSelector("body[data-ready='1']");
}

async function main() {
  // --- sign-in and roles
  const first = await page.goto(BASE + "/");
  checkSecurityHeaders(first.headers(), "the dashboard page");
  const api = await page.evaluate(async () => {
    const r = await fetch("/api/v1/health");
    return Object.fromEntries(r.headers.entries());
  });
  checkSecurityHeaders(api, "an API answer");
  log("security headers on the page and on an API answer");
  // The policy is enforced, and the two ways of noticing a violation work: an inline
  // script put into the page is refused and reported.
  await page.waitForSelector("body[data-ready='1'], #page-signin:not([hidden])");
  const ran = await page.evaluate(() => {
    const s = document.createElement("script");
    s.textContent = "window.armcalInlineRan = true;";
    document.body.append(s);
    return window.armcalInlineRan === true;
  });
  check(!ran, "an injected inline script does not run");
  for (let i = 0; i < 50 && !(violations.length && cspConsole.length); i++) await new Promise((r) => setTimeout(r, 100));
  check(violations.some((v) => /script-src/.test(v.directive)), "the injected script is reported as a violation: " + JSON.stringify(violations));
  check(cspConsole.length > 0, "Chromium writes the violation to the console");
  violations.length = 0;
  cspConsole.length = 0;
  log("the Content-Security-Policy is enforced and its violations are noticed");

  if (ADMIN) {
    await page.waitForSelector("#page-signin:not([hidden])");
    log("sign-in page shown for a browser without a token");
    await page.getByLabel("Access token", { exact: true }).fill("not-a-token");
    await page.locator("#signin-form").getByRole("button", { name: "Sign in" }).click();
    await page.waitForFunction(() => /not accepted/.test(document.getElementById("signin-message").textContent));
    log("a wrong token is refused");
    await screenshot("signin-refused");
    if (VIEWER) {
      await signIn(VIEWER, "viewer");
      for (const id of ["stop", "start", "activate", "pause", "validate", "schedule-add"]) {
        check(await page.$eval("#" + id, (b) => b.disabled), `#${id} is disabled for a viewer`);
      }
      check(await page.isVisible("#stop"), "the stop button is visible");
      log("viewer: stop, start, activate, pause, validate, add schedule are disabled");
      await screenshot("viewer-cell");
      await page.getByRole("button", { name: "Sign out" }).click();
      await page.waitForSelector("#page-signin:not([hidden])");
    }
    await signIn(ADMIN, "admin");
  } else {
    log("server runs with --no-auth: no sign-in step");
    await page.waitForSelector("body[data-ready='1']");
  }

  // --- accessibility basics
  const unlabelled = await page.evaluate(() => {
    const bad = [];
    for (const e of document.querySelectorAll("input, select, textarea")) {
      if (!(e.labels && e.labels.length) && !e.getAttribute("aria-label")) bad.push(e.id || e.name);
    }
    for (const b of document.querySelectorAll("button")) {
      if (!(b.textContent.trim() || b.getAttribute("aria-label"))) bad.push(b.id || "button");
    }
    return bad;
  });
  check(unlabelled.length === 0, "every control has a label: " + unlabelled.join(", "));
  const small = await page.evaluate(() => [...document.querySelectorAll("button, nav a")]
    .filter((b) => b.offsetParent !== null)
    .filter((b) => { const r = b.getBoundingClientRect(); return r.height < 48 || r.width < 48; })
    .map((b) => b.id || b.textContent.trim()));
  check(small.length === 0, "visible buttons and tabs are at least 48 px: " + small.join(", "));
  await page.focus("nav a[data-page='session']");
  await page.keyboard.press("Tab");
  check(await page.evaluate(() => document.activeElement.matches("nav a[data-page='results']")), "Tab moves along the tabs");
  const outline = await page.evaluate(() => getComputedStyle(document.activeElement).outlineStyle);
  check(outline !== "none", "the focused tab shows a focus outline");
  log("labels, target sizes and keyboard focus ok");

  // --- cell
  await page.keyboard.press("Shift+Tab");
  await page.keyboard.press("Shift+Tab");
  await page.keyboard.press("Enter"); // the Cell tab, by keyboard
  await page.waitForSelector("#page-cell:not([hidden])");
  await page.waitForFunction(() => document.getElementById("robot-state").textContent === "Ready");
  await page.waitForFunction(() => document.getElementById("drift-state").textContent !== "loading…");
  log("cell:", await page.textContent("#robot-state"), "|", await page.textContent("#active-state"), "|", await page.textContent("#drift-state"));
  await screenshot("cell");

  // --- new session: 2 positions x 4 poses + 1 check pose
  await page.click("nav a[data-page='session']");
  await page.waitForSelector("#page-session:not([hidden])");
  await checkNoCapturePlaceholder("before the first session");
  check(captureRequests.length === 0, "no capture was requested before one exists: " + captureRequests.join(", "));
  log("before the first capture: a placeholder, no picture requested");
  await page.getByLabel("Board positions", { exact: true }).fill("2");
  await page.getByLabel("Pictures per position", { exact: true }).fill("4");
  await page.getByLabel("Extra check pictures per position", { exact: true }).fill("1");
  await page.getByRole("button", { name: "Start session" }).click();
  await page.waitForSelector("#session-state[data-state='running'], #session-state[data-state='done']");
  await page.waitForSelector("#pose-table tr[data-kind='ok']", { timeout: 120000 });
  if (await page.isEnabled("#pause")) {
    await page.click("#pause");
    const s = await page.waitForSelector("#session-state[data-state='paused'], #session-state[data-state='done']");
    const st = await s.getAttribute("data-state");
    if (st === "paused") {
      log("paused after", await page.locator("#pose-table tr[data-kind='ok']").count(), "pictures");
      await screenshot("session-paused");
      await page.click("#resume");
      await page.waitForSelector("#session-state[data-state='running'], #session-state[data-state='done']");
      log("resumed");
    } else log("the session finished before the pause took effect (nothing to resume)");
  } else log("the session finished before it could be paused");
  await page.waitForSelector("#session-state[data-state='done']", { timeout: 240000 });
  await page.waitForFunction(() => document.querySelectorAll("#pose-table tbody tr").length === 10);
  const captured = await page.locator("#pose-table tr[data-kind='ok']").count();
  check(captured >= 8, `at least 8 of 10 poses captured with the board found (got ${captured})`);
  log("session done:", await page.textContent("#session-state"));
  await page.waitForFunction(() => Number(document.getElementById("overlay").dataset.corners) > 0);
  const overlay = await canvasPixels("#overlay");
  check(overlay.count > 200, `the corner overlay is drawn (${overlay.count} pixels)`);
  log("corner overlay:", overlay.count, "pixels over", await page.textContent("#latest-caption"));
  await screenshot("session-done");

  // --- solve and results
  const solveReadsBefore = solveRequests.length;
  await page.getByRole("button", { name: "Compute calibration" }).click();
  await page.waitForSelector("#page-results:not([hidden])");
  await page.waitForSelector("#solve-state[data-state='done']", { timeout: 120000 });
  await page.waitForSelector("#per-image-chart[data-drawn='1'] canvas");
  await page.waitForSelector("#histogram-chart[data-drawn='1'] canvas");
  await page.waitForSelector("#view3d[data-drawn='1'] canvas");
  const perImage = await canvasPixels("#per-image-chart canvas", { rgb: [31, 95, 209] });
  const checkBars = await canvasPixels("#per-image-chart canvas", { rgb: [232, 137, 12] });
  const hist = await canvasPixels("#histogram-chart canvas", { rgb: [43, 138, 62] });
  const view = await canvasPixels("#view3d canvas", { background: [243, 245, 248], tol: 24 });
  log("per-image bars:", perImage.count, "+", checkBars.count, "px; histogram bars:", hist.count, "px; 3D view:", view.count, "of", view.total, "px");
  check(perImage.count > 500, "the per-picture chart has calibration bars");
  check(checkBars.count > 100, "the per-picture chart has check bars");
  check(hist.count > 500, "the histogram has bars");
  check(view.count > view.total * 0.02, "the 3D view drew the scene");
  check(view.dataUrlLength > 10000, "the 3D view's image is not blank");
  const rows = await page.locator("#params tbody tr[data-group]").count();
  check(rows >= 30, `the parameter table has rows (${rows})`);
  const fixedRows = await page.locator("#params tbody tr[data-fixed='1']").count();
  check(fixedRows > 0, "some parameters are fixed with a reason");
  log("parameter table:", rows, "rows,", fixedRows, "fixed;", await page.textContent("#solve-state"));
  const solveReads = solveRequests.length - solveReadsBefore;
  check(solveReads <= 1, `the solve is followed by events, not polled (${solveReads} GET /solves/{id})`);
  await screenshot("results");
  // The 3D view turns by dragging.
  await page.locator("#view3d canvas").scrollIntoViewIfNeeded();
  const box = await page.locator("#view3d canvas").boundingBox();
  const before = await page.$eval("#view3d canvas", (c) => c.toDataURL());
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 30, { steps: 5 });
  await page.mouse.up();
  const after = await page.$eval("#view3d canvas", (c) => c.toDataURL());
  check(before !== after, "dragging turns the 3D view");
  log("3D view turns by dragging");

  // --- the model check: this solve estimated the arm's pose error (robot_sigma = "estimate")
  const liveId = (await page.textContent("#solve-state")).match(/^Calibration #(\d+)/)[1];
  const live = await checkModelCheck(liveId, "the estimated-noise solve");
  check(live.noise.some((t) => /^The arm's poses are off by about \d+(\.\d+)? mm and \d+(\.\d+)?° beyond what its kinematic model explains \(estimated from the data\)/.test(t)),
    "the estimated robot pose error in words: " + JSON.stringify(live.noise));
  log("model check:", live.badge, "|", live.noise.join(" "), "|", live.reasons.length, "reasons,", live.outliers.length, "pose outliers");
  await page.locator("#model-check").scrollIntoViewIfNeeded();
  await screenshot("model-check-estimated");
  if (EXACT_CALIBRATION && OLD_CALIBRATION) {
    await showCalibration(EXACT_CALIBRATION);
    const exact = await checkModelCheck(EXACT_CALIBRATION, "the exact-pose calibration");
    check(exact.noise.some((t) => /^Robot poses were taken as exact/.test(t)), "exact poses are said to be taken as exact: " + JSON.stringify(exact.noise));
    check(!exact.noise.some((t) => /poses are off by/.test(t)), "no robot pose error is claimed for exact poses");
    log("exact-pose calibration #" + EXACT_CALIBRATION + ":", exact.badge, "|", exact.noise.join(" "));
    await page.locator("#model-check").scrollIntoViewIfNeeded();
    await screenshot("model-check-exact");
    await showCalibration(OLD_CALIBRATION);
    const old = await modelCheckShown();
    check(old.verdict === null && old.badge === "Not checked" && /predates the model check/.test(old.meaning), "a calibration from before the check says so: " + JSON.stringify(old));
    check(old.noise.length === 0 && old.reasons.length === 0 && !old.outliersShown, "and shows no noise, reasons or outliers: " + JSON.stringify(old));
    log("calibration #" + OLD_CALIBRATION + " from before the check:", old.badge, "|", old.meaning);
    await showCalibration(liveId);
  } else log("SKIPPED the stored calibrations' model check: ARMCAL_EXACT_CALIBRATION / ARMCAL_OLD_CALIBRATION not set");

  // --- activate
  await page.getByRole("button", { name: "Use this calibration" }).click();
  await page.waitForSelector("#solve-state[data-state='active']");
  check(await page.isDisabled("#activate"), "an active calibration cannot be activated again");
  await page.click("nav a[data-page='cell']");
  await page.waitForFunction(() => /^Calibration #\d+/.test(document.getElementById("active-state").textContent));
  log("activated:", await page.textContent("#active-state"));
  await screenshot("cell-active");

  // --- validation (only when the server has the route)
  const val = await apiStatus("/validations");
  await page.click("nav a[data-page='validation']");
  if (val.status === 404 && val.error === "no_route") {
    log("SKIPPED validation run: GET /api/v1/validations is 404 no_route in this server; checking the page says so");
    await page.waitForSelector("#validation-unavailable:not([hidden])");
    check(/not available in this version/.test(await page.textContent("#validation-unavailable")), "the page says validation is not available");
  } else {
    log("validation routes present (GET /validations answered", val.status + "): running a validation move");
    await page.getByLabel("Tool height above the board (mm)", { exact: true }).fill("50");
    await page.getByLabel("Board position", { exact: true }).selectOption("0");
    await page.getByRole("button", { name: "Run validation move" }).click();
    await page.waitForFunction(() => /^Validation #/.test(document.getElementById("validation-state").textContent), null, { timeout: 150000 });
    const result = await page.textContent("#validation-result");
    log("validation:", await page.textContent("#validation-state"), "|", result);
    check(/Simulated truth: distance from the normal line/.test(result), "the simulated cell reports the true offset from the normal line");
    const firstId = (await page.textContent("#validation-state")).match(/^Validation #(\d+)/)[1];
    await page.waitForSelector(`#validation-history tbody tr[data-id='${firstId}']`);
    // Earlier moves are listed from the server: after a reload, and under a newer one.
    await page.reload();
    await page.waitForSelector("body[data-ready='1']");
    await page.click("nav a[data-page='validation']");
    await page.waitForSelector(`#validation-history tbody tr[data-id='${firstId}']`);
    log("after a reload the page lists validation #" + firstId);
    await page.getByLabel("Board position", { exact: true }).selectOption("1");
    await page.getByRole("button", { name: "Run validation move" }).click();
    await page.waitForFunction((id) => {
      const m = /^Validation #(\d+)/.exec(document.getElementById("validation-state").textContent);
      return m && m[1] !== id;
    }, firstId, { timeout: 150000 });
    const secondId = (await page.textContent("#validation-state")).match(/^Validation #(\d+)/)[1];
    await page.waitForFunction(([a, b]) => {
      const ids = [...document.querySelectorAll("#validation-history tbody tr[data-id]")].map((r) => r.dataset.id);
      return ids.length >= 2 && ids[0] === b && ids.includes(a);
    }, [firstId, secondId]);
    log("validation #" + secondId + " listed first, above #" + firstId);
  }
  await screenshot("validation");

  // --- schedules (only when the server has the route)
  const sch = await apiStatus("/schedules");
  await page.click("nav a[data-page='schedules']");
  if (sch.status === 404 && sch.error === "no_route") {
    log("SKIPPED schedules: GET /api/v1/schedules is 404 no_route in this server; checking the page says so");
    await page.waitForSelector("#schedules-unavailable:not([hidden])");
    check(/not available in this version/.test(await page.textContent("#schedules-unavailable")), "the page says schedules are not available");
  } else {
    log("schedule routes present (GET /schedules answered", sch.status + "): adding one");
    await page.getByLabel("Name", { exact: true }).fill("dashboard test");
    await page.getByRole("button", { name: "Add schedule" }).click();
    await page.waitForFunction(() => /^Added schedule/.test(document.getElementById("schedule-message").textContent));
    await page.waitForSelector("#schedules tbody tr[data-id]");
    log("schedule added:", await page.textContent("#schedule-message"));
  }
  await screenshot("schedules");

  // --- the stop button works from any page
  await page.getByRole("button", { name: "Stop the robot now" }).click();
  await page.waitForFunction(() => /Robot stopped/.test(document.getElementById("notice").textContent));
  check((await page.textContent("#error")).trim() === "", "stopping the robot raised no error");
  log("stop button: robot stopped");

  check(pageErrors.length === 0, "no uncaught errors in the page: " + pageErrors.join(" | "));

  // --- a session that asks the technician to place the board
  await page.click("nav a[data-page='session']");
  await page.getByLabel("Board positions", { exact: true }).fill("1");
  await page.getByLabel("Pictures per position", { exact: true }).fill("2");
  await page.getByLabel("Extra check pictures per position", { exact: true }).fill("0");
  await page.getByLabel("Ask me to place the board at each position").check();
  await page.getByRole("button", { name: "Start session" }).click();
  const capturesAtStart = captureRequests.length;
  await page.waitForSelector("#placement-prompt:not([hidden])", { timeout: 60000 });
  check(/position 1/.test(await page.textContent("#placement-prompt-text")), "the prompt names the position");
  await checkNoCapturePlaceholder("a new session waiting for the board");
  check(captureRequests.length === capturesAtStart, "no capture was requested for the new session before it has one");
  await screenshot("placement-prompt");
  await page.getByRole("button", { name: "The board is in place" }).click();
  await page.waitForSelector("#session-state[data-state='done']", { timeout: 120000 });
  check(await page.isHidden("#placement-prompt"), "the prompt is gone once confirmed");
  log("confirmed session done:", await page.textContent("#session-state"));

  // --- the interactive API docs (Swagger UI from the binary) render every route
  const docs = page.waitForResponse((r) => new URL(r.url()).pathname === "/api-docs");
  await page.getByRole("link", { name: "API documentation" }).click();
  checkSecurityHeaders((await docs).headers(), "the API docs page");
  await page.waitForSelector(".opblock-summary-path", { timeout: 30000 });
  const ops = await page.locator(".opblock-summary-path").count();
  check(ops >= 20, "the API docs list the routes (" + ops + " shown)");
  log("API docs:", ops, "operations shown");
  // Expand one operation: Swagger UI draws more (and styles it) on demand.
  await page.locator(".opblock-summary").first().click();
  await page.waitForSelector(".opblock-body");
  await screenshot("api-docs");

  check(violations.length === 0, "no Content-Security-Policy violation: " + JSON.stringify(violations));
  check(cspConsole.length === 0, "no Content-Security-Policy message in the console: " + cspConsole.join(" | "));
  check(notFound.length === 0, "no request answered 404: " + notFound.join(", "));
  check(pageErrors.length === 0, "no uncaught errors in the page: " + pageErrors.join(" | "));
  log("no policy violation, no 404, no uncaught error during the whole flow");
}

let code = 0;
try {
  await main();
  log("dashboard flow passed");
} catch (e) {
  code = 1;
  console.error("dashboard flow FAILED:", e.message);
  await screenshot("failure").catch(() => {});
}
await context.close();
fs.rmSync(userData, { recursive: true, force: true });
process.exit(code);
