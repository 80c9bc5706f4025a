// Subjects: the list, each opening the subject's profile and progress page.
import { api, chrome, el, fmt, fmtDate, items, notice } from "./common.js";

await chrome("subjects");
const app = document.getElementById("app");
const tbody = el("tbody", {});
app.append(el("h1", {}, "Subjects"),
  el("p", { class: "sub" }, "Identified profiles and progress across sessions."),
  el("div", { class: "card" }, el("table", { id: "subjects" }, el("thead", {}, el("tr", {},
    ["Code", "Affected side", "Body mass", "Foot length", "Created"].map((h) => el("th", {}, h)))),
  tbody)));
(async () => {
  try {
    const rows = items(await api("/subjects"));
    tbody.replaceChildren(...(rows.length ? rows.map((s) => el("tr", {},
      el("td", {}, el("a", { href: `/subjects/${s.id}`, class: "subject-link" }, s.code || `#${s.id}`)),
      el("td", {}, s.affected_side ?? "—"), el("td", {}, fmt(s.body_mass_kg, 1, "kg")),
      el("td", {}, fmt(s.foot_length_m == null ? null : s.foot_length_m * 100, 1, "cm")),
      el("td", {}, fmtDate(s.created_at))))
      : [el("tr", {}, el("td", { colspan: 5, class: "muted" }, "No subject yet."))]));
  } catch (err) {
    notice(`Could not load subjects: ${err.message}`);
  }
})();
