// Live monitor of one robot: controls, alerts, readouts, four live plots, phase metrics,
// and the 3D view. Data arrive on /ws/live/{robot_id} (see server/dashboard/live_feed.py).
import uPlot from "uplot";
import {
  api, chrome, claims, COLORS, DEG, el, fmt, items, notice, signCaption, softwareWebGL, timeOpts,
  E_LABEL, E_TITLE,
} from "./common.js";
import { RobotController } from "./controller.js";
import { Gains } from "./gains.js";
import { trackedText } from "./identification.js";
import {
  ACTIVE_FILL, BAND_FILL, bandLegend, edge, heldShade, heldSpans, PASSIVE_FILL, pct,
  PROVEN_FILL, provenPoints,
} from "./bands.js";

const WINDOW_S = 10;
const OBSERVABLE_TITLE = "Share of the phase in which the joint moved, so the ankle torque "
  + "was observable; while the joint is held by friction it is only known within the band.";
const COVERAGE_TITLE = "With a load cell: share of samples whose measured torque lies inside "
  + "the 95 % interval (about 95 % when the interval is calibrated).";
const PHASES = ["passive", "active-1", "active-2", "active-3"];
const ESTIMATORS = ["kalman", "kalman-momentum", "momentum"];   // the first is the default

await chrome("live");
// Who may run sessions and drive the robot: the roles of session:run (server/auth/security.py's
// POLICY; the server refuses the others whatever the page does). A role without it watches:
// its controls are disabled, with the reason on hover, and the page sends nothing for it.
const ROLE = (claims() || {}).role || "";
const MAY_RUN = ["admin", "therapist"].includes(ROLE);
const READ_ONLY = `Your role (${ROLE || "unknown"}) may watch the robot but not run `
  + "sessions or drive the robot; a therapist does that.";
const app = document.getElementById("app");
const robotFromPath = decodeURIComponent(location.pathname.split("/")[2] || "");

// ---- stats for tests and the browser benchmark -------------------------------------------
const stats = { frames: 0, draws: 0, fps: 0, lags: [], state: null, connected: false,
  lastDraw: 0, alerts: [] };
window.__talus = stats;

// ---- layout ------------------------------------------------------------------------------
const banner = el("div", { class: "alert-banner", id: "alert-banner", role: "alert", hidden: true },
  el("span", { class: "icon" }, "⚠"), el("span", { class: "msg", id: "alert-text" }),
  el("button", { id: "alert-ack", onclick: () => acknowledge() }, "Acknowledge"));
document.querySelector(".topbar").after(banner);
// Estimation lost (a high-priority alarm of the live feed: the worker's estimates stopped
// while the robot still sends samples): its own banner, in the page only while it lasts,
// then a short "Estimation back" status line.
const estBox = el("div", { id: "estimation-box" });
banner.after(estBox);

const robotSel = el("select", { id: "robot", onchange: (e) => {
  location.href = `/live/${encodeURIComponent(e.target.value)}`;
} });
const subjectSel = el("select", { id: "subject" }, el("option", { value: "" }, "— choose —"));
const estimatorSel = el("select", { id: "estimator" },
  ESTIMATORS.map((n) => el("option", { value: n }, n)));
const startBtn = el("button", { class: "primary", id: "start", onclick: () => startRecording() },
  "● Start recording");
const stopBtn = el("button", { class: "danger", id: "stop", disabled: true,
  onclick: () => stopRecording() }, "■ Stop recording");
const recPill = el("span", { class: "pill", id: "rec-state" }, "Not recording");
const connPill = el("span", { class: "conn", id: "conn" }, "Connecting…");

const phaseButtons = PHASES.map((p) => el("button", {
  class: "phase", "data-phase": p, onclick: () => markPhase(p),
}, p));
// the robot's controller: commands when it takes them, its acknowledged state
const robotCtl = new RobotController(robotFromPath, stats, (s) => showController(s),
  MAY_RUN ? "" : READ_ONLY);
// K_v and B_v: sent by Apply or Enter, and with each phase button; a value typed but not
// sent is marked; resuming after a stop asks for them (web/src/gains.js)
const gains = new Gains(robotFromPath, robotCtl, MAY_RUN ? "" : READ_ONLY);

const readout = (id, label, unit) => el("div", { class: "readout", "data-of": id },
  el("div", { class: "k" }, label),
  el("div", {}, el("span", { class: "v", id }, "—"), el("span", { class: "u" }, unit)),
  el("div", { class: "age", id: `${id}-age` }, ""));

