// Account: change your password (POST /api/v1/auth/password). The policy is the server's
// (NIST SP 800-63B: 8+ characters, not only spaces, not the user name, not a common or
// breached password); every older token is revoked and the answer's new token is kept.
import { api, chrome, el, notice, setToken } from "./common.js";

await chrome("account");
const app = document.getElementById("app");
const input = (id, label, autocomplete) => el("label", {}, label,
  el("input", { id, name: id, type: "password", autocomplete, required: "", minlength: "8" }));
const form = el("form", { id: "password-form", class: "card" },
  input("current-password", "Current password", "current-password"),
  input("new-password", "New password (at least 8 characters)", "new-password"),
  input("repeat-password", "New password again", "new-password"),
  el("button", { class: "primary", type: "submit", id: "password-button" }, "Change password"));
app.append(el("h1", {}, "Account"),
  el("p", { class: "sub" }, "Change your password. Your other sessions are logged out."),
  form);

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const current = document.getElementById("current-password").value;
  const next = document.getElementById("new-password").value;
  if (next !== document.getElementById("repeat-password").value) {
    notice("The new passwords differ.");
    return;
  }
  try {
    const tok = await api("/auth/password", {
      method: "POST", body: { current_password: current, new_password: next } });
    setToken(tok.access_token);
    const cookie = await fetch("/web/session", {
      method: "POST", headers: { Authorization: `Bearer ${tok.access_token}` } });
    if (!cookie.ok) throw new Error("the server refused the new session");
    form.reset();
    notice("Password changed.", "info");
  } catch (err) {
    notice(`Not changed: ${err.message}`);
  }
});
