// Session review: the whole session in four plots with zoom and pan (the server
// decimates min/max per pixel column for the visible range), one shared time cursor that
// also moves the 3D view, the per-phase metrics, and CSV/JSON exports.
import uPlot from "uplot";
import {
  api, chrome, COLORS, DEG, download, el, fmt, fmtDate, notice, signCaption, softwareWebGL,
  timeOpts, E_LABEL, E_TITLE,
} from "./common.js";
import {
  ACTIVE_FILL, BAND_FILL, bandLegend, edge, heldShade, heldSpans, PASSIVE_FILL, pct,
  PROVEN_FILL, provenPoints,
} from "./bands.js";

await chrome("sessions");
const app = document.getElementById("app");
const sessionId = decodeURIComponent(location.pathname.split("/")[2] || "");
const stats = { loads: 0, range: null, points: 0, cursor: null };
window.__talus = stats;

// The session first: one that does not exist (or that this account may not see) gets a
// card saying so, and neither plots nor the 3D viewer start.
let session = null;
try {
  session = await api(`/sessions/${sessionId}`);
} catch (err) {
  if ([403, 404, 422].includes(err.status)) {
    stats.notFound = true;
    app.append(el("div", { class: "card", id: "session-not-found" },
      el("h1", {}, `Session ${sessionId} not found`),
      el("p", { class: "muted" }, "There is no such session, or this account may not see it. "),
      el("a", { href: "/sessions" }, "All sessions")));
  } else if (err.status !== 401) {
    notice(`Could not load session ${sessionId}: ${err.message}`);
  }
  await new Promise(() => {}); // stop here: nothing below (plots, 3D view) runs
}

// tooltips of the per-phase table's columns
const HEAD_TITLES = [undefined, undefined, undefined, E_TITLE, undefined, undefined, undefined,
  "Share of the phase in which the joint moved, so the ankle torque was observable; while "
  + "the joint is held by friction it is only known within the band.",
  "With a load cell: share of samples whose measured torque lies inside the 95 % interval "
  + "(about 95 % when the interval is calibrated)."];
const head = el("div", { id: "head" });
// the interruptions of the recording (estimation stopped, session interrupted), in words
const interruptionsBox = el("ul", { id: "interruptions", class: "interruptions", hidden: "" });
const plotsBox = el("div", { id: "plots" });
const metricsBody = el("tbody", {});
const slider = el("input", { type: "range", id: "cursor", min: "0", max: "1000", value: "0",
  style: "width:100%" });
const cursorLabel = el("span", { id: "cursor-t", class: "muted" }, "");
const rangeLabel = el("span", { id: "range", class: "muted" }, "");

const btn = (id, label, fn, cls = "") => el("button", { id, class: cls, onclick: fn }, label);
app.append(
  head, interruptionsBox,
  el("div", { class: "card controls", style: "margin-bottom:1rem" },
    btn("pan-left", "◀ Pan", () => pan(-0.5)), btn("pan-right", "Pan ▶", () => pan(0.5)),
    btn("zoom-in", "Zoom in", () => zoom(0.5)), btn("zoom-out", "Zoom out", () => zoom(2)),
    btn("zoom-reset", "Whole session", () => setRange(null)),
    rangeLabel, el("span", { class: "muted", style: "font-size:.85rem" },
      "drag: zoom · Ctrl+wheel: zoom · Shift+wheel: pan · double-click: whole session"),
    el("div", { class: "spacer" }),
    btn("export-csv", "Export CSV", () => exportAs("csv"), "primary"),
    btn("export-json", "Export JSON", () => exportAs("json")),
    btn("report-pdf", "Report (PDF)", () => reportPdf())),
  el("div", { class: "grid live-layout" },
    el("div", {}, plotsBox,
      el("div", { class: "card" }, el("div", { class: "row" }, el("b", {}, "Time cursor"), cursorLabel),
        slider)),
    el("div", { class: "grid" },
      el("div", { class: "card" }, el("h2", {}, "3D view at the cursor"),
        el("iframe", { class: "viewer", id: "viewer", title: "3D view at the time cursor",
          src: `/viewer/review/${encodeURIComponent(sessionId)}/${
            softwareWebGL() ? "?fixedDpr=0.5" : ""}` })),
      el("div", { class: "card" }, el("h2", {}, "Per-phase metrics"),
        el("table", { id: "metrics" }, el("thead", {}, el("tr", {},
          ["Phase", "Duration (s)", "RMSE (N·m)", `${E_LABEL} (%)`, "Lag (ms)",
            "Peak active (N·m)", "ROM (°)", "Observable (%)", "95 % coverage (%)"].map((h, i) =>
            el("th", { class: i ? "num" : "", title: HEAD_TITLES[i] }, h)))), metricsBody),
        el("div", { id: "phase-notes" })))));