app.append(
  el("div", { class: "row", style: "justify-content:space-between;margin-bottom:.8rem" },
    el("div", {},
      el("h1", {}, "Live monitor ", el("span", { class: "muted", id: "robot-title" }, robotFromPath),
        // whose data: the subject of the session being recorded (from the session itself)
        el("span", { class: "rec-subject", id: "rec-subject", hidden: "" }, "")),
      el("p", { class: "sub" }, "Angle, robot torque and estimated ankle torque, 10 s window.")),
    el("div", { class: "row" }, connPill, recPill,
      // the robot's own stop, apart from the recording's controls
      el("div", { class: "robot-stop-box" }, robotCtl.stopButton))),
  el("div", { class: "card controls", style: "margin-bottom:1rem" },
    el("label", {}, "Robot", robotSel),
    el("label", {}, "Subject", subjectSel),
    el("label", {}, "Estimator", estimatorSel),
    startBtn, stopBtn,
    el("div", { class: "spacer" }),
    gains.box,
    el("div", { class: "row", id: "phases" }, phaseButtons), robotCtl.box),
  el("div", { class: "readouts", style: "margin-bottom:1rem" },
    readout("r-angle", "Ankle angle", "°"),
    readout("r-ref", "Reference", "°"),
    readout("r-robot", "Robot torque", "N·m"),
    readout("r-ankle", "Ankle torque (est.)", "N·m"),
    readout("r-active", "Active part", "N·m")),
  el("div", { class: "grid live-layout" },
    el("div", { id: "plots" }),
    el("div", { class: "grid" },
      el("div", { class: "card" }, el("h2", {}, "Robot state"),
        el("div", { class: "state" },
          el("div", {}, "Link", el("b", { id: "s-alive" }, "—")),
          el("div", {}, "Samples/s", el("b", { id: "s-rate" }, "—")),
          el("div", {}, "Gaps", el("b", { id: "s-gaps" }, "—")),
          el("div", {}, "Rejected", el("b", { id: "s-rejected" }, "—"))),
        el("p", { class: "muted", id: "s-worker", style: "margin:.6rem 0 0" }, ""),
        // the worker's online identification: tracked K and B, 95 % bands
        el("p", { class: "muted", id: "s-ident", style: "margin:.3rem 0 0" }, ""),
        // does the robot still fit the session's profile? (the worker's profile check)
        el("p", { class: "profile-check", id: "s-profile", hidden: "" }, ""),
        // the robot's own page: its daily robot checks, and the button that runs one
        robotFromPath ? el("p", { class: "muted", style: "margin:.3rem 0 0" },
          el("a", { href: `/robots/${encodeURIComponent(robotFromPath)}`, id: "robot-page-link" },
            "Robot checks (friction, gravity)")) : null),
      el("div", { class: "card", id: "view3d" }, el("div", { class: "row",
        style: "justify-content:space-between" }, el("h2", {}, "3D view"),
      el("button", { class: "ghost", id: "toggle-3d", onclick: () => toggle3d() }, "Hide"))),
      el("div", { class: "card" }, el("h2", {}, "Phase metrics (RMSE vs load cell; e eq. 5.1, RMS vs robot torque)"),
        el("table", { id: "metrics" },
          el("thead", {}, el("tr", {}, el("th", {}, "Phase"), el("th", { class: "num" }, "Start (s)"),
            el("th", { class: "num" }, "RMSE (N·m)"), el("th", { class: "num", title: E_TITLE }, `${E_LABEL} (%)`),
            el("th", { class: "num", title: OBSERVABLE_TITLE }, "Observable (%)"),
            el("th", { class: "num", title: COVERAGE_TITLE }, "95 % coverage (%)"))),
          el("tbody", {})),
        el("div", { id: "phase-notes" })),
      el("div", { class: "card" }, el("h2", {}, "Alerts"),
        el("table", { id: "alert-log" }, el("tbody", {}, el("tr", {},
          el("td", { class: "muted" }, "No alerts."))))))));

// ---- 3D view (an iframe of the viser client, proxied under /viewer/ behind the login) ----
const view3dParam = new URLSearchParams(location.search).get("view3d");
const softwareGL = softwareWebGL();
const software3d = view3dParam === null && softwareGL;
let show3d = !!robotFromPath && (view3dParam === "1" || (view3dParam !== "0" && !software3d));
function toggle3d(on = !show3d) {
  show3d = on;
  const card = document.getElementById("view3d");
  card.querySelector("iframe")?.remove();
  card.querySelector(".muted")?.remove();
  document.getElementById("toggle-3d").textContent = on ? "Hide" : "Show";
  card.append(on ? el("iframe", { class: "viewer", id: "viewer", title: "3D view of the ankle",
    // drawn in software: a fixed, low pixel ratio keeps its cost down (viser's fixedDpr)
    src: `/viewer/live/${encodeURIComponent(robotFromPath)}/${softwareGL ? "?fixedDpr=0.5" : ""}` })
    : el("p", { class: "muted" }, software3d
      ? "3D view paused: this computer draws 3D without a graphics processor, which would "
        + "slow the live plots. Press Show to open it anyway."
      : "3D view hidden (it saves processor time on slow computers)."));
}
toggle3d(show3d);

// ---- plots -------------------------------------------------------------------------------
const plotsBox = document.getElementById("plots");
const plotWidth = () => Math.max(400, plotsBox.clientWidth - 10);
const H = 190;
const mk = (title, ylabel, series, extra = {}) => {
  const box = el("div", { class: "plot" });
  plotsBox.append(box);
  const data = [[], ...series.map(() => [])];
  return new uPlot(timeOpts(title, plotWidth(), H, series, { ylabel, ...extra }), data, box);
};
const line = (label, stroke, extra = {}) => ({ label, stroke, width: 1.6, points: { show: false },
  ...extra });
