// @ts-check
// Small DOM helpers shared by the pages: typed element lookup, element building
// (attributes and text only: no HTML strings, no inline handlers), the alert line,
// number and time formats, and the role rules of the buttons.

import { store } from "./state.js";
import { errorText } from "./api.js";

/** @typedef {import("./types.js").Role} Role */

/**
 * The element with this id; throws when the page lacks it (a bug, not a state).
 * @template {HTMLElement} T
 * @param {string} id
 * @param {{new (): T, prototype: T}} [type] Checked with instanceof (default HTMLElement).
 * @returns {T}
 */
export function byId(id, type) {
  const e = document.getElementById(id);
  const want = type || HTMLElement;
  if (!(e instanceof want)) throw new Error("the page has no " + want.name + " #" + id);
  return /** @type {T} */ (e);
}

/** @param {string} id */
export const button = (id) => byId(id, HTMLButtonElement);

/**
 * A new element with attributes (`class` and `text` are the class name and the text)
 * and children.
 * @template {keyof HTMLElementTagNameMap} K
 * @param {K} tag
 * @param {Record<string, string>} [attrs]
 * @param {...(Node | string)} children
 * @returns {HTMLElementTagNameMap[K]}
 */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v);
  }
  e.append(...children);
  return e;
}

/** @param {HTMLElement} dl @param {[string, string][]} rows */
export function fillDl(dl, rows) {
  dl.replaceChildren(...rows.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v })]));
}

/** @typedef {"ok" | "warn" | "bad" | "idle" | "now"} Kind */

/** @param {HTMLElement} p @param {string} text @param {Kind} kind */
export function pill(p, text, kind) {
  p.textContent = text;
  p.dataset.kind = kind;
}

/** @param {number | null | undefined} v @param {number} [digits] */
export const num = (v, digits = 3) => (v == null || !Number.isFinite(v) ? "–" : v.toFixed(digits));
/** @param {number | null | undefined} ms */
export const when = (ms) => (ms == null ? "–" : new Date(ms).toLocaleString());
/** @param {number} p 0-based. */
export const placementName = (p) => "position " + (p + 1);

/** A Rust enum value with a catch-all variant, as words. @param {import("./types.js").OpenEnum} v */
export const enumText = (v) => (typeof v === "string" ? v : v.Other);

/** @param {string} msg */
export function showError(msg) {
  byId("error").textContent = msg;
}

export function clearError() {
  byId("error").textContent = "";
}

/**
 * Runs a button's action: disables it meanwhile, shows an error in the alert line,
 * clears the line on success.
 * @param {HTMLButtonElement} b
 * @param {() => Promise<void>} fn
 */
export async function act(b, fn) {
  b.disabled = true;
  try {
    await fn();
    clearError();
  } catch (e) {
    showError(errorText(e));
  } finally {
    refreshButton(b);
  }
}

/** @type {Record<Role, number>} */
const RANK = { viewer: 0, operator: 1, admin: 2 };

/** @param {HTMLButtonElement} b */
function roleAllows(b) {
  const need = /** @type {Role | undefined} */ (b.dataset.needs);
  if (!need) return true;
  const me = store.get().me;
  return !!me && RANK[me.role] >= RANK[need];
}

/**
 * A button is enabled when the role allows it and its own state does (`data-ok`).
 * @param {HTMLButtonElement} b
 */
export function refreshButton(b) {
  const allowed = roleAllows(b);
  b.disabled = !allowed || b.dataset.ok === "0";
  if (!allowed && b.dataset.needs) b.title = "Needs the " + b.dataset.needs + " role";
  else b.removeAttribute("title");
}

/** Whether the button's own state allows it. @param {HTMLButtonElement} b @param {boolean} ok */
export function setOk(b, ok) {
  b.dataset.ok = ok ? "1" : "0";
  refreshButton(b);
}

export function refreshButtons() {
  for (const b of document.querySelectorAll("button[data-needs]")) {
    if (b instanceof HTMLButtonElement) refreshButton(b);
  }
}