// ---- plots -------------------------------------------------------------------------------
const H = 180;
const plotWidth = () => Math.max(400, plotsBox.clientWidth - 10);
let full = null; // [t0, t1] of the session
let view = null; // visible [t0, t1]
let data = null; // columns of the visible range
// the session's first sample time: the page shows times from it (0 s), as the report does
let T0 = 0;
let syncing = false;

const line = (label, stroke, extra = {}) => ({ label, stroke, width: 1.4, points: { show: false },
  ...extra });
const hooks = {
  setSelect: [(u) => {
    if (u.select.width < 4) return;
    const t0 = u.posToVal(u.select.left, "x");
    const t1 = u.posToVal(u.select.left + u.select.width, "x");
    u.setSelect({ left: 0, width: 0 }, false);
    setRange([t0, t1]);
  }],
  setCursor: [(u) => {
    if (syncing || u.cursor.idx == null) return;
    const t = u.data[0][u.cursor.idx];
    if (t != null) moveCursor(t, false);
  }],
};
const sync = uPlot.sync("review");
const mk = (title, ylabel, series, extra = {}) => {
  const box = el("div", { class: "plot" });
  plotsBox.append(box);
  return new uPlot(timeOpts(title, plotWidth(), H, series, {
    ylabel, ...extra, hooks, tOffset: () => T0,
    cursor: { y: false, sync: { key: sync.key }, drag: { x: true, y: false, setScale: false } },
  }), [[], ...series.map(() => [])], box);
};
// the spans in which no ankle torque was estimated (the worker stopped), on every plot
let gaps = [];
stats.gapsDrawn = 0;
const gapShade = {
  hooks: {
    drawClear: [(u) => {
      const { ctx, bbox } = u;
      const [xmin, xmax] = [u.scales.x.min, u.scales.x.max];
      let drawn = 0;
      ctx.save();
      ctx.fillStyle = "rgba(200, 30, 30, 0.16)";
      for (const [a, b] of gaps) {
        if (b < xmin || a > xmax) continue;
        const x0 = u.valToPos(Math.max(a, xmin), "x", true);
        const x1 = u.valToPos(Math.min(b, xmax), "x", true);
        ctx.fillRect(x0, bbox.top, Math.max(2, x1 - x0), bbox.height);
        drawn++;
      }
      ctx.restore();
      stats.gapsDrawn = Math.max(stats.gapsDrawn, drawn);
    }],
  },
};
const anglePlot = mk("Ankle angle and reference", "deg", [line("angle", COLORS.angle),
  line("reference", COLORS.ref, { dash: [6, 4] })], { plugins: [gapShade] });