const anglePlot = mk("Ankle angle and reference", "deg", [line("angle", COLORS.angle),
  line("reference", COLORS.ref, { dash: [6, 4] })]);
plotsBox.append(signCaption());
// the spans held by friction in the window, and what the tests can see of the bands
let spans = [];
stats.heldDrawn = { ankle: 0, parts: 0 };
stats.bandPoints = 0;
stats.provenPoints = 0;
const shade = (name) => heldShade(() => spans, (n) => { stats.heldDrawn[name] = n; });
const plots = {
  angle: anglePlot,
  robot: mk("Robot torque", "N·m", [line("τ robot", COLORS.robot)]),
  // the proven range (series 4, 5) drawn lighter around the 95 % interval (2, 3)
  ankle: mk("Estimated ankle torque (95 % interval band, proven range around it)", "N·m", [
    line("τ ankle", COLORS.ankle), edge("95 % low"), edge("95 % high"), edge("proven low"),
    edge("proven high")],
  { bands: [{ series: [5, 4], fill: PROVEN_FILL }, { series: [3, 2], fill: BAND_FILL }],
    plugins: [shade("ankle")] }),
  parts: mk("Passive and active parts (95 % bands)", "N·m", [line("passive", COLORS.passive),
    line("active", COLORS.active), edge("passive low"), edge("passive high"),
    edge("active low"), edge("active high")],
  { bands: [{ series: [4, 3], fill: PASSIVE_FILL }, { series: [6, 5], fill: ACTIVE_FILL }],
    plugins: [shade("parts")] }),
};
plotsBox.append(bandLegend("band-legend"));
window.addEventListener("resize", () => {
  for (const p of Object.values(plots)) p.setSize({ width: plotWidth(), height: H });
});

// Growing column buffers, trimmed to the window.
class Cols {
  constructor(n) { this.cols = Array.from({ length: n }, () => []); }
  push(row) { row.forEach((v, i) => this.cols[i].push(v)); }
  trim(tMin) {
    const x = this.cols[0];
    let k = 0;
    while (k < x.length && x[k] < tMin) k++;
    if (k > 0) for (const c of this.cols) c.splice(0, k);
  }
  get last() { const x = this.cols[0]; return x.length ? x[x.length - 1] : null; }
}
const sBuf = new Cols(4); // t, theta(deg), ref(deg), tau_robot
const eBuf = new Cols(13); // t, tau, lo, hi, pas, act, plo, phi, alo, ahi, held, min, max
let dirty = false;
let newBuckets = []; // bucket starts first shown in the next draw (latency)
let latest = {};

function onData(f) {
  stats.frames++;
  const w = f.w;
  if (f.s) {
    const { t, theta, theta_ref: ref, tau_robot: tr } = f.s;
    for (let i = 0; i < t.length; i++) {
      for (const j of [0, 1]) {
        const k = 2 * i + j;
        sBuf.push([t[i] + j * w / 2, theta[k] == null ? null : theta[k] * DEG,
          ref[k] == null ? null : ref[k] * DEG, tr[k]]);
      }
      newBuckets.push(t[i]);
    }
    const k = theta.length - 1;
    latest.theta = theta[k]; latest.ref = ref[k]; latest.robot = tr[k];
  }
  if (f.e) {
    const { t, tau, lo, hi, pas, act } = f.e;
    const none = t.map(() => null);
    // an older worker (kind 5) or server sends no proven range: none is drawn
    const {
      plo = none, phi = none, alo = none, ahi = none, held = none, min = none, max = none,
    } = f.e;
    for (let i = 0; i < t.length; i++) {
      for (const j of [0, 1]) {
        const k = 2 * i + j;
        eBuf.push([t[i] + j * w / 2, tau[k], lo[i], hi[i], pas[k], act[k], plo[i], phi[i],
          alo[i], ahi[i], held[i], min[i], max[i]]);
      }
    }
    const k = tau.length - 1;
    latest.ankle = tau[k]; latest.active = act[k];
  }
  const tEnd = Math.max(sBuf.last ?? -Infinity, eBuf.last ?? -Infinity);
  stats.lastT = tEnd;
  sBuf.trim(tEnd - WINDOW_S);
  eBuf.trim(tEnd - WINDOW_S);
  // a display running behind the robot must say so (clocks: NTP-synchronised machines)
  const behind = f.sent ? Date.now() / 1000 - f.sent : 0;
  stats.behind = behind;
  if (f.st) showEstimation(f.st.estimation);
  if (connected) {
    // "Live" only while the robot sends: a connected page of a silent robot says so, and
    // one whose estimates stopped says that instead
    if (f.st) robotAlive = !!(f.st.alive || f.st.rate_hz > 0);
    const late = behind > 1.0;
    const [cls, text] = !robotAlive ? ["bad", "● Connected — no signal from the robot"]
      : estimationLost ? ["bad", "■ Estimation stopped"]
        : late ? ["warn", `● Live — display ${behind.toFixed(1)} s behind`] : ["ok", "● Live"];
    if (connPill.className !== `conn pill ${cls}`) connPill.className = `conn pill ${cls}`;
    if (connPill.textContent !== text) connPill.textContent = text;
  }
  if (f.st) {
    stats.state = f.st;
    const now = performance.now();
    if (now - lastStateShown > 250) { // the state panel and metrics need no 50 Hz
      lastStateShown = now;
      showState(f.st);
    }
  }
  dirty = true;
}

