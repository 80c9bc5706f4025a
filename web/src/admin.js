// Admin pages (admin role only): /admin/users (add an account, disable or enable it,
// change its role, reset its password) and /admin/audit (the audit log filtered by user,
// subject, action and date, exported as CSV). The API refuses every call of another role
// with 403; the page then says so instead of showing controls.
import { api, chrome, claims, download, el, fmtDate, items, notice } from "./common.js";

const ROLES = ["admin", "therapist", "clinician"];
const view = location.pathname.startsWith("/admin/audit") ? "audit" : "users";
await chrome("admin");
const app = document.getElementById("app");
const stats = { loads: 0, rows: 0 };
window.__talus = stats;
const me = claims() || {};

const tabs = el("p", { class: "sub", id: "admin-tabs" },
  el("a", { href: "/admin/users", class: view === "users" ? "active" : "" }, "Users"), " · ",
  el("a", { href: "/admin/audit", class: view === "audit" ? "active" : "" }, "Audit log"));

if (me.role !== "admin") {
  app.append(el("div", { class: "card", id: "admin-forbidden" },
    el("h1", {}, "Administration"),
    el("p", { class: "muted" }, "Only an administrator may manage accounts and read the "
      + "audit log.")));
} else if (view === "users") {
  usersPage();
} else {
  auditPage();
}

function errorBox(id) {
  return el("div", { id, class: "notice error", role: "alert", hidden: true });
}
function showError(box, prefix, e) {
  if (e.status === 401) return;
  box.textContent = `${prefix}: ${e.message}`;
  box.hidden = false;
}

// ---- users ---------------------------------------------------------------------------------
function usersPage() {
  const tbody = el("tbody", {});
  const rowError = errorBox("users-error");
  app.append(el("h1", {}, "Users"), tabs,
    el("div", { class: "card" }, rowError, el("table", { id: "users" },
      el("thead", {}, el("tr", {}, ["User", "Role", "Status", "Created", "Actions"]
        .map((h) => el("th", {}, h)))), tbody)));

  async function load() {
    try {
      const users = items(await api("/users", { params: { limit: 1000 } }));
      stats.rows = users.length;
      tbody.replaceChildren(...users.map(userRow));
      stats.loads++;
    } catch (e) {
      showError(rowError, "Could not load the users", e);
    }
  }

  function userRow(u) {
    const self = u.id === Number(me.sub);
    const role = el("select", { class: "role", "aria-label": `role of ${u.username}`,
      disabled: self }, ROLES.map((r) => el("option", { value: r, selected: r === u.role }, r)));
    role.addEventListener("change", () => act(
      () => api(`/users/${u.id}`, { method: "PATCH", body: { role: role.value } }),
      `Could not change the role of ${u.username}`));
    const toggle = el("button", { class: u.disabled ? "enable" : "disable danger",
      disabled: self, title: self ? "You cannot disable your own account" : "",
      onclick: () => act(() => api(`/users/${u.id}/${u.disabled ? "enable" : "disable"}`,
        { method: "POST" }), `Could not change ${u.username}`) },
    u.disabled ? "Enable" : "Disable");
    const pw = el("input", { class: "new-password", type: "password", minlength: 8,
      placeholder: "new password (8+ characters)", autocomplete: "new-password", hidden: true });
    const save = el("button", { class: "save-password primary", hidden: true, onclick: async () => {
      await act(() => api(`/users/${u.id}/password`, { method: "POST",
        body: { password: pw.value } }), `Could not reset the password of ${u.username}`,
      `Password of ${u.username} reset.`);
    } }, "Save password");
    const reset = el("button", { class: "reset-password", onclick: () => {
      pw.hidden = save.hidden = false;
      reset.hidden = true;
      pw.focus();
    } }, "Reset password");
    return el("tr", { "data-user": u.username },
      el("td", {}, u.username, self ? el("span", { class: "muted" }, " (you)") : ""),
      el("td", {}, role),
      el("td", {}, el("span", { class: `pill ${u.disabled ? "bad" : "ok"} status` },
        u.disabled ? "disabled" : "active")),
      el("td", {}, fmtDate(u.created_at)),
      el("td", { class: "row" }, toggle, reset, pw, save));
  }

  async function act(fn, failure, success = "") {
    rowError.hidden = true;
    try {
      await fn();
      if (success) notice(success, "info");
    } catch (e) {
      showError(rowError, failure, e);
    }
    await load();
  }

  // add a user
  const username = el("input", { id: "new-username", required: true, maxlength: 64,
    autocomplete: "off" });
  const role = el("select", { id: "new-role" }, ROLES.map((r) => el("option",
    { value: r, selected: r === "clinician" }, r)));
  const password = el("input", { id: "new-password", type: "password", required: true,
    minlength: 8, autocomplete: "new-password" });
  const addError = errorBox("new-user-error");
  const form = el("form", { id: "add-user", class: "controls" },
    el("label", {}, "Username", username), el("label", {}, "Role", role),
    el("label", {}, "Password (8+ characters)", password),
    el("button", { id: "add-user-button", class: "primary", type: "submit" }, "Add user"));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    addError.hidden = true;
    try {
      await api("/users", { method: "POST", body: { username: username.value.trim(),
        role: role.value, password: password.value } });
      notice(`User ${username.value.trim()} added.`, "info");
      form.reset();
      role.value = "clinician";
      await load();
    } catch (e) {
      showError(addError, "Could not add the user", e);
    }
  });
  app.append(el("div", { class: "card spaced" }, el("h2", {}, "Add user"), form, addError));
  load();
}

