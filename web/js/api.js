// @ts-check
// The client of /api/v1: one typed function per call the dashboard makes. Requests
// carry the signed-in token; every failure is an ApiError (status 0 when the server
// does not answer). Nothing here touches the page: callers show the errors.

import { store } from "./state.js";

/** @typedef {import("./types.js").WhoAmI} WhoAmI */
/** @typedef {import("./types.js").CellStatus} CellStatus */
/** @typedef {import("./types.js").Session} Session */
/** @typedef {import("./types.js").SessionView} SessionView */
/** @typedef {import("./types.js").SessionPlan} SessionPlan */
/** @typedef {import("./types.js").CaptureView} CaptureView */
/** @typedef {import("./types.js").Solve} Solve */
/** @typedef {import("./types.js").SolveView} SolveView */
/** @typedef {import("./types.js").CalibrationSummary} CalibrationSummary */
/** @typedef {import("./types.js").CalibrationDetail} CalibrationDetail */
/** @typedef {import("./types.js").ValidationView} ValidationView */
/** @typedef {import("./types.js").ScheduleView} ScheduleView */
/** @typedef {import("./types.js").RobotStopped} RobotStopped */

/** An answer other than 2xx, or no answer (status 0, code `network`). */
export class ApiError extends Error {
  /**
   * @param {number} status HTTP status, 0 without an answer.
   * @param {string} code The body's `error` (`no_route`, `not_found`, ...), or `network`/`http`.
   * @param {string} message What went wrong and what to do.
   */
  constructor(status, code, message) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.code = code;
  }
}

/** @type {(error: ApiError) => void} */
let unauthorized = () => {};

/** Called when the signed-in token is refused (401), e.g. revoked meanwhile. @param {(error: ApiError) => void} fn */
export function onUnauthorized(fn) {
  unauthorized = fn;
}

/** @param {string} token @returns {Record<string, string>} */
function authHeaders(token) {
  return token ? { Authorization: "Bearer " + token } : {};
}

/**
 * @param {string} method
 * @param {string} path Under /api/v1.
 * @param {unknown} [body] Sent as JSON.
 * @param {string} [token] Default: the signed-in token.
 * @returns {Promise<unknown>} The JSON answer (null when it has none).
 */