let fpsCount = 0;
let fpsT0 = performance.now();
function draw() {
  requestAnimationFrame(draw);
  const now = performance.now();
  if (now - fpsT0 >= 1000) {
    stats.fps = (fpsCount * 1000) / (now - fpsT0);
    fpsCount = 0;
    fpsT0 = now;
  }
  if (!dirty) return;
  dirty = false;
  const [st, th, rf, tr] = sBuf.cols;
  const [et, tau, lo, hi, pas, act, plo, phi, alo, ahi, held, pmin, pmax] = eBuf.cols;
  spans = heldSpans(et, held);
  stats.heldSpans = spans.length;
  stats.bandPoints = lo.reduce((n, v, i) => n + (v != null && hi[i] != null && hi[i] > v), 0);
  stats.provenPoints = provenPoints(lo, hi, pmin, pmax);
  plots.angle.setData([st, th, rf]);
  plots.robot.setData([st, tr]);
  plots.ankle.setData([et, tau, lo, hi, pmin, pmax]);
  plots.parts.setData([et, pas, act, plo, phi, alo, ahi]);
  setText("r-angle", fmt(latest.theta == null ? null : latest.theta * DEG, 1));
  setText("r-ref", fmt(latest.ref == null ? null : latest.ref * DEG, 1));
  setText("r-robot", fmt(latest.robot, 2));
  setText("r-ankle", fmt(latest.ankle, 2));
  setText("r-active", fmt(latest.active, 2));
  fpsCount++;
  stats.draws++;
  const wall = Date.now() / 1000;
  stats.lastDraw = wall;
  for (const b of newBuckets) stats.lags.push([b, wall]);
  if (stats.lags.length > 20000) stats.lags.splice(0, stats.lags.length - 20000);
  newBuckets = [];
}
requestAnimationFrame(draw);

function setText(id, text) {
  const e = document.getElementById(id);
  if (e && e.textContent !== text) e.textContent = text;
}

// ---- robot state, metrics ----------------------------------------------------------------
let currentPhase = null;
let lastStateShown = 0;
function showState(st) {
  const alive = document.getElementById("s-alive");
  const rate = st.rate_hz || 0;
  const ok = st.alive || rate > 0;
  if (alive.dataset.ok !== String(ok)) {
    alive.dataset.ok = String(ok);
    alive.replaceChildren(el("span", { class: `pill ${ok ? "ok" : "bad"}` },
      ok ? "alive" : "no signal"));
  }
  const w = st.status || {};
  const workerRejected = Object.values(w.rejected || {}).reduce((a, b) => a + (b || 0), 0);
  setText("s-rate", rate ? rate.toFixed(0) : "0");
  setText("s-gaps", String(Math.max(st.gaps ?? 0, w.gaps ?? 0)));
  setText("s-rejected", String((st.rejected ?? 0) + workerRejected));
  // a worker's status older than 3 s is not believed: it died or hangs
  const statusAge = w.wall_time ? Date.now() / 1000 - w.wall_time : 0;
  const notice = st.notice && st.notice.message ? ` · ${new Date(st.notice.wall_time * 1000)
    .toLocaleTimeString()}: ${st.notice.message}` : "";
  const stale = statusAge > 3 ? `No estimating worker for ${statusAge.toFixed(0)} s (last: ${
    w.worker_id || "?"})` : null;
  setText("s-worker", (stale || (w.state
    ? `Estimator ${w.estimator || "—"} · worker ${w.state}${w.recording ? ` · recording session ${
      w.session_id}` : ""}${w.queue_depth ? ` · queue ${w.queue_depth}` : ""}`
    : "No status from the estimation worker.")) + notice);
  setText("s-ident", stale ? "" : trackedText(w.identification));
  showProfileCheck(stale ? null : w.profile_check);
  // an alert raised before this page opened still shows (the worker lists active kinds)
  for (const kind of w.alerts_active || []) {
    if (!activeAlerts.has(kind)) {
      activeAlerts.set(kind, { kind, priority: "high", message: `${plainKind(kind)} (active)` });
      unacked = true;
      renderBanner();
    }
  }
  const tbody = document.querySelector("#metrics tbody");
  if (stored) return;   // after Stop: the stored metrics, which no longer change
  // only a recording has a current phase: after Stop the last one is closed
  const rows = (st.phases || []).slice().reverse().map((p, i) => el("tr",
    { class: i === 0 && session ? "current" : "" },
    el("td", {}, p.name + (i === 0 && session ? " (current)" : "")),
    el("td", { class: "num" }, fmt(p.t_start, 1)),
    el("td", { class: "num" }, fmt(p.rmse_nm, 3)),
    el("td", { class: "num" }, fmt(p.e_percent, 1)),
    el("td", { class: "num" }, fmt(pct(p.observable_share), 0)),
    el("td", { class: "num" }, fmt(pct(p.coverage_95), 0))));
  const sig = JSON.stringify([!!session, st.phases || []]);
  if (tbody.dataset.sig !== sig) {
    tbody.dataset.sig = sig;
    tbody.replaceChildren(...(rows.length ? rows
      : [el("tr", {}, el("td", { colspan: 6, class: "muted" }, "No phase marked yet."))]));
    // a phase mostly held by friction says what to do about it
    // advice: a low-priority message (cyan), not an alarm
    document.getElementById("phase-notes").replaceChildren(...(st.phases || []).filter((p) => p.note)
      .slice(-3).map((p) => el("p", { class: "phase-note advice-low", "data-priority": "low" },
        `${p.name}: ${p.note}`)));
  }
}