plotsBox.append(signCaption());
// the spans held by friction in the visible range, and what the tests can see of the bands
let spans = [];
stats.heldDrawn = { ankle: 0, parts: 0 };
const shade = (name) => heldShade(() => spans, (n) => { stats.heldDrawn[name] = n; });
const plots = [
  anglePlot,
  mk("Robot torque", "N·m", [line("τ robot", COLORS.robot)], { plugins: [gapShade] }),
  // the proven range (series 4, 5) drawn lighter around the 95 % interval (2, 3), under
  // the load cell's line
  mk("Estimated ankle torque (95 % interval band, proven range around it) and load cell",
    "N·m", [line("τ ankle", COLORS.ankle), edge("95 % low"), edge("95 % high"),
      edge("proven low"), edge("proven high"),
      line("τ load cell", "#555", { width: 1, dash: [2, 3] })],
    { bands: [{ series: [5, 4], fill: PROVEN_FILL }, { series: [3, 2], fill: BAND_FILL }],
      plugins: [shade("ankle")] }),
  mk("Passive and active parts (95 % bands)", "N·m", [line("passive", COLORS.passive),
    line("active", COLORS.active), edge("passive low"), edge("passive high"),
    edge("active low"), edge("active high")],
  { bands: [{ series: [4, 3], fill: PASSIVE_FILL }, { series: [6, 5], fill: ACTIVE_FILL }],
    plugins: [shade("parts")] }),
];
plotsBox.append(bandLegend("band-legend"));
window.addEventListener("resize", () => {
  for (const p of plots) p.setSize({ width: plotWidth(), height: H });
});
plotsBox.addEventListener("dblclick", () => setRange(null));
// Ctrl+wheel zooms about the pointer, Shift+wheel pans (plain wheel scrolls the page).
let wheelTarget = null;
let wheelTimer = null;
plotsBox.addEventListener("wheel", (e) => {
  if (!(e.ctrlKey || e.metaKey || e.shiftKey) || !view) return;
  e.preventDefault();
  const cur = wheelTarget || view;
  const u = plots[0];
  const rect = u.over.getBoundingClientRect();
  const frac = Math.min(1, Math.max(0, (e.clientX - rect.left) / rect.width));
  const w = cur[1] - cur[0];
  const step = (e.deltaY || e.deltaX) > 0 ? 1 : -1;
  let next;
  if (e.shiftKey) {
    next = [cur[0] + step * 0.2 * w, cur[1] + step * 0.2 * w];
  } else {
    const nw = Math.min(full[1] - full[0], w * (step > 0 ? 1.25 : 0.8));
    const at = cur[0] + frac * w;
    next = [at - frac * nw, at + (1 - frac) * nw];
  }
  const nw = next[1] - next[0];
  if (next[0] < full[0]) next = [full[0], full[0] + nw];
  if (next[1] > full[1]) next = [full[1] - nw, full[1]];
  wheelTarget = next;
  clearTimeout(wheelTimer);
  wheelTimer = setTimeout(() => { const r = wheelTarget; wheelTarget = null; setRange(r); }, 120);
}, { passive: false });

/** Columns {name: array} from the samples JSON, whatever its envelope. */
function columns(resp) {
  const src = resp.columns && !Array.isArray(resp.columns) ? resp.columns
    : resp.data && !Array.isArray(resp.data) ? resp.data : resp;
  if (Array.isArray(src.t_s)) return src;
  const rows = Array.isArray(resp) ? resp : Array.isArray(resp.rows) ? resp.rows
    : Array.isArray(resp.samples) ? resp.samples : Array.isArray(resp.data) ? resp.data : [];
  if (rows.length && Array.isArray(rows[0]) && Array.isArray(resp.columns)) {
    const out = {};
    resp.columns.forEach((c, j) => { out[c] = rows.map((r) => r[j]); });
    return out;
  }
  const out = {};
  for (const r of rows) for (const [k, v] of Object.entries(r)) (out[k] ||= []).push(v);
  return out;
}