async function request(method, path, body, token = store.get().token) {
  /** @type {Record<string, string>} */
  const headers = authHeaders(token);
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let r;
  try {
    r = await fetch("/api/v1" + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new ApiError(0, "network", "The server does not answer (" + errorText(e) + "). Check that armcal is running.");
  }
  /** @type {unknown} */
  const data = await r.json().catch(() => null);
  if (!r.ok) {
    const err = isErrorBody(data)
      ? new ApiError(r.status, data.error, data.message)
      : new ApiError(r.status, "http", r.status + " " + r.statusText);
    if (r.status === 401 && token === store.get().token) unauthorized(err);
    throw err;
  }
  return data;
}

/** @param {unknown} v @returns {v is import("./types.js").ErrorBody} */
function isErrorBody(v) {
  return typeof v === "object" && v !== null && typeof (/** @type {any} */ (v).error) === "string" &&
    typeof (/** @type {any} */ (v).message) === "string";
}

/** @param {unknown} e */
export function errorText(e) {
  return e instanceof Error ? e.message : String(e);
}

/** @param {string} [token] Checked instead of the signed-in one. */
export const whoami = (token = store.get().token) => /** @type {Promise<WhoAmI>} */ (request("GET", "/whoami", undefined, token));
export const getCell = () => /** @type {Promise<CellStatus>} */ (request("GET", "/cell"));
export const stopRobot = () => /** @type {Promise<RobotStopped>} */ (request("POST", "/robot/stop"));

/** Newest first. */
export const listSessions = () => /** @type {Promise<Session[]>} */ (request("GET", "/sessions"));
/** @param {number} id */
export const getSession = (id) => /** @type {Promise<SessionView>} */ (request("GET", "/sessions/" + id));
/** @param {SessionPlan} plan */
export const createSession = (plan) => /** @type {Promise<SessionView>} */ (request("POST", "/sessions", plan));
/** @param {number} id @param {"start" | "pause" | "resume" | "abort"} action */
export const controlSession = (id, action) => /** @type {Promise<SessionView>} */ (request("POST", "/sessions/" + id + "/" + action));
/** @param {number} id @param {number} placement 0-based. */
export const confirmPlacement = (id, placement) =>
  /** @type {Promise<SessionView>} */ (request("POST", "/sessions/" + id + "/placements/" + placement + "/confirm"));
/** In capture order. @param {number} id */
export const listCaptures = (id) => /** @type {Promise<CaptureView[]>} */ (request("GET", "/sessions/" + id + "/captures"));

/** @param {number} session @param {string} method */
export const createSolve = (session, method) => /** @type {Promise<Solve>} */ (request("POST", "/solves", { session_id: session, method }));
/** @param {number} id */
export const getSolve = (id) => /** @type {Promise<SolveView>} */ (request("GET", "/solves/" + id));

export const listCalibrations = () => /** @type {Promise<CalibrationSummary[]>} */ (request("GET", "/calibrations"));
/** @param {number} id */
export const getCalibration = (id) => /** @type {Promise<CalibrationDetail>} */ (request("GET", "/calibrations/" + id));
/** @param {number} id */
export const activateCalibration = (id) => /** @type {Promise<CalibrationSummary>} */ (request("POST", "/calibrations/" + id + "/activate"));

/** The active calibration's validations, oldest first (empty without an active calibration). */
export const listValidations = () => /** @type {Promise<ValidationView[]>} */ (request("GET", "/validations"));
/** Runs the move and answers when it is done. @param {{standoff_m: number, placement?: number}} body */
export const createValidation = (body) => /** @type {Promise<ValidationView>} */ (request("POST", "/validations", body));

export const listSchedules = () => /** @type {Promise<ScheduleView[]>} */ (request("GET", "/schedules"));
/** @param {{name: string, cron: string, method: string, enabled: boolean}} body */
export const createSchedule = (body) => /** @type {Promise<ScheduleView>} */ (request("POST", "/schedules", body));

/**
 * A capture's image as an object URL (an `<img>` cannot send the token); revoke it
 * when it is replaced.
 * @param {string} url The capture's `image_url`.
 */
export async function imageObjectUrl(url) {
  let r;
  try {
    r = await fetch(url, { headers: authHeaders(store.get().token) });
  } catch (e) {
    throw new ApiError(0, "network", "The picture could not be loaded (" + errorText(e) + ").");
  }
  if (!r.ok) throw new ApiError(r.status, "http", "The picture could not be loaded (" + r.status + ").");
  return URL.createObjectURL(await r.blob());
}

/** The event stream's URL: `EventSource` sends no headers, so the token goes in the query. */
export function eventsUrl() {
  const token = store.get().token;
  return "/api/v1/events" + (token ? "?access_token=" + encodeURIComponent(token) : "");
}

/**
 * Whether a route group exists in this server version: false on 404 `no_route`, null
 * while that cannot be told (no answer, not signed in). Remembered once known.
 * @param {string} name
 * @param {string} probe A GET path of the group.
 * @returns {Promise<boolean | null>}
 */
export async function feature(name, probe) {
  const known = store.get().features[name];
  if (known !== undefined) return known;
  let has;
  try {
    await request("GET", probe);
    has = true;
  } catch (e) {
    if (!(e instanceof ApiError) || e.status === 0 || e.status === 401) return null;
    has = !(e.status === 404 && e.code === "no_route"); // another error: the route answers
  }
  store.set({ features: { ...store.get().features, [name]: has } });
  return has;
}

/** Records that a route group is missing (a call answered 404 `no_route`). @param {string} name */
export function missing(name) {
  store.set({ features: { ...store.get().features, [name]: false } });
}