// After Stop the table shows the session's stored per-phase metrics (computed by the
// store from every recorded sample), not the running figures: fetched at once and again
// once the samples still in flight (accepted for 3 s after Stop) are in.
let stored = null;
const STORED_AGAIN_MS = 4000;
async function showStored(sessionId) {
  stored = { id: sessionId };
  const table = document.getElementById("metrics");
  table.dataset.stored = "pending";
  for (const final of [false, true]) {
    if (final) await new Promise((r) => { setTimeout(r, STORED_AGAIN_MS); });
    if (!stored || stored.id !== sessionId) return;   // a new recording started
    try {
      const s = await api(`/sessions/${sessionId}`);
      const byPhase = new Map((s.phases || []).map((p) => [p.id, p]));
      const rows = (s.metrics || []).filter((m) => m.phase_id != null).reverse()
        .map((m) => el("tr", {},
          el("td", {}, `${m.label} (stored)`),
          el("td", { class: "num" }, fmt(byPhase.get(m.phase_id)?.t_start_s, 1)),
          el("td", { class: "num" }, fmt(m.rmse_nm, 3)),
          el("td", { class: "num" }, fmt(m.e_percent, 1)),
          el("td", { class: "num" }, fmt(m.observable_share == null ? null
            : 100 * m.observable_share, 0)),
          el("td", { class: "num" }, fmt(m.coverage_95 == null ? null : 100 * m.coverage_95, 0))));
      if (!stored || stored.id !== sessionId) return;
      document.querySelector("#metrics tbody").replaceChildren(...(rows.length ? rows
        : [el("tr", {}, el("td", { colspan: 6, class: "muted" }, "No phase was stored."))]));
      table.dataset.stored = final ? "final" : "first";
    } catch (err) {
      if (err.status !== 401) notice(`Could not load the stored metrics: ${err.message}`);
    }
  }
}

// ---- estimation lost -----------------------------------------------------------------------
let estimationLost = false;
let backTimer = null;
const ESTIMATE_READOUTS = ["r-ankle", "r-active"];
function showEstimation(est) {
  if (!est) return;
  const lost = est.ok === false;
  stats.estimation = est;
  if (lost) {
    const age = est.age_s != null ? est.age_s : 0;
    for (const id of ESTIMATE_READOUTS) {
      document.querySelector(`.readout[data-of="${id}"]`)?.classList.add("stale");
      setText(`${id}-age`, `last estimate ${age.toFixed(0)} s ago`);
    }
    let box = document.getElementById("estimation-banner");
    if (!box) {
      clearTimeout(backTimer);
      box = el("div", { class: "alert-banner high", id: "estimation-banner", role: "alert" },
        el("span", { class: "icon" }, "■"),
        el("span", { class: "msg" }, el("b", {}, "Estimation stopped. "),
          el("span", { id: "estimation-text" }, "")));
      estBox.replaceChildren(box);
    }
    setText("estimation-text", `No ankle-torque estimate for ${age.toFixed(0)} s: the torque `
      + "readouts and plots are frozen, the robot keeps running. The estimation worker "
      + "restarts by itself; if it is not back within a minute, stop the robot.");
  } else if (estimationLost) {
    for (const id of ESTIMATE_READOUTS) {
      document.querySelector(`.readout[data-of="${id}"]`)?.classList.remove("stale");
      setText(`${id}-age`, "");
    }
    estBox.replaceChildren(el("div", { class: "status-line ok", id: "estimation-back",
      role: "status" }, `Estimation back at ${new Date().toLocaleTimeString()}.`));
    backTimer = setTimeout(() => estBox.replaceChildren(), 15000);
  }
  if (lost !== estimationLost) {
    document.title = lost ? `■ Estimation stopped · ${baseTitle}` : (activeAlerts.size
      ? `⚠ ALERT · ${baseTitle}` : baseTitle);
  }
  estimationLost = lost;
}

