// Subject: profile parameters with versions and provenance, the identification Bode plot,
// and progress across sessions (active torque, passive stiffness, range of motion, e).
import uPlot from "uplot";
import {
  api, chrome, claims, DEG, download, E_LABEL, E_TITLE, el, fmt, fmtDate, items, notice,
} from "./common.js";
import { identifiedPoints } from "./identification.js";
import { identifyUploadForm } from "./identify_upload.js";

await chrome("subjects");
const app = document.getElementById("app");
const subjectId = decodeURIComponent(location.pathname.split("/")[2] || "");
const stats = { progress: null, profiles: 0, bode: false, identified: null };
window.__talus = stats;

const head = el("div", {});
const profileSel = el("select", { id: "profile-version" });
const paramsBox = el("div", { class: "params", id: "params" });
const provBox = el("div", { id: "provenance", class: "muted" });
const bodeBox = el("div", { id: "bode" });
const progressBox = el("div", { id: "progress", class: "grid cols-2" });
const identBox = el("div", { id: "identified", class: "grid cols-2" });
const sessionsBody = el("tbody", {});

app.append(head,
  el("div", { class: "grid cols-2", style: "margin-bottom:1rem" },
    el("div", { class: "card" }, el("div", { class: "row", style: "justify-content:space-between" },
      el("h2", {}, "Identified profile"), el("label", {}, "Version", profileSel)),
    paramsBox, el("h2", { style: "margin-top:1rem" }, "Provenance"), provBox),
    el("div", { class: "card" }, el("h2", {}, "Identification: closed-loop frequency response"),
      bodeBox)),
  el("div", { class: "card", style: "margin-bottom:1rem" },
    el("div", { class: "row", style: "justify-content:space-between" },
      el("h2", {}, "Progress across sessions"),
      el("div", { class: "row" },
        el("button", { id: "export-progress-csv", class: "primary", onclick: () => exportProgress("csv") },
          "Export CSV"),
        el("button", { id: "export-progress-json", onclick: () => exportProgress("json") },
          "Export JSON"),
        el("button", { id: "export-progress-fhir", title: "HL7 FHIR R4 Bundle of Observations",
          onclick: () => exportProgress("fhir") }, "FHIR export"),
        el("button", { id: "progress-report-pdf", onclick: () => progressReport() },
          "Progress report (PDF)"))),
    progressBox),
  el("div", { class: "card", style: "margin-bottom:1rem" },
    el("h2", {}, "Identified stiffness and damping (95 % error bars)"),
    el("p", { class: "muted" }, "Blue: offline, identified from a perturbation recording · "
      + "orange, larger: online, tracked in a session's passive phases and accepted"),
    identBox),
  el("div", { class: "card" }, el("h2", {}, "Sessions"), el("table", { id: "subject-sessions" },
    el("thead", {}, el("tr", {}, ["Session", "Started", "Robot", "Estimator", "Status"]
      .map((h) => el("th", {}, h)))), sessionsBody)));

// ---- profile -----------------------------------------------------------------------------
const PARAMS = [
  ["inertia_kg_m2", "Inertia I", "kg·m²", 4],
  ["damping_nm_s_per_rad", "Damping B", "N·m·s/rad", 3],
  ["stiffness_nm_per_rad", "Stiffness K", "N·m/rad", 2],
  ["gravity.mass_kg", "Foot mass", "kg", 3],
  ["gravity.com_distance_m", "COM distance", "m", 4],
  ["friction.static_nm", "Static friction", "N·m", 2],
  ["friction.coulomb_nm", "Coulomb friction", "N·m", 2],
  ["friction.viscous_nm_s_per_rad", "Viscous friction", "N·m·s/rad", 3],
];
const get = (o, path) => path.split(".").reduce((a, k) => (a == null ? a : a[k]), o);
let profiles = [];

function showProfile(p) {
  const body = p.profile || {};
  const unc = (p.fit_quality && p.fit_quality.uncertainties) || {};
  paramsBox.replaceChildren(...PARAMS.filter(([k]) => get(body, k) != null).map(([k, label, unit, d]) =>
    el("div", { class: "param" }, el("div", { class: "k" }, label),
      el("div", { class: "v" }, fmt(get(body, k), d), el("span", { class: "u muted" }, ` ${unit}`)),
      unc[k] != null ? el("div", { class: "k" }, `± ${fmt(unc[k], d + 1)} (1 s.e.)`) : "")));
  const prov = body.provenance || {};
  const identified = prov.identified && typeof prov.identified === "object"
    && !Array.isArray(prov.identified)
    ? Object.entries(prov.identified).map(([part, r]) => `${part}${r && r.method ? ` — ${r.method}` : ""}`)
    : [].concat(prov.identified || []);
  provBox.replaceChildren(
    el("div", {}, `Version ${p.version} on robot ${p.robot_id} · source ${p.source || "—"} · ${
      fmtDate(p.created_at)}`),
    identified.length ? el("div", {}, `Identified: ${identified.join("; ")}`) : "",
    prov.defaulted ? el("div", {}, `Defaulted: ${[].concat(prov.defaulted).join(", ")}`) : "",
    p.recording ? el("div", {}, `Recording: ${p.recording.name || p.recording.path
      || JSON.stringify(p.recording).slice(0, 120)}`) : "",
    p.fit_quality && p.fit_quality.r2 != null ? el("div", {}, `Fit R² ${fmt(p.fit_quality.r2, 3)}`) : "");
  showBode(findBode(p));
}

