// Clinic overview: a tile per robot with its link, subject, controller mode and K_v, the
// active torque estimate with its band as a live sparkline, and its open alerts. Data
// arrive on /ws/overview (server/dashboard/overview.py), 50 frames a second.
import { chrome, el, fmt } from "./common.js";

const SPARK_S = 10;

await chrome("robots");
const app = document.getElementById("app");

// ---- stats for tests and the browser benchmark -------------------------------------------
const stats = { frames: 0, draws: 0, fps: 0, connected: false, robots: {}, drawMs: 0,
  updateMs: 0 };
window.__talus = stats;

const connPill = el("span", { class: "conn", id: "conn" }, "Connecting…");
const grid = el("div", { class: "tiles", id: "tiles" });
const empty = el("p", { class: "muted", id: "no-robots" }, "No robot has been seen yet.");
app.append(
  el("div", { class: "row", style: "justify-content:space-between;margin-bottom:.8rem" },
    el("div", {},
      el("h1", {}, "Robots"),
      el("p", { class: "sub" }, "Every robot at once: link, subject, controller, active torque "
        + "(estimate with its ±2σ band, last 10 s) and open alerts. Open a tile for its live "
        + "monitor.")),
    connPill),
  empty, grid);

const tiles = new Map();
let bucketS = 0.1;         // the sparkline's bucket, from the server's frames

function tileFor(id) {
  let t = tiles.get(id);
  if (t) return t;
  const f = (name) => el("b", { class: `t-${name}` }, "—");
  const fields = { link: f("link"), subject: f("subject"), mode: f("mode"), kv: f("kv"),
    act: f("act") };
  const canvas = el("canvas", { class: "spark", width: 320, height: 70,
    "aria-label": `active torque of ${id}` });
  const alerts = el("ul", { class: "t-alerts" });
  // the worker's profile check, when it has found the robot off its profile
  const profile = el("p", { class: "t-profile bad", hidden: "" });
  const root = el("a", { class: "card tile", href: `/live/${encodeURIComponent(id)}`,
    "data-robot": id },
  el("div", { class: "row", style: "justify-content:space-between" },
    el("h2", {}, id), fields.link),
  el("div", { class: "tile-state" },
    el("div", {}, "Subject", fields.subject),
    el("div", {}, "Mode", fields.mode),
    el("div", {}, "K_v (N·m/rad)", fields.kv),
    el("div", {}, "Active (N·m)", fields.act)),
  canvas, profile, alerts);
  t = { id, root, canvas, ctx: canvas.getContext("2d", { alpha: false }), fields, alerts,
    profile,
    t: [], a: [], lo: [],
    hi: [], dirty: true, alertSig: "" };
  tiles.set(id, t);
  const ids = [...tiles.keys()].sort();
  const before = ids[ids.indexOf(id) + 1];
  if (before) grid.insertBefore(root, tiles.get(before).root);
  else grid.append(root);
  empty.hidden = true;
  return t;
}

const LINK_CLASS = { streaming: "ok", alive: "ok", stalled: "warn", waiting: "warn",
  gone: "bad", offline: "bad" };

/** Touch the DOM only when a value changes (20 tiles at 50 Hz). */
function put(e, text, cls) {
  if (e.textContent !== text) e.textContent = text;
  if (cls !== undefined && e.className !== cls) e.className = cls;
}

function update(r) {
  const t = tileFor(r.id);
  put(t.fields.link, r.link, `t-link pill ${LINK_CLASS[r.link] || ""}`);
  put(t.fields.subject, r.subject || "not recording");
  const c = r.controller;
  put(t.fields.mode, c ? c.mode : "not reported");
  put(t.fields.kv, c ? fmt(c.k_v_nm_per_rad, 0) : "—");
  if (r.s) {
    const s = r.s;
    for (let i = 0; i < s.t.length; i++) {
      t.t.push(s.t[i]);
      t.a.push(s.a[2 * i], s.a[2 * i + 1]);
      t.lo.push(s.lo[i]);
      t.hi.push(s.hi[i]);
    }
    const tEnd = t.t[t.t.length - 1];
    let k = 0;
    while (k < t.t.length && t.t[k] < tEnd - SPARK_S) k++;
    if (k) {
      t.t.splice(0, k); t.lo.splice(0, k); t.hi.splice(0, k); t.a.splice(0, 2 * k);
    }
    const now = performance.now();
    if (!(now - (t.actShown ?? 0) < 250)) {          // a number need not change at 50 Hz
      t.actShown = now;
      put(t.fields.act, fmt(t.a[t.a.length - 1], 1));
    }
    t.dirty = true;
  }
  const off = r.profile && !r.profile.ok ? r.profile.summary : "";
  if (t.profile.textContent !== off) {
    t.profile.textContent = off;
    t.profile.hidden = !off;
  }
  const sig = JSON.stringify((r.alerts || []).map((a) => a.serial));
  if (sig !== t.alertSig) {
    t.alertSig = sig;
    t.alerts.replaceChildren(...(r.alerts || []).map((a) =>
      // the message in plain words (the kind is for the tests); a high-priority alarm
      // (estimation lost, ...) is announced as one
      el("li", { class: `alert ${a.priority || ""}`, "data-kind": a.kind,
        role: a.priority === "high" ? "alert" : null },
      a.message || a.kind.replace(/_/g, " "))));
    t.root.classList.toggle("alerting", (r.alerts || []).length > 0);
  }
  stats.robots[r.id] = { link: r.link, subject: r.subject, controller: c, profile: off,
    alerts: (r.alerts || []).map((a) => a.kind), points: t.t.length };
}