// ---- alerts ------------------------------------------------------------------------------
// After IEC 60601-1-8: each alert has a priority (high red, medium yellow, low cyan); a
// high-priority one latches: cleared, it stays in the banner until acknowledged. The log
// keeps every alert, acknowledged or not.
const activeAlerts = new Map(); // kind -> alert
const latched = new Map();      // kind -> the cleared alert of a high-priority kind, unacked
let unacked = false;
const PRIORITY_RANK = { high: 3, medium: 2, low: 1 };
//: what an alert kind is called in words (a worker's status lists only the kinds)
const PLAIN = {
  rom_dorsiflexion: "Ankle angle past the dorsiflexion limit",
  rom_plantarflexion: "Ankle angle past the plantarflexion limit",
  robot_torque: "Robot torque over the robot's limit",
  active_torque: "Active torque over the subject's limit",
  kv_limit: "K_v over the subject's limit",
  stalled: "No samples from the robot",
};
const plainKind = (k) => PLAIN[k] || (k || "alert").replace(/_/g, " ").replace(/^./, (c) => c.toUpperCase());
function onAlert(a) {
  stats.alerts.push(a);
  const kind = a.kind || "alert";
  const priority = a.priority || "high";
  // estimation lost has its own banner, driven by the feed's state (showEstimation)
  if (kind === "estimation_lost") { /* logged below only */ }
  else if (a.state === "cleared") {
    if (activeAlerts.has(kind) && priority === "high") latched.set(kind, a);
    activeAlerts.delete(kind);
  } else {
    activeAlerts.set(kind, a);
    latched.delete(kind);
    unacked = true;
  }
  const text = alertText(a);
  const log = document.querySelector("#alert-log tbody");
  if (log.querySelector(".muted")) log.replaceChildren();
  log.prepend(el("tr", { "data-kind": kind, class: `prio-${priority}` },
    el("td", {}, new Date((a.received || Date.now() / 1000) * 1000).toLocaleTimeString()),
    el("td", {}, el("span", { class: `pill prio ${priority}` }, priority)),
    el("td", {}, el("span", { class: `pill ${a.state === "cleared" ? "ok" : "bad"}` },
      a.state || "raised")),
    el("td", {}, text), el("td", { class: "acked muted" }, "")));
  while (log.children.length > 50) log.lastChild.remove();
  renderBanner();
}
function alertText(a) {
  if (a.message) return a.message;
  const v = a.unit === "rad" ? `${fmt(a.value * DEG, 1)}° (limit ${fmt(a.limit * DEG, 0)}°)`
    : `${fmt(a.value, 1)} ${a.unit || ""} (limit ${fmt(a.limit, 0)} ${a.unit || ""})`;
  return `${plainKind(a.kind)}: ${v}`;
}
const baseTitle = document.title;
function renderBanner() {
  const show = activeAlerts.size > 0 || latched.size > 0;
  banner.hidden = !show;
  document.title = activeAlerts.size ? `⚠ ALERT · ${baseTitle}` : baseTitle;
  stats.banner = { active: [...activeAlerts.keys()], latched: [...latched.keys()], unacked };
  if (!show) return;
  const all = [...activeAlerts.values(), ...latched.values()];
  const top = all.reduce((p, a) => Math.max(p, PRIORITY_RANK[a.priority || "high"] || 3), 0);
  const cls = top >= 3 ? "high" : top === 2 ? "medium" : "low";
  banner.className = `alert-banner ${cls}${unacked ? "" : " acked"}`;
  const parts = [...activeAlerts.values()].map(alertText)
    .concat([...latched.values()].map((a) => `${plainKind(a.kind)} — cleared at ${
      new Date((a.received || Date.now() / 1000) * 1000).toLocaleTimeString()}; acknowledge`));
  setText("alert-text", parts.join(" · "));
  document.getElementById("alert-ack").hidden = !unacked && latched.size === 0;
}
function acknowledge() {
  unacked = false;
  latched.clear();
  // the log keeps them, marked
  for (const td of document.querySelectorAll("#alert-log td.acked")) {
    if (!td.textContent) td.textContent = `acknowledged ${new Date().toLocaleTimeString()}`;
  }
  renderBanner();
}

// ---- WebSocket with automatic reconnection --------------------------------------------------
let ws = null;
let retry = 0;
let connected = false;
let robotAlive = true;
window.__talusSocket = () => ws;
function connect() {
  if (!robotFromPath) return;
  const proto = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${proto}://${location.host}/ws/live/${encodeURIComponent(robotFromPath)}`);
  ws.onopen = () => {
    retry = 0;
    connected = true;
    stats.connected = true;
    connPill.className = "conn pill ok";
    connPill.textContent = "● Live";
    if (currentPhase && MAY_RUN) ws.send(JSON.stringify({ type: "phase", name: currentPhase }));
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "d") onData(m);
    else if (m.type === "alert") onAlert(m);
    else if (m.type === "hello") (m.alerts || []).forEach(onAlert);
  };
  ws.onclose = () => {
    connected = false;
    stats.connected = false;
    connPill.className = "conn pill warn reconnecting";
    connPill.textContent = "Reconnecting…";
    const delay = Math.min(5000, 250 * 2 ** retry++);
    setTimeout(connect, delay);
  };
}