/** The Bode data of a profile, wherever its provenance keeps it. */
function findBode(o, depth = 0) {
  if (!o || typeof o !== "object" || depth > 5) return null;
  if (Array.isArray(o.frequency_hz) && Array.isArray(o.magnitude_db)) return o;
  for (const v of Object.values(o)) {
    const b = findBode(v, depth + 1);
    if (b) return b;
  }
  return null;
}

let bodePlots = [];
function showBode(b) {
  bodePlots.forEach((p) => p.destroy());
  bodePlots = [];
  stats.bode = !!b;
  if (!b) {
    bodeBox.replaceChildren(el("p", { class: "muted" },
      "This profile version has no frequency-response data (not identified on this system)."));
    return;
  }
  bodeBox.replaceChildren();
  const w = Math.max(360, bodeBox.clientWidth - 10);
  const f = b.frequency_hz;
  const mk = (title, ylabel, meas, model) => {
    const box = el("div", { class: "plot" });
    bodeBox.append(box);
    bodePlots.push(new uPlot({
      title, width: w, height: 200,
      scales: { x: { time: false, distr: 3 } },
      axes: [{ label: "frequency (Hz)" }, { label: ylabel, size: 60 }],
      series: [{ label: "Hz" },
        { label: "measured", stroke: "#1f5fa8", width: 1.5, points: { show: false } },
        { label: "model", stroke: "#c0392b", width: 2, dash: [6, 3], points: { show: false } }],
    }, [f, meas, model || f.map(() => null)], box));
  };
  mk("Magnitude", "dB", b.magnitude_db, b.model_magnitude_db);
  mk("Phase", "deg", b.phase_deg, b.model_phase_deg);
}

profileSel.addEventListener("change", () => {
  const p = profiles.find((x) => String(x.id) === profileSel.value);
  if (p) showProfile(p);
});

// ---- progress ----------------------------------------------------------------------------
let progressRows = [];
const PROGRESS = [
  ["peak_active_nm", "Active torque (peak)", "N·m", 1],
  // measured in the session (its passive phases), as the reports give it; not the
  // profile's parameter (empty for a session on the nominal model)
  ["passive_stiffness_nm_per_rad", "Passive stiffness (measured)", "N·m/rad", 1],
  ["rom_rad", "Range of motion", "°", DEG],
  ["e_percent", E_LABEL, "%", 1],
];

/** One point per session out of the progress rows (one row per session and phase, plus
 * an ``all`` row per completed session): the ``all`` row when there is one, else the
 * session's phases combined (peak of peaks, widest range, mean e). */
function progressOf(resp) {
  const rows = items(resp.rows ? resp.rows : resp);
  const by = new Map();
  for (const r of rows) {
    if (!by.has(r.session_id)) by.set(r.session_id, []);
    by.get(r.session_id).push(r);
  }
  const num = (v) => (typeof v === "number" && Number.isFinite(v) ? v : null);
  const out = [];
  for (const [sid, rs] of by) {
    const all = rs.find((r) => r.mode === "all");
    const vals = (k) => rs.map((r) => num(r[k])).filter((v) => v !== null);
    const max = (k) => (vals(k).length ? Math.max(...vals(k)) : null);
    const mean = (k) => (vals(k).length ? vals(k).reduce((a, b) => a + b, 0) / vals(k).length : null);
    out.push({
      session_id: sid, started_at: rs[0].started_at, date: rs[0].date,
      peak_active_nm: all ? num(all.peak_active_nm) : max("peak_active_nm"),
      passive_stiffness_nm_per_rad: all && num(all.passive_stiffness_nm_per_rad) !== null
        ? num(all.passive_stiffness_nm_per_rad)
        : (vals("passive_stiffness_nm_per_rad")[0] ?? null),
      rom_rad: all ? num(all.rom_rad) : max("rom_rad"),
      e_percent: all ? num(all.e_percent) : mean("e_percent"),
    });
  }
  return out;
}

