// Sessions: a filterable list of stored sessions, each opening its review page.
import { api, chrome, el, fmt, fmtDate, items, notice } from "./common.js";

await chrome("sessions");
const app = document.getElementById("app");
const subjectSel = el("select", { id: "f-subject" }, el("option", { value: "" }, "All subjects"));
const robotIn = el("input", { id: "f-robot", placeholder: "any robot", style: "width:9rem" });
const statusSel = el("select", { id: "f-status" },
  ["", "live", "completed", "interrupted"].map((s) => el("option", { value: s }, s || "Any status")));
const sinceIn = el("input", { id: "f-since", type: "date" });
const untilIn = el("input", { id: "f-until", type: "date" });
const tbody = el("tbody", {});
const subjects = new Map();

app.append(
  el("h1", {}, "Sessions"),
  el("p", { class: "sub" }, "Stored therapy sessions. Open one to review its plots and metrics."),
  el("div", { class: "card controls", style: "margin-bottom:1rem" },
    el("label", {}, "Subject", subjectSel), el("label", {}, "Robot", robotIn),
    el("label", {}, "Status", statusSel), el("label", {}, "From", sinceIn),
    el("label", {}, "To", untilIn),
    el("button", { class: "primary", id: "f-apply", onclick: () => load() }, "Filter")),
  el("div", { class: "card" }, el("table", { id: "sessions" },
    el("thead", {}, el("tr", {}, ["Session", "Subject", "Robot", "Estimator", "Started",
      "Duration", "Samples", "Status"].map((h) => el("th", {}, h)))), tbody),
  el("p", { class: "muted", id: "sessions-count" }, "")));

async function load() {
  notice("");
  const params = {
    subject_id: subjectSel.value, robot_id: robotIn.value.trim(), status: statusSel.value,
    since: sinceIn.value ? `${sinceIn.value}T00:00:00` : "",
    until: untilIn.value ? `${untilIn.value}T23:59:59` : "",
  };
  try {
    const resp = await api("/sessions", { params, raw: true });
    const rows = items(await resp.json());
    // the list is paged: say when there is more than the page shows
    const total = Number(resp.headers.get("X-Total-Count") ?? rows.length);
    const count = document.getElementById("sessions-count");
    if (count) {
      count.textContent = total > rows.length
        ? `Showing the newest ${rows.length} of ${total} sessions; narrow the filters to see the others.`
        : `${total} session${total === 1 ? "" : "s"}.`;
    }
    tbody.replaceChildren(...(rows.length ? rows.map(row)
      : [el("tr", {}, el("td", { colspan: 8, class: "muted" }, "No session matches."))]));
  } catch (err) {
    notice(`Could not load sessions: ${err.message}`);
  }
}

function row(s) {
  const dur = s.last_sample_t_s != null && s.first_sample_t_s != null
    ? s.last_sample_t_s - s.first_sample_t_s : null;
  const status = s.status || "";
  return el("tr", {},
    el("td", {}, el("a", { href: `/sessions/${s.id}`, class: "session-link" }, `#${s.id}`)),
    el("td", {}, subjects.get(s.subject_id) || s.subject_id),
    el("td", {}, s.robot_id), el("td", {}, s.estimator),
    el("td", {}, fmtDate(s.started_at)),
    el("td", {}, dur == null ? "—" : `${fmt(dur, 0)} s`),
    el("td", { class: "num" }, s.n_samples ?? "—"),
    el("td", {}, el("span", { class: `pill ${status === "completed" ? "ok"
      : status === "live" ? "rec" : "warn"}` }, status)));
}

(async () => {
  try {
    for (const s of items(await api("/subjects", { params: { limit: 1000 } }))) {
      subjects.set(s.id, s.code || `Subject ${s.id}`);
      subjectSel.append(el("option", { value: s.id }, s.code || `Subject ${s.id}`));
    }
  } catch { /* shown by load() */ }
  await load();
})();