let loadSerial = 0;
async function setRange(r) {
  view = r ? [Math.max(full[0], r[0]), Math.min(full[1], r[1])] : full;
  const serial = ++loadSerial;
  // purpose "plot": drawing what is on screen is not an export (no audit row)
  const params = { format: "json", max_points: Math.round(plotWidth()), purpose: "plot" };
  if (r) { params.t0 = view[0]; params.t1 = view[1]; }
  try {
    const resp = await api(`/sessions/${sessionId}/samples`, { params });
    if (serial !== loadSerial) return;
    data = columns(resp);
    draw();
    stats.loads++;
  } catch (err) {
    notice(`Could not load samples: ${err.message}`);
  }
}

function draw() {
  const c = data;
  const t = c.t_s || [];
  const nul = (a) => a || t.map(() => null);
  const deg = (a) => nul(a).map((v) => (v == null ? null : v * DEG));
  const std = nul(c.tau_ankle_std_nm);
  const tau = nul(c.tau_ankle_nm);
  // the stored 95 % interval; a session recorded before it had one gets tau -+ 1.96 std
  const stored = c.tau_ankle_lo_nm && c.tau_ankle_lo_nm.some((v) => v != null);
  const lo = stored ? c.tau_ankle_lo_nm
    : tau.map((v, i) => (v == null || std[i] == null ? null : v - 1.96 * std[i]));
  const hi = stored ? c.tau_ankle_hi_nm
    : tau.map((v, i) => (v == null || std[i] == null ? null : v + 1.96 * std[i]));
  // the stored proven range; a session recorded before it has none (all null): not drawn
  const pmin = nul(c.tau_ankle_min_nm);
  const pmax = nul(c.tau_ankle_max_nm);
  spans = heldSpans(t, nul(c.held));
  stats.heldSpans = spans.length;
  stats.bandPoints = lo.reduce((n, v, i) => n + (v != null && hi[i] != null && hi[i] > v), 0);
  stats.provenPoints = provenPoints(lo, hi, pmin, pmax);
  const sets = [
    [t, deg(c.theta_rad), deg(c.theta_ref_rad)],
    [t, nul(c.tau_robot_nm)],
    [t, tau, lo, hi, pmin, pmax, nul(c.tau_ext_nm)],
    [t, nul(c.tau_passive_nm), nul(c.tau_active_nm), nul(c.tau_passive_lo_nm),
      nul(c.tau_passive_hi_nm), nul(c.tau_active_lo_nm), nul(c.tau_active_hi_nm)],
  ];
  plots.forEach((p, i) => {
    p.setData(sets[i], false);
    p.setScale("x", { min: view[0], max: view[1] });
  });
  stats.range = view.slice();
  stats.points = t.length;
  rangeLabel.textContent = `${fmt(view[0] - T0, 2)} – ${fmt(view[1] - T0, 2)} s · ${
    t.length} points`;
  const tc = stats.cursor ?? view[0];
  moveCursor(Math.min(Math.max(tc, view[0]), view[1]), true);
}

function pan(frac) {
  const w = view[1] - view[0];
  let t0 = view[0] + frac * w;
  t0 = Math.max(full[0], Math.min(full[1] - w, t0));
  setRange([t0, t0 + w]);
}
function zoom(f) {
  const mid = (view[0] + view[1]) / 2;
  const w = Math.min(full[1] - full[0], (view[1] - view[0]) * f);
  let t0 = Math.max(full[0], mid - w / 2);
  t0 = Math.min(t0, full[1] - w);
  setRange([t0, t0 + w]);
}

