// @ts-check
// The server-sent event stream (GET /api/v1/events): session, solve, validation,
// robot and schedule events, each one ServiceEvent as JSON. EventSource reconnects by
// itself after a dropped connection; when it gives up (an error answer such as 401 or
// 503 closes it for good) this module opens a new one after a growing pause. Events
// sent while disconnected are lost, so every (re)opening calls `open`, where the
// caller re-reads what the events would have told.

import { eventsUrl } from "./api.js";

/** @typedef {import("./types.js").SessionEvent} SessionEvent */
/** @typedef {import("./types.js").SolveEvent} SolveEvent */
/** @typedef {import("./types.js").ValidationEvent} ValidationEvent */
/** @typedef {import("./types.js").RobotEvent} RobotEvent */
/** @typedef {import("./types.js").ScheduleEvent} ScheduleEvent */

/**
 * @typedef {object} Handlers
 * @property {(e: SessionEvent) => void} session
 * @property {(e: SolveEvent) => void} solve
 * @property {(e: ValidationEvent) => void} validation
 * @property {(e: RobotEvent) => void} robot
 * @property {(e: ScheduleEvent) => void} schedule
 * @property {(first: boolean) => void} open The stream is (again) connected.
 */

/** First and longest pause before opening a closed stream again, ms. */
const RETRY_MS = [1000, 30000];

/** @type {{close(): void} | null} */
let current = null;

/**
 * Opens the stream (closing one opened before) and dispatches its events.
 * @param {Handlers} handlers
 */
export function connect(handlers) {
  disconnect();
  let source = /** @type {EventSource | null} */ (null);
  let timer = 0;
  let pause = RETRY_MS[0];
  let first = true;
  let closed = false;

  const open = () => {
    source = new EventSource(eventsUrl());
    source.addEventListener("open", () => {
      pause = RETRY_MS[0];
      handlers.open(first);
      first = false;
    });
    source.addEventListener("error", () => {
      // CONNECTING: the browser retries by itself; CLOSED: it gave up.
      if (!source || source.readyState !== EventSource.CLOSED || closed) return;
      timer = window.setTimeout(open, pause);
      pause = Math.min(pause * 2, RETRY_MS[1]);
    });
    listen(source, "session", handlers.session);
    listen(source, "solve", handlers.solve);
    listen(source, "validation", handlers.validation);
    listen(source, "robot", handlers.robot);
    listen(source, "schedule", handlers.schedule);
  };
  open();
  current = {
    close() {
      closed = true;
      window.clearTimeout(timer);
      if (source) source.close();
    },
  };
}

/** Closes the stream (signing out). */
export function disconnect() {
  if (current) current.close();
  current = null;
}

/**
 * @template T
 * @param {EventSource} source
 * @param {string} name
 * @param {(data: T) => void} fn
 */
function listen(source, name, fn) {
  source.addEventListener(name, (e) => {
    /** @type {T} */
    let data;
    try {
      data = JSON.parse(/** @type {MessageEvent<string>} */ (e).data);
    } catch (err) {
      console.warn("armcal: a " + name + " event is not JSON", err);
      return;
    }
    fn(data);
  });
}
