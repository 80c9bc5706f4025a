// Login: the OAuth2 password form of /api/v1/auth/token, then the session cookie.
import { notice, qs, setToken } from "./common.js";
import { safeNext } from "./safe_next.js";

if (qs("expired")) notice("Your session has expired. Please log in again.", "info");

document.getElementById("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const button = document.getElementById("login-button");
  button.disabled = true;
  notice("");
  try {
    const form = new URLSearchParams({
      username: document.getElementById("username").value,
      password: document.getElementById("password").value,
    });
    const resp = await fetch("/api/v1/auth/token", {
      method: "POST",
      headers: { "Content-Type": "application/x-www-form-urlencoded" },
      body: form,
    });
    if (!resp.ok) {
      notice(resp.status === 401 || resp.status === 400 ? "Wrong user name or password."
        : resp.status === 429 ? "Too many failed logins from here: "
          + `wait ${resp.headers.get("Retry-After") || "a few"} s and try again.`
          : `Login failed (${resp.status}).`);
      return;
    }
    const { access_token: tok } = await resp.json();
    const cookie = await fetch("/web/session", {
      method: "POST", headers: { Authorization: `Bearer ${tok}` },
    });
    if (!cookie.ok) {
      notice("The server refused the new session; please try again.");
      return;
    }
    setToken(tok);
    const who = await cookie.json();
    sessionStorage.setItem("talus_user", who.user || "");
    location.href = safeNext(qs("next"), "/robots");   // the clinic overview lands first
  } catch (err) {
    notice(`Cannot reach the Talus server: ${err.message}`);
  } finally {
    button.disabled = false;
  }
});
