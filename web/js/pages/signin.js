// @ts-check
// Signing in and out. The token is checked with GET /whoami before it is kept (in this
// browser's localStorage, until "Sign out"); the role it answers decides which buttons
// are enabled (the server checks every call again).

import * as api from "../api.js";
import { saveToken, store } from "../state.js";
import { button, byId, clearError } from "../view.js";

/** @typedef {import("../types.js").WhoAmI} WhoAmI */

/**
 * Who the saved token belongs to, or null (no token, refused, no answer). A server
 * without /whoami is an older one: every control stays on and the server still checks.
 * @returns {Promise<WhoAmI | null>}
 */
export async function checkSignIn() {
  let me = null;
  try {
    me = await api.whoami();
  } catch (e) {
    if (e instanceof api.ApiError && e.status === 404 && e.code === "no_route") {
      me = { name: store.get().token ? "token" : "anonymous", role: /** @type {const} */ ("admin") };
    }
  }
  store.set({ me });
  return me;
}

/** Back to the sign-in page with a message. @param {string} message */
export function signedOut(message) {
  store.set({ me: null });
  byId("signin-message").textContent = message;
  location.hash = "#signin";
}

/**
 * @param {{signedIn: () => Promise<void>, signOut: () => void}} hooks What follows a
 *   successful sign-in (open the stream, load the data) and a sign-out.
 */
export function init({ signedIn, signOut }) {
  button("signin-open").addEventListener("click", () => { location.hash = "#signin"; });
  const form = byId("signin-form", HTMLFormElement);
  const input = byId("token", HTMLInputElement);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const token = input.value.trim();
    /** @type {WhoAmI} */
    let me;
    try {
      me = await api.whoami(token);
    } catch (e) {
      byId("signin-message").textContent = e instanceof api.ApiError && e.status === 401
        ? "This token was not accepted. Check it and try again."
        : "Could not sign in: " + api.errorText(e);
      return;
    }
    saveToken(token);
    store.set({ me });
    input.value = "";
    byId("signin-message").textContent = "";
    clearError();
    location.hash = "#cell";
    await signedIn();
  });
  button("signout").addEventListener("click", () => {
    saveToken("");
    signOut();
    signedOut("Signed out.");
  });
}
