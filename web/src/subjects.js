// Subjects: the list, each opening the subject's profile and progress page, and (for a
// therapist or an admin) a form adding a subject.
import { api, chrome, claims, el, fmt, fmtDate, items, notice } from "./common.js";

await chrome("subjects");
const app = document.getElementById("app");
const tbody = el("tbody", {});
const canWrite = ["admin", "therapist"].includes((claims() || {}).role);
app.append(el("h1", {}, "Subjects"),
  el("p", { class: "sub" }, "Identified profiles and progress across sessions."),
  el("div", { class: "card" }, el("table", { id: "subjects" }, el("thead", {}, el("tr", {},
    ["Code", "Affected side", "Body mass", "Foot length", "Created"].map((h) => el("th", {}, h)))),
  tbody)));

async function load() {
  try {
    const rows = items(await api("/subjects", { params: { limit: 1000 } }));
    tbody.replaceChildren(...(rows.length ? rows.map((s) => el("tr", {},
      el("td", {}, el("a", { href: `/subjects/${s.id}`, class: "subject-link" }, s.code || `#${s.id}`)),
      el("td", {}, s.affected_side ?? "—"), el("td", {}, fmt(s.body_mass_kg, 1, "kg")),
      el("td", {}, fmt(s.foot_length_m == null ? null : s.foot_length_m * 100, 1, "cm")),
      el("td", {}, fmtDate(s.created_at))))
      : [el("tr", {}, el("td", { colspan: 5, class: "muted" }, "No subject yet."))]));
  } catch (err) {
    notice(`Could not load subjects: ${err.message}`);
  }
}

// ---- add a subject (therapist, admin) -----------------------------------------------------
if (canWrite) {
  const code = el("input", { id: "new-code", required: true, maxlength: 64 });
  const mass = el("input", { id: "new-body-mass", type: "number", step: "any", required: true });
  // in cm, as the lists show it (the API takes metres)
  const foot = el("input", { id: "new-foot-length", type: "number", step: "any", required: true });
  const side = el("select", { id: "new-side", required: true },
    ...["", "left", "right", "both", "none"].map((v) => el("option", { value: v }, v || "—")));
  const notes = el("input", { id: "new-notes" });
  const err = el("div", { id: "new-subject-error", class: "notice error", role: "alert", hidden: true });
  const num = (i) => (i.value.trim() === "" ? undefined : Number(i.value));
  const form = el("form", { id: "add-subject", class: "controls" },
    el("label", {}, "Code *", code), el("label", {}, "Body mass (kg) *", mass),
    el("label", {}, "Foot length (cm) *", foot), el("label", {}, "Affected side *", side),
    el("label", {}, "Notes", notes), el("span", { class: "muted" }, "* required"),
    el("button", { id: "add-subject-button", class: "primary", type: "submit" }, "Add subject"));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    err.hidden = true;
    const cm = num(foot);
    const body = { code: code.value.trim(), body_mass_kg: num(mass),
      foot_length_m: cm === undefined ? undefined : cm / 100,
      affected_side: side.value || undefined, notes: notes.value.trim() || undefined };
    for (const k of Object.keys(body)) if (body[k] === undefined) delete body[k];
    try {
      await api("/subjects", { method: "POST", body });
      form.reset();
      await load();
    } catch (e) {
      if (e.status === 401) return;
      err.textContent = `Could not add the subject: ${e.message}`;
      err.hidden = false;
    }
  });
  app.append(el("div", { class: "card", style: "margin-top:1rem" },
    el("h2", {}, "Add subject"), form, err));
}

load();
