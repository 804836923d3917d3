// @ts-check
// The dashboard's state: one small store instead of a global mutable object. Modules
// read it with `store.get()`, change it only with `store.set({...})` (a shallow merge;
// values are replaced, never mutated in place) and re-render from `subscribe`, which
// names the keys that changed.

/** @typedef {import("./types.js").WhoAmI} WhoAmI */
/** @typedef {import("./types.js").CellStatus} CellStatus */
/** @typedef {import("./types.js").SessionView} SessionView */
/** @typedef {import("./types.js").SessionProgress} SessionProgress */
/** @typedef {import("./types.js").CaptureView} CaptureView */
/** @typedef {import("./types.js").CalibrationSummary} CalibrationSummary */
/** @typedef {import("./types.js").CalibrationDetail} CalibrationDetail */
/** @typedef {import("./types.js").SolveProgress} SolveProgress */
/** @typedef {import("./types.js").ValidationView} ValidationView */
/** @typedef {import("./types.js").ScheduleView} ScheduleView */

/** @typedef {"signin" | "cell" | "session" | "results" | "validation" | "schedules"} Page */

/**
 * @typedef {object} State
 * @property {string} token The bearer token ("" when none), kept in localStorage.
 * @property {WhoAmI | null} me Who is signed in.
 * @property {Page} page The page shown.
 * @property {CellStatus | null} cell
 * @property {SessionView | null} session The session shown (the latest one).
 * @property {SessionProgress | null} progress Its runner's latest progress.
 * @property {CaptureView[]} captures Its captures, in order.
 * @property {CalibrationSummary[]} calibrations Newest first.
 * @property {CalibrationDetail | null} calibration The calibration shown on the results page.
 * @property {SolveProgress | null} solve The solve this dashboard started, until it ends.
 * @property {ValidationView[]} validations The active calibration's, newest first.
 * @property {ScheduleView[] | null} schedules null until loaded.
 * @property {Record<string, boolean>} features Route groups the server has (false: 404 no_route).
 */

/** @template {object} S */
export class Store {
  /** @param {S} initial */
  constructor(initial) {
    /** @private */
    this.state = initial;
    /** @private @type {Set<(state: S, changed: Set<keyof S>) => void>} */
    this.listeners = new Set();
  }

  /** @returns {Readonly<S>} */
  get() {
    return this.state;
  }

  /**
   * Merges `patch` and tells the subscribers which keys got another value.
   * @param {Partial<S>} patch
   */
  set(patch) {
    /** @type {Set<keyof S>} */
    const changed = new Set();
    for (const k of /** @type {(keyof S)[]} */ (Object.keys(patch))) {
      if (!Object.is(patch[k], this.state[k])) changed.add(k);
    }
    if (!changed.size) return;
    this.state = { ...this.state, ...patch };
    for (const fn of this.listeners) fn(this.state, changed);
  }

  /**
   * Calls `fn` after every change of one of `keys` (every change when none are given).
   * @param {(state: S, changed: Set<keyof S>) => void} fn
   * @param {(keyof S)[]} [keys]
   * @returns {() => void} Unsubscribes.
   */
  subscribe(fn, keys) {
    /** @type {(state: S, changed: Set<keyof S>) => void} */
    const listener = keys ? (s, changed) => { if (keys.some((k) => changed.has(k))) fn(s, changed); } : fn;
    this.listeners.add(listener);
    return () => { this.listeners.delete(listener); };
  }
}

const TOKEN_KEY = "armcal-token";

/** @type {Store<State>} */
export const store = new Store(/** @type {State} */ ({
  token: localStorage.getItem(TOKEN_KEY) || "",
  me: null,
  page: "cell",
  cell: null,
  session: null,
  progress: null,
  captures: [],
  calibrations: [],
  calibration: null,
  solve: null,
  validations: [],
  schedules: null,
  features: {},
}));

/** Keeps (or, with "", forgets) the token in this browser. @param {string} token */
export function saveToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
  store.set({ token });
}