function showProgress(rows) {
  progressRows = rows;
  stats.progress = rows.length;
  stats.progressRows = rows;
  progressBox.replaceChildren();
  if (!rows.length) {
    progressBox.append(el("p", { class: "muted" }, "No completed session yet."));
    return;
  }
  const x = rows.map((_, i) => i + 1);
  const w = Math.max(320, (progressBox.clientWidth || 900) / 2 - 30);
  for (const [k, label, unit, scale] of PROGRESS) {
    const box = el("div", { class: "plot", title: k === "e_percent" ? E_TITLE : undefined });
    progressBox.append(box);
    const y = rows.map((r) => (r[k] == null ? null : r[k] * scale));
    // eslint-disable-next-line no-new
    new uPlot({
      title: `${label} (${unit})`, width: w, height: 190,
      scales: { x: { time: false } },
      axes: [{ label: "session", values: (u, vals) => vals.map((v) => {
        const r = rows[Math.round(v) - 1];
        return Number.isInteger(v) && r ? (r.date || `#${r.session_id}`) : "";
      }) }, { size: 55 }],
      series: [{ label: "session" }, { label, stroke: "#14497f", width: 2,
        points: { show: true, size: 8, fill: "#14497f" } }],
    }, [x, y], box);
  }
}

// ---- identified K and B across versions ------------------------------------------------------
const IDENT = [["k", "Stiffness K", "N·m/rad"], ["b", "Damping B", "N·m·s/rad"]];
const KIND_STYLE = { offline: { stroke: "#14497f" }, online: { stroke: "#c05a00" } };

/** uPlot hook: a vertical 95 % bar per point of each kind's series. */
function errorBars(bars) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.lineWidth = 1.5 * devicePixelRatio;
    bars.forEach((series, si) => {
      ctx.strokeStyle = KIND_STYLE[si === 0 ? "offline" : "online"].stroke;
      series.forEach((b, i) => {
        if (!b || !(b.hi > b.lo)) return;
        const x = u.valToPos(u.data[0][i], "x", true);
        const y0 = u.valToPos(b.lo, "y", true);
        const y1 = u.valToPos(b.hi, "y", true);
        ctx.beginPath();
        ctx.moveTo(x, y0); ctx.lineTo(x, y1);
        ctx.moveTo(x - 4, y0); ctx.lineTo(x + 4, y0);
        ctx.moveTo(x - 4, y1); ctx.lineTo(x + 4, y1);
        ctx.stroke();
      });
    });
    ctx.restore();
  };
}

function showIdentified(points) {
  stats.identified = points.length;
  identBox.replaceChildren();
  if (!points.length) {
    identBox.append(el("p", { class: "muted" }, "No identified profile version yet."));
    return;
  }
  const x = points.map((_, i) => i + 1);
  const w = Math.max(320, (identBox.clientWidth || 900) / 2 - 30);
  for (const [key, label, unit] of IDENT) {
    const box = el("div", { class: "plot", "data-param": key });
    identBox.append(box);
    const of = (kind) => points.map((p) => (p.kind === kind && p[key] ? p[key].value : null));
    const bars = ["offline", "online"].map((kind) => points.map((p) => (
      p.kind === kind ? p[key] : null)));
    const lo = Math.min(...points.map((p) => (p[key] ? p[key].lo : Infinity)));
    const hi = Math.max(...points.map((p) => (p[key] ? p[key].hi : -Infinity)));
    const pad = Math.max((hi - lo) * 0.15, Math.abs(hi) * 0.05, 1e-3);
    // eslint-disable-next-line no-new
    new uPlot({
      title: `${label} (${unit})`, width: w, height: 190,
      scales: { x: { time: false }, y: { range: [lo - pad, hi + pad] } },
      axes: [{ label: "profile version", values: (u, vals) => vals.map((v) => {
        const p = points[Math.round(v) - 1];
        return Number.isInteger(v) && p ? `v${p.version}${p.session_id ? ` (s${p.session_id})` : ""}`
          : "";
      }) }, { size: 55 }],
      series: [{ label: "version" },
        ...["offline", "online"].map((kind) => ({
          label: kind, stroke: KIND_STYLE[kind].stroke, width: 0,
          points: { show: true, size: kind === "online" ? 11 : 8,
            fill: KIND_STYLE[kind].stroke },
        }))],
      hooks: { draw: [errorBars(bars)] },
    }, [x, of("offline"), of("online")], box);
  }
}

async function exportProgress(format) {
  const ext = format === "fhir" ? "fhir.json" : format;
  try {
    await download(`/subjects/${subjectId}/progress`, `talus-subject-${subjectId}-progress.${ext}`,
      { format });
  } catch (err) {
    notice(`Export failed: ${err.message}`);
  }
}