// ---- the shared time cursor, and the 3D view that follows it ----------------------------------
let posePending = null;
let poseTimer = null;
function moveCursor(t, fromSlider) {
  stats.cursor = t;
  const t_ = data.t_s || [];
  if (!t_.length) return;
  let i = 0;
  let lo = 0;
  let hi = t_.length - 1;
  while (lo <= hi) {
    const m = (lo + hi) >> 1;
    if (t_[m] < t) lo = m + 1; else hi = m - 1;
  }
  i = Math.min(t_.length - 1, lo);
  if (fromSlider) {
    syncing = true;
    for (const p of plots) p.setCursor({ left: p.valToPos(t_[i], "x"), top: 10 });
    syncing = false;
  }
  slider.value = String(Math.round(((t - view[0]) / (view[1] - view[0] || 1)) * 1000));
  const c = data;
  const v = (k) => (c[k] ? c[k][i] : null);
  cursorLabel.textContent = `t = ${fmt(t - T0, 3)} s · angle ${fmt(v("theta_rad") * DEG, 1)}° · ankle ${
    fmt(v("tau_ankle_nm"), 2)} N·m · passive ${fmt(v("tau_passive_nm"), 2)} N·m · active ${
    fmt(v("tau_active_nm"), 2)} N·m`;
  posePending = { theta_rad: v("theta_rad"), theta_ref_rad: v("theta_ref_rad"),
    tau_passive_nm: v("tau_passive_nm"), tau_active_nm: v("tau_active_nm") };
  if (!poseTimer) poseTimer = setTimeout(sendPose, 80);
}
async function sendPose() {
  poseTimer = null;
  const body = posePending;
  if (!body) return;
  posePending = null;
  try {
    await fetch(`/viewer/review/${encodeURIComponent(sessionId)}/pose`, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
    stats.posesSent = (stats.posesSent || 0) + 1;
  } catch { /* the 3D view is a convenience */ }
}
slider.addEventListener("input", () => {
  const t = view[0] + (Number(slider.value) / 1000) * (view[1] - view[0]);
  moveCursor(t, true);
});

/** JSON rows the export button asks for at most: a longer session (or zoomed range) is
 *  decimated to this many (each bucket's min and max kept, spikes survive) and says so in
 *  its "decimated" field; the CSV is always whole. */
const JSON_EXPORT_POINTS = 200000;
async function exportAs(format) {
  const params = { format, ...(format === "json" ? { max_points: JSON_EXPORT_POINTS } : {}) };
  if (view && full && (view[0] > full[0] || view[1] < full[1])) {
    // export what is on screen when zoomed, at full resolution
    params.t0 = view[0];
    params.t1 = view[1];
  }
  try {
    await download(`/sessions/${sessionId}/samples`, `talus-session-${sessionId}.${format}`, params);
  } catch (err) {
    notice(`Export failed: ${err.message}`);
  }
}

/** The session report (subject, phases, dynamometry metrics, plots) made by the server. */
async function reportPdf() {
  try {
    await download(`/sessions/${sessionId}/report`, `talus-session-${sessionId}.pdf`,
      { format: "pdf" });
  } catch (err) {
    notice(`Report failed: ${err.message}`);
  }
}

// ---- start -------------------------------------------------------------------------------
/** Where the estimates stopped (``estimation_lost`` to ``estimation_back``, the live feed's
 *  alarm) or the session was interrupted (to ``resumed``): a list and red spans on the plots. */
function interruptionSpans(s) {
  const ev = (s.events || []).slice().sort((a, b) => (a.t_s ?? 0) - (b.t_s ?? 0));
  const end = s.last_sample_t_s ?? null;
  const out = [];
  for (const [start, stop, what] of [["estimation_lost", "estimation_back", "Estimation stopped"],
    ["interrupted", "resumed", "Session interrupted"]]) {
    let open = null;
    for (const e of ev) {
      if (e.kind === start && open == null) open = e;
      else if (e.kind === stop && open != null) {
        out.push({ what, a: open.t_s, b: e.t_s ?? open.t_s, gap: e.payload?.gap_s });
        open = null;
      }
    }
    if (open != null) out.push({ what, a: open.t_s, b: end ?? open.t_s, gap: null, open: true });
  }
  return out.filter((x) => x.a != null).sort((x, y) => x.a - y.a);
}
function showInterruptions(s) {
  const list = interruptionSpans(s);
  gaps = list.filter((x) => x.what === "Estimation stopped").map((x) => [x.a, Math.max(x.b, x.a)]);
  stats.interruptions = list;
  const t0 = s.first_sample_t_s ?? 0;
  const box = document.getElementById("interruptions");
  if (!box) return;
  box.replaceChildren(...list.map((x) => el("li", {}, `${x.what} at ${fmt(x.a - t0, 1)} s${
    x.open ? " (not back before the end)" : ` for ${fmt(x.gap ?? x.b - x.a, 1)} s`}`)));
  box.hidden = list.length === 0;
}
function showMetrics(s) {
  const rows = (s.metrics || []).map((m) => el("tr", { class: m.label === "all" ? "current" : "" },
    el("td", {}, m.label === "all" ? "Whole session" : m.label ?? `phase ${m.phase_index}`),
    el("td", { class: "num" }, fmt(m.t_end_s != null && m.t_start_s != null
      ? m.t_end_s - m.t_start_s : null, 1)),
    el("td", { class: "num" }, fmt(m.rmse_nm, 3)),
    el("td", { class: "num" }, fmt(m.e_percent, 1)),
    el("td", { class: "num" }, fmt(m.lag_s == null ? null : m.lag_s * 1000, 1)),
    el("td", { class: "num" }, fmt(m.peak_active_nm, 2)),
    el("td", { class: "num" }, fmt(m.rom_rad == null ? null : m.rom_rad * DEG, 1)),
    el("td", { class: "num" }, fmt(pct(m.observable_share), 0)),
    el("td", { class: "num" }, fmt(pct(m.coverage_95), 0))));
  metricsBody.replaceChildren(...(rows.length ? rows
    : [el("tr", {}, el("td", { colspan: 9, class: "muted" }, "No metrics (no closed phase)."))]));
  // a phase mostly held by friction says what to do about it
  document.getElementById("phase-notes").replaceChildren(...(s.metrics || [])
    .filter((m) => m.note && m.label !== "all")
    .map((m) => el("p", { class: "phase-note" }, `${m.label}: ${m.note}`)));
}

(async () => {
  try {
    const s = session;
    stats.session = s;
    let subject = s.subject_id;
    try { subject = (await api(`/subjects/${s.subject_id}`)).code || subject; } catch { /* */ }
    // phases come from the robot's controller when it reported one, else marks
    const fromRobot = (s.events || []).some((e) => e.kind === "controller");
    const phases = (s.phases || []).map((p) => `${p.mode}${p.k_v != null ? ` (K_v ${p.k_v}${
      p.b_v != null ? `, B_v ${p.b_v}` : ""})` : ""} from ${fmt(p.t_start_s - (s.first_sample_t_s
      ?? 0), 3)} s`);
    head.replaceChildren(
      el("h1", {}, `Session #${s.id}`),
      el("p", { class: "sub" }, el("a", { href: `/subjects/${s.subject_id}` }, `Subject ${subject}`),
        ` · robot ${s.robot_id} · ${s.estimator} · `,
        // the model the torque was estimated with: a profile version, or the nominal model
        el("span", { id: "profile-used" }, s.profile_version ? `profile v${s.profile_version}`
          : "nominal model (no profile)"),
        ` · started ${fmtDate(s.started_at)} · `,
        el("span", { class: `pill ${s.status === "completed" ? "ok" : "warn"}` }, s.status),
        phases.length ? ` · phases${fromRobot ? " (from the robot's controller)" : ""}: ${
          phases.join(", ")}` : ""));
    showMetrics(s);
    showInterruptions(s);
    const t0 = s.first_sample_t_s ?? 0;
    T0 = t0;
    const t1 = s.last_sample_t_s ?? t0 + 1;
    full = [t0, t1 > t0 ? t1 : t0 + 1];
    await setRange(null);
  } catch (err) {
    notice(`Could not load session ${sessionId}: ${err.message}`);
  }
})();