// ---- audit log -------------------------------------------------------------------------------
function auditPage() {
  const PAGE = 200;
  const tbody = el("tbody", {});
  const err = errorBox("audit-error");
  const user = el("select", { id: "f-user" }, el("option", { value: "" }, "anyone"));
  const subject = el("select", { id: "f-subject" }, el("option", { value: "" }, "any subject"));
  // the actions Talus writes; any other text filters too
  const action = el("input", { id: "f-action", list: "f-actions", placeholder: "any action",
    class: "narrow" });
  const actions = el("datalist", { id: "f-actions" },
    ["read", "export", "create", "update", "start", "stop", "resume", "phase", "mark",
      "command", "disable", "enable", "role", "password", "login", "login-failed"]
      .map((a) => el("option", { value: a })));
  const since = el("input", { id: "f-since", type: "date" });
  const until = el("input", { id: "f-until", type: "date" });
  const more = el("button", { id: "audit-more", hidden: true, onclick: () => load(true) },
    "Older entries");
  let offset = 0;

  const filters = () => ({
    username: user.value, subject_id: subject.value, action: action.value.trim(),
    // whole days, in the browser's time zone
    since: since.value ? new Date(`${since.value}T00:00:00`).toISOString() : "",
    until: until.value ? new Date(`${until.value}T23:59:59.999`).toISOString() : "",
  });
  const form = el("form", { id: "audit-filters", class: "controls" },
    el("label", {}, "User", user), el("label", {}, "Subject", subject),
    el("label", {}, "Action", action, actions), el("label", {}, "From", since),
    el("label", {}, "To", until),
    el("button", { id: "audit-apply", class: "primary", type: "submit" }, "Apply"),
    el("div", { class: "spacer" }),
    el("button", { id: "audit-csv", type: "button", onclick: async () => {
      try {
        await download("/audit", "talus-audit.csv", { ...filters(), format: "csv", limit: 100000 });
      } catch (e) {
        showError(err, "Export failed", e);
      }
    } }, "Export CSV"));
  form.addEventListener("submit", (ev) => { ev.preventDefault(); load(false); });
  app.append(el("h1", {}, "Audit log"), tabs,
    el("div", { class: "card spaced-below" }, form), err,
    el("div", { class: "card" }, el("table", { id: "audit" }, el("thead", {}, el("tr", {},
      ["Time", "User", "Action", "Target", "Detail"].map((h) => el("th", {}, h)))), tbody), more));

  async function load(append = false) {
    err.hidden = true;
    offset = append ? offset + PAGE : 0;
    try {
      const rows = items(await api("/audit", { params: { ...filters(), limit: PAGE, offset } }));
      const trs = rows.map((r) => el("tr", { "data-action": r.action },
        el("td", {}, fmtDate(r.at)), el("td", { class: "who" }, r.username),
        el("td", { class: "what" }, r.action), el("td", { class: "target" }, r.target),
        el("td", { class: "muted small detail" },
          Object.keys(r.detail || {}).length ? JSON.stringify(r.detail) : "")));
      if (append) tbody.append(...trs);
      else tbody.replaceChildren(...(trs.length ? trs
        : [el("tr", {}, el("td", { colspan: 5, class: "muted" }, "No entry matches."))]));
      more.hidden = rows.length < PAGE;
      stats.rows = tbody.querySelectorAll("tr[data-action]").length;
      stats.loads++;
    } catch (e) {
      showError(err, "Could not load the audit log", e);
    }
  }

  (async () => {
    try {
      for (const u of items(await api("/users", { params: { limit: 1000 } }))) {
        user.append(el("option", { value: u.username }, u.username));
      }
      for (const s of items(await api("/subjects", { params: { limit: 1000 } }))) {
        subject.append(el("option", { value: s.id }, s.code || `#${s.id}`));
      }
    } catch (e) {
      showError(err, "Could not load the filter choices", e);
    }
    await load(false);
  })();
}