async function progressReport() {
  try {
    await download(`/subjects/${subjectId}/report`,
      `talus-subject-${subjectId}-progress.pdf`, { format: "pdf" });
  } catch (err) {
    notice(`Report failed: ${err.message}`);
  }
}

// ---- header and edit (therapist, admin) ---------------------------------------------------
const canWrite = ["admin", "therapist"].includes((claims() || {}).role);

function showHead(s) {
  const line = el("p", { class: "sub", id: "subject-summary" }, `Affected side ${
    s.affected_side ?? "—"} · body mass ${fmt(s.body_mass_kg, 1, "kg")} · foot length ${
    fmt(s.foot_length_m == null ? null : s.foot_length_m * 100, 1, "cm")}${
    s.notes ? ` · ${s.notes}` : ""}`);
  head.replaceChildren(el("h1", {}, `Subject ${s.code || s.id}`), line);
  if (!canWrite) return;
  const mass = el("input", { id: "edit-body-mass", type: "number", step: "any",
    value: s.body_mass_kg ?? "" });
  // in cm, as the summary shows it (the API takes metres)
  const foot = el("input", { id: "edit-foot-length", type: "number", step: "any",
    value: s.foot_length_m == null ? "" : String(Math.round(s.foot_length_m * 1000) / 10) });
  const side = el("select", { id: "edit-side" },
    ...["left", "right", "both", "none"].map((v) => el("option", { value: v }, v)));
  if (s.affected_side) side.value = s.affected_side;
  const notes = el("input", { id: "edit-notes", value: s.notes ?? "" });
  const err = el("div", { id: "edit-subject-error", class: "notice error", role: "alert",
    hidden: true });
  const form = el("form", { id: "edit-subject", class: "controls card", hidden: true,
    style: "margin-bottom:1rem" },
    el("label", {}, "Body mass (kg)", mass), el("label", {}, "Foot length (cm)", foot),
    el("label", {}, "Affected side", side), el("label", {}, "Notes", notes),
    el("button", { id: "save-subject", class: "primary", type: "submit" }, "Save"),
    el("button", { type: "button", onclick: () => { form.hidden = true; } }, "Cancel"), err);
  const num = (i) => (i.value.trim() === "" ? null : Number(i.value));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    err.hidden = true;
    const body = { notes: notes.value.trim(), affected_side: side.value };
    if (num(mass) !== null) body.body_mass_kg = num(mass);
    if (num(foot) !== null) body.foot_length_m = num(foot) / 100;
    try {
      showHead(await api(`/subjects/${subjectId}`, { method: "PATCH", body }));
    } catch (e) {
      if (e.status === 401) return;
      err.textContent = `Could not save: ${e.message}`;
      err.hidden = false;
    }
  });
  line.append(" ", el("button", { id: "edit-subject-button", type: "button",
    onclick: () => { form.hidden = false; } }, "Edit"));
  head.append(form);
}

// ---- start -------------------------------------------------------------------------------
async function loadProfiles() {
  try {
    profiles = items(await api(`/subjects/${subjectId}/profiles`, { params: { limit: 1000 } }));
    stats.profiles = profiles.length;
    profileSel.replaceChildren(...profiles.slice().reverse().map((p) => el("option",
      { value: p.id }, `v${p.version} · ${p.robot_id} · ${p.source || ""}`)));
    showIdentified(identifiedPoints(profiles));
    if (profiles.length) showProfile(profiles[profiles.length - 1]);
    else {
      paramsBox.replaceChildren(el("p", { class: "muted" }, "No identified profile yet."));
      showBode(null);
    }
  } catch (err) {
    notice(`Could not load profiles: ${err.message}`);
  }
}

(async () => {
  try {
    showHead(await api(`/subjects/${subjectId}`));
  } catch (err) {
    notice(`Could not load subject ${subjectId}: ${err.message}`);
    return;
  }
  await loadProfiles();
  if (canWrite) {    // identification jobs: upload, progress, then the new version
    head.after(identifyUploadForm(subjectId, stats, () => loadProfiles()));
  }
  try {
    showProgress(progressOf(await api(`/subjects/${subjectId}/progress`)));
  } catch (err) {
    notice(`Could not load progress: ${err.message}`);
  }
  try {
    const rows = items(await api("/sessions", { params: { subject_id: subjectId } }));
    sessionsBody.replaceChildren(...rows.map((x) => el("tr", {},
      el("td", {}, el("a", { href: `/sessions/${x.id}` }, `#${x.id}`)),
      el("td", {}, fmtDate(x.started_at)), el("td", {}, x.robot_id), el("td", {}, x.estimator),
      el("td", {}, x.status))));
  } catch { /* the list is a convenience */ }
})();