function draw(t) {
  const { ctx, canvas } = t;
  const w = canvas.width;
  const h = canvas.height;
  ctx.fillStyle = "#fafbfd";
  ctx.fillRect(0, 0, w, h);
  const n = t.t.length;
  if (!n) return;
  const tEnd = t.t[n - 1];
  const t0 = tEnd - SPARK_S;
  let lim = 5;
  for (let i = 0; i < n; i++) {
    if (t.hi[i] != null) lim = Math.max(lim, Math.abs(t.hi[i]));
    if (t.lo[i] != null) lim = Math.max(lim, Math.abs(t.lo[i]));
  }
  const x = (tt) => ((tt - t0) / SPARK_S) * w;
  const y = (v) => h / 2 - (v / lim) * (h / 2 - 2);
  ctx.strokeStyle = "#d5d9e2";
  ctx.beginPath(); ctx.moveTo(0, h / 2); ctx.lineTo(w, h / 2); ctx.stroke();
  ctx.fillStyle = "rgba(230,126,34,0.22)";
  ctx.beginPath();
  let started = false;
  for (let i = 0; i < n; i++) {
    if (t.hi[i] == null) continue;
    if (!started) { ctx.moveTo(x(t.t[i]), y(t.hi[i])); started = true; } else ctx.lineTo(x(t.t[i]), y(t.hi[i]));
  }
  for (let i = n - 1; i >= 0; i--) {
    if (t.lo[i] != null) ctx.lineTo(x(t.t[i]), y(t.lo[i]));
  }
  ctx.closePath();
  ctx.fill();
  ctx.strokeStyle = "#e67e22";
  ctx.lineWidth = 1.2;
  ctx.beginPath();
  started = false;
  const half = bucketS / 2;
  for (let i = 0; i < n; i++) {
    for (let j = 0; j < 2; j++) {
      const v = t.a[2 * i + j];
      if (v == null) continue;
      const xx = x(t.t[i] + j * half);
      if (!started) { ctx.moveTo(xx, y(v)); started = true; } else ctx.lineTo(xx, y(v));
    }
  }
  ctx.stroke();
  ctx.fillStyle = "#667";
  ctx.font = "10px sans-serif";
  ctx.fillText(`±${fmt(lim, 0)} N·m`, 3, 11);
}

// ---- the WebSocket and the draw loop ------------------------------------------------------
let pending = false;
let ws = null;
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws/overview`);
  ws.onopen = () => {
    stats.connected = true;
    connPill.textContent = "Connected";
    connPill.className = "conn";
  };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type !== "o") return;
    stats.frames++;
    if (msg.w) bucketS = msg.w;
    const t0 = performance.now();
    for (const r of msg.robots) update(r);
    stats.updateMs = 0.95 * stats.updateMs + 0.05 * (performance.now() - t0);
    pending = true;
  };
  ws.onclose = () => {
    stats.connected = false;
    connPill.textContent = "Reconnecting…";
    connPill.className = "conn reconnecting";
    setTimeout(connect, 1000);
  };
}
connect();

let fpsCount = 0;
let fpsT0 = performance.now();
function frame(now) {
  if (pending) {
    pending = false;
    const t0 = performance.now();
    for (const t of tiles.values()) {
      if (t.dirty) { draw(t); t.dirty = false; }
    }
    stats.drawMs = 0.95 * stats.drawMs + 0.05 * (performance.now() - t0);
    stats.draws++;
    fpsCount++;
  }
  if (now - fpsT0 >= 1000) {
    stats.fps = (fpsCount * 1000) / (now - fpsT0);
    fpsCount = 0;
    fpsT0 = now;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