// ---- recording, phases ---------------------------------------------------------------------
let session = null;
async function startRecording() {
  if (!subjectSel.value) {
    notice("Choose the subject before recording.");
    return;
  }
  if (!(await profileOrNominal(Number(subjectSel.value)))) return;
  try {
    session = await api("/sessions", { method: "POST", body: {
      robot_id: robotFromPath, subject_id: Number(subjectSel.value),
      estimator: estimatorSel.value,
    } });
    notice("");
    stored = null;
    renderRecording();
    // the live phase list starts with the recording, from the phase on screen: it is the
    // recording's first, shown once (not once before and once after Start)
    sendWs({ type: "recording", state: "start" });
    // the phase on screen is the recording's first one, not an unstored highlight
    if (currentPhase && !robotCtl.state) await markPhase(currentPhase, { live: false });
    showController(robotCtl.state);
  } catch (err) {
    notice(`Could not start recording: ${err.message}`);
  }
}
async function stopRecording() {
  if (!session) return;
  try {
    await api(`/sessions/${session.id}/stop`, { method: "POST" });
    notice(`Session ${session.id} saved.`, "info");
    sendWs({ type: "recording", state: "stop" });
    showStored(session.id);
    session = null;
    currentPhase = null;
    for (const b of phaseButtons) b.classList.remove("current");
    renderRecording();
    if (stats.state) showState(stats.state);
  } catch (err) {
    notice(`Could not stop recording: ${err.message}`);
  }
}
/** Whether to record: at once when the subject has a profile on this robot; else only once
 *  the therapist confirms recording on the nominal model (named in the dialog). */
async function profileOrNominal(subjectId) {
  let versions = [];
  try {
    versions = items(await api(`/subjects/${subjectId}/profiles`, { params: { robot_id: robotFromPath, limit: 1000 } }));
  } catch { return true; }   // the server decides; nothing to warn about
  if (versions.length) return true;
  const code = subjectCodes.get(subjectId) || `subject ${subjectId}`;
  const dlg = el("dialog", { id: "nominal-dialog", class: "card" },
    el("h2", {}, "No identified profile"),
    el("p", {}, `${code} has no profile on ${robotFromPath}. This recording would estimate the `
      + "ankle torque with the nominal model (a typical subject of this body mass and foot "
      + "length), not with this subject's own stiffness, damping and gravity. Identify a "
      + "profile on the subject's page first, or record on the nominal model."));
  document.body.append(dlg);
  return new Promise((resolve) => {
    const done = (ok) => { dlg.close(); dlg.remove(); resolve(ok); };
    dlg.append(el("div", { class: "row" },
      el("button", { class: "primary", id: "nominal-go", onclick: () => done(true) },
        "Record on the nominal model"),
      el("button", { class: "ghost", id: "nominal-cancel", onclick: () => done(false) }, "Cancel")));
    dlg.addEventListener("cancel", () => done(false));
    dlg.showModal();
  });
}
const subjectCodes = new Map();
function renderRecording() {
  const on = !!session;
  const who = document.getElementById("rec-subject");
  if (who) {
    who.hidden = !on;
    who.textContent = on ? ` · recording ${subjectCodes.get(session.subject_id)
      || `subject ${session.subject_id}`}${session.profile_version ? ` (profile v${
      session.profile_version})` : " (nominal model)"}` : "";
  }
  startBtn.disabled = on || !MAY_RUN;
  stopBtn.disabled = !on || !MAY_RUN;
  subjectSel.disabled = on || !MAY_RUN;
  estimatorSel.disabled = on || !MAY_RUN;
  if (!MAY_RUN) {
    for (const c of [startBtn, stopBtn, subjectSel, estimatorSel, ...phaseButtons]) {
      c.disabled = true;
      c.title = READ_ONLY;
    }
  }
  recPill.className = `pill ${on ? "rec" : ""}`;
  recPill.textContent = on ? `● Recording session ${session.id}` : "Not recording";
  stats.session = session;
}
function sendWs(msg) {
  if (MAY_RUN && ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg));
}
let phaseErrorShown = false;
let shownMode = null;
/** The robot's reported state: the buttons show what it acknowledged (while recording), and
 *  the running phase metrics follow its mode. */
function showController(s) {
  if (!s) return;
  // the box starts at the robot's K_v, until the therapist types one
  gains.follow(s);
  if (s.accepts_commands) {
    for (const b of phaseButtons) {
      b.classList.toggle("current", !!session && b.dataset.phase === s.mode);
    }
    if (session) currentPhase = s.mode;
  }
  if (MAY_RUN && s.mode !== shownMode && ws && ws.readyState === WebSocket.OPEN) {
    shownMode = s.mode;
    ws.send(JSON.stringify({ type: "phase", name: s.mode }));
  }
}
async function markPhase(name, { live = true } = {}) {
  if (!MAY_RUN) return;
  if (robotCtl.accepts) {
    // the robot is driven: its phases are stored from its own controller messages; the
    // mode goes with both gains (after a stop, the ones the therapist confirms)
    const g = await gains.forPhase(name);
    if (!g) return;
    await robotCtl.command({ mode: name, ...gains.fields(g) });
    gains.sent();
    return;
  }
  const { k_v: kvVal, b_v: bv } = gains.values();
  const kv = kvVal ?? NaN;
  currentPhase = name;
  for (const b of phaseButtons) b.classList.toggle("current", b.dataset.phase === name);
  // (at Start the live feed already carries the chosen phase over: live false)
  if (live && MAY_RUN && ws && ws.readyState === WebSocket.OPEN) {
    ws.send(JSON.stringify({ type: "phase", name }));
  }
  if (!session) return;
  if (robotCtl.state) {
    // the robot reports its own phases: the therapist's press stays a mark
    try {
      await api(`/sessions/${session.id}/marks`, { method: "POST", body: {
        kind: "mark", label: `${name}${Number.isFinite(kv) ? ` (K_v ${kv}${
          bv !== undefined ? `, B_v ${bv}` : ""})` : ""}`,
        t_s: stats.state?.last_t_s ?? undefined,
      } });
    } catch (err) {
      notice(`Could not store the mark: ${err.message}`);
    }
    return;
  }
  try {
    await api(`/sessions/${session.id}/phases`, { method: "POST", body: {
      mode: name, ...(Number.isFinite(kv) ? { k_v_nm_per_rad: kv } : {}),
      ...(bv !== undefined ? { b_v_nm_s_per_rad: bv } : {}),
      t_s: stats.state?.last_t_s ?? undefined,
    } });
    // a stored phase takes away the error of an earlier one (it no longer holds)
    if (phaseErrorShown) notice("");
    phaseErrorShown = false;
  } catch (err) {
    notice(`Could not store the phase: ${err.message}`);
    phaseErrorShown = true;
  }
}

// ---- start -------------------------------------------------------------------------------
async function loadChoices() {
  try {
    const r = await fetch("/web/robots");
    const robots = r.ok ? (await r.json()).robots : [];
    const ids = robots.map((x) => x.robot_id);
    if (robotFromPath && !ids.includes(robotFromPath)) ids.unshift(robotFromPath);
    if (!robotFromPath && ids.length) {
      const first = robots.find((x) => x.alive || x.rate_hz > 0) || robots[0];
      location.replace(`/live/${encodeURIComponent(first.robot_id)}`);
      return;
    }
    const online = new Set(robots.filter((x) => x.alive || x.rate_hz > 0).map((x) => x.robot_id));
    robotSel.replaceChildren(...(ids.length ? ids.map((id) => el("option",
      { value: id, selected: id === robotFromPath ? "" : null },
      online.has(id) || id === robotFromPath ? id : `${id} (offline)`))
      : [el("option", { value: "" }, "no robot online")]));
    if (!robotFromPath) notice("No robot is online yet; this page will not update until one is.", "info");
  } catch { /* shown by the connection state */ }
  try {
    const subjects = items(await api("/subjects", { params: { limit: 1000 } }));
    for (const s of subjects) {
      subjectCodes.set(s.id, s.code || `Subject ${s.id}`);
      subjectSel.append(el("option", { value: s.id }, s.code || `Subject ${s.id}`));
    }
    if (subjects.length === 1) subjectSel.value = subjects[0].id;
    // the robot's subject: that of its last session (the live one first, below)
    if (robotFromPath && subjects.length > 1) {
      const last = items(await api("/sessions", { params: { robot_id: robotFromPath, limit: 1 } }))[0];
      if (last && subjectCodes.has(last.subject_id)) subjectSel.value = last.subject_id;
    }
  } catch (err) {
    if (err.status !== 401) notice(`Could not load subjects: ${err.message}`);
  }
  try {
    const active = items(await api("/sessions", { params: { robot_id: robotFromPath, status: "live" } }))
      .find((s) => (s.status === "live" || s.status === "recording" || !s.ended_at)
        && s.robot_id === robotFromPath);
    if (active) {
      session = active;
      if (subjectCodes.has(active.subject_id)) subjectSel.value = active.subject_id;
      renderRecording();
    }
  } catch { /* no session list: fine */ }
}
renderRecording();
loadChoices();
connect();
robotCtl.start();

// The worker's profile check: hidden until it has looked; a finding in plain words, with a
// link to the robot's page where the robot check is run.
function showProfileCheck(pc) {
  const p = document.getElementById("s-profile");
  if (!p) return;
  if (!pc) {
    p.hidden = true;
    return;
  }
  p.hidden = false;
  p.classList.toggle("bad", !pc.ok);
  // a profile finding is a medium-priority alarm (IEC 60601-1-8): yellow, announced
  p.classList.toggle("alarm-medium", !pc.ok);
  if (pc.ok) p.removeAttribute("role"); else p.setAttribute("role", "alert");
  const text = pc.ok ? "Profile check: the robot and subject fit their profile."
    : `Profile check: ${pc.summary}.`;
  if (p.dataset.text === text) return;
  p.dataset.text = text;
  p.replaceChildren(text);
  if (!pc.ok && robotFromPath) {
    p.append(" ", el("a", { href: `/robots/${encodeURIComponent(robotFromPath)}`,
      id: "profile-robot-link" }, "Open the robot's page"));
  }
}
