// Shared by every page: the bearer token, REST calls, the expired-session banner, the
// navigation bar, small formatting helpers and plot options.

const TOKEN_KEY = "talus_token";
export const API = "/api/v1";

export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(t) {
  if (t) sessionStorage.setItem(TOKEN_KEY, t);
  else sessionStorage.removeItem(TOKEN_KEY);
}

/** Claims of a JWT (not verified: only to know its expiry and the user's name). */
export function claims(t = token()) {
  try {
    const part = t.split(".")[1].replace(/-/g, "+").replace(/_/g, "/");
    return JSON.parse(atob(part));
  } catch {
    return null;
  }
}

let expiredShown = false;

/** Tell the user the session has ended, then go to the login page. */
export function sessionExpired() {
  if (expiredShown) return;
  expiredShown = true;
  setToken("");
  const bar = document.createElement("div");
  bar.className = "expired";
  bar.setAttribute("role", "alert");
  bar.innerHTML = `<strong>Your session has expired.</strong> For the patient's safety the
    dashboard stopped showing data. <a href="/login?expired=1&next=${encodeURIComponent(
      location.pathname + location.search)}">Log in again</a>`;
  document.body.prepend(bar);
}

function watchExpiry() {
  const c = claims();
  if (!token() || !c) {
    sessionExpired();
    return;
  }
  if (c.exp) {
    const ms = c.exp * 1000 - Date.now();
    if (ms <= 0) sessionExpired();
    else setTimeout(sessionExpired, Math.min(ms, 2 ** 31 - 1));
  }
}

export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

/** The API's fields as a page names them: a label, and the unit the page uses (a foot
 *  length is typed in cm: the API's metres are scaled for the message). */
const FIELDS = {
  code: { label: "Code" }, body_mass_kg: { label: "Body mass", unit: "kg" },
  foot_length_m: { label: "Foot length", unit: "cm", scale: 100 },
  affected_side: { label: "Affected side" }, notes: { label: "Notes" },
  username: { label: "User name" }, password: { label: "Password" }, role: { label: "Role" },
  k_v: { label: "K_v", unit: "N·m/rad" }, b_v: { label: "B_v", unit: "N·m·s/rad" },
  k_v_nm_per_rad: { label: "K_v", unit: "N·m/rad" },
  b_v_nm_s_per_rad: { label: "B_v", unit: "N·m·s/rad" },
  t0: { label: "Start time", unit: "s" }, t1: { label: "End time", unit: "s" },
  max_points: { label: "Number of points" }, subject_id: { label: "Subject" },
  robot_id: { label: "Robot" }, estimator: { label: "Estimator" }, mode: { label: "Mode" },
};
const BOUND_WORDS = { gt: "more than", ge: "at least", lt: "less than", le: "at most" };

/** One validation problem in words: "Foot length must be less than 40 cm", not
 *  "foot_length_m: Input should be less than 0.4". */
export function problemText(d) {
  const loc = (d && Array.isArray(d.loc) ? d.loc : []).filter((x) => x !== "body"
    && x !== "query" && x !== "path" && typeof x === "string");
  const name = loc[loc.length - 1];
  const f = FIELDS[name];
  const msg = d && d.msg ? String(d.msg) : JSON.stringify(d);
  if (!name) return msg;
  const label = f ? f.label : name.replace(/_/g, " ").replace(/^./, (c) => c.toUpperCase());
  const bound = d.ctx && Object.keys(BOUND_WORDS).find((k) => typeof d.ctx[k] === "number");
  if (f && bound) {
    const v = Math.round(d.ctx[bound] * (f.scale || 1) * 1e6) / 1e6;
    return `${label} must be ${BOUND_WORDS[bound]} ${v}${f.unit ? ` ${f.unit}` : ""}`;
  }
  if (d.type === "missing" || msg === "Field required") return `${label} is required`;
  if (/^(Input|String|Value|List) should/.test(msg)) {
    return `${label} ${msg.replace(/^(Input|String|Value|List) should/, "must")}`;
  }
  return `${label}: ${msg.replace(/^Value error, /, "")}`;
}

/** An error body's ``detail`` as a sentence: each problem of a validation error (a list
 *  of ``{loc, msg, ctx}``) in words (:func:`problemText`). */
function detailText(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map(problemText).join("; ");
  return JSON.stringify(detail);
}

/** fetch() under /api/v1 with the bearer token; JSON in and out. */
export async function api(path, { method = "GET", body, raw = false, params } = {}) {
  const headers = { Authorization: `Bearer ${token()}` };
  let payload;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let url = path.startsWith("/") && !path.startsWith(API) ? API + path : path;
  if (params) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(params)) {
      if (v !== undefined && v !== null && v !== "") q.set(k, v);
    }
    const qs = q.toString();
    if (qs) url += (url.includes("?") ? "&" : "?") + qs;
  }
  const resp = await fetch(url, { method, headers, body: payload });
  if (resp.status === 401) {
    sessionExpired();
    throw new ApiError(401, "session expired");
  }
  if (!resp.ok) {
    let msg = `${resp.status} ${resp.statusText}`;
    try {
      const j = await resp.json();
      if (j.detail) msg = detailText(j.detail);
    } catch { /* not JSON */ }
    throw new ApiError(resp.status, msg);
  }
  if (raw) return resp;
  if (resp.status === 204) return null;
  return resp.json();
}

/** A list out of a list response, whatever its envelope ({items: []}, {subjects: []}...). */
export function items(resp) {
  if (Array.isArray(resp)) return resp;
  if (!resp || typeof resp !== "object") return [];
  for (const k of ["items", "results", "data", "subjects", "sessions", "profiles", "robots"]) {
    if (Array.isArray(resp[k])) return resp[k];
  }
  return [];
}

/** Download what an API path returns (export buttons). */
export async function download(path, filename, params) {
  const resp = await api(path, { raw: true, params });
  const blob = await resp.blob();
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = filename;
  document.body.append(a);
  a.click();
  setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
}

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    // through the CSSOM: the pages' CSP (style-src 'self') refuses style attributes
    else if (k === "style") e.style.cssText = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

export function fmt(v, digits = 2, unit = "") {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  const s = typeof v === "number" ? v.toFixed(digits) : String(v);
  return unit ? `${s} ${unit}` : s;
}

export function fmtDate(v) {
  if (!v) return "—";
  const d = new Date(typeof v === "number" ? v * 1000 : v);
  if (Number.isNaN(d.getTime())) return String(v);
  return d.toLocaleString(undefined, { dateStyle: "medium", timeStyle: "short" });
}

export const DEG = 180 / Math.PI;

/** The thesis's e (eq. 5.1): the RMS of the estimate against the RMS of the robot's torque.
 *  Not an accuracy measure when the robot does not carry the ankle torque (RMSE against
 *  a load cell is). Header text and tooltip wherever e is shown. */
export const E_LABEL = "e (eq. 5.1, RMS vs robot torque)";
export const E_TITLE = "e (thesis eq. 5.1) compares the RMS of the estimated ankle torque "
  + "with the RMS of the robot's torque. It is not an accuracy measure when the robot does "
  + "not carry the ankle torque; where a load cell exists, RMSE against it is.";

/** The sign convention of docs/design.md, as the caption under an angle plot. */
export function signCaption() {
  return el("p", { class: "muted sign-convention", style: "font-size:.85rem;margin:.2rem 0 .6rem" },
    "θ > 0: dorsiflexion; torques positive in the same sense");
}

export function notice(msg, kind = "error") {
  let box = document.getElementById("notice");
  if (!box) {
    box = el("div", { id: "notice", role: "status" });
    document.querySelector("main")?.prepend(box);
  }
  box.className = `notice ${kind}`;
  box.textContent = msg;
  box.hidden = !msg;
}

/** A tab opened from another one has no token in its sessionStorage: the session cookie
 * (HttpOnly) gets it back from /web/token, same-origin only. */
async function ensureToken() {
  if (token()) return;
  try {
    const r = await fetch("/web/token", { cache: "no-store" });
    if (r.ok) {
      const j = await r.json();
      setToken(j.access_token);
      if (j.user) sessionStorage.setItem("talus_user", j.user);
    }
  } catch { /* watchExpiry reports it */ }
}

/** The top bar: product name, pages, user, logout. Also arms the expiry watch. */
export async function chrome(active) {
  await ensureToken();
  watchExpiry();
  const c = claims() || {};
  const link = (href, label, key) =>
    el("a", { href, class: key === active ? "active" : "" }, label);
  const nav = el("header", { class: "topbar" },
    el("div", { class: "brand" }, el("span", { class: "logo" }, "T"), "Talus"),
    el("nav", {},
      link("/robots", "Robots", "robots"),
      link("/live", "Live monitor", "live"),
      link("/sessions", "Sessions", "sessions"),
      link("/subjects", "Subjects", "subjects"),
      c.role === "admin" ? link("/admin/users", "Admin", "admin") : null),
    el("div", { class: "user" },
      el("span", { id: "user-name" }, `${sessionStorage.getItem("talus_user") || ""}${
        c.role ? ` · ${c.role}` : ""}`),
      el("a", { href: "/account", id: "account-link", class: active === "account"
        ? "active" : "" }, "Account"),
      el("button", { class: "ghost", id: "logout", onclick: logout }, "Log out")));
  document.body.prepend(nav);
}

export async function logout() {
  setToken("");
  await fetch("/web/logout", { method: "POST" });
  location.href = "/login";
}

/** uPlot options shared by the time plots. */
export function timeOpts(title, width, height, series, extra = {}) {
  return {
    title,
    width,
    height,
    pxAlign: 0,
    legend: { live: true },
    cursor: { y: false, drag: { x: true, y: false }, ...(extra.cursor || {}) },
    scales: { x: { time: false }, ...(extra.scales || {}) },
    axes: [
      // ``tOffset()``: the time shown as 0 (the review shows time since the session's first
      // sample, as its report does; the data keep the robot's clock)
      { label: extra.tOffset ? "time since the first sample (s)" : "time (s)", stroke: "#334",
        grid: { stroke: "#e6e9ef" },
        ...(extra.tOffset ? { values: (u, splits) => splits.map((v) => String(
          Math.round((v - extra.tOffset()) * 1e6) / 1e6)) } : {}) },
      { label: extra.ylabel || "", stroke: "#334", grid: { stroke: "#e6e9ef" }, size: 60 },
    ],
    series: [{ label: "t (s)", value: (u, v) => (v == null ? "—"
      : (v - (extra.tOffset ? extra.tOffset() : 0)).toFixed(3)) }, ...series],
    bands: extra.bands,
    hooks: extra.hooks,
    plugins: extra.plugins,
  };
}

export const COLORS = {
  angle: "#1f5fa8",
  ref: "#2a9d5b",
  robot: "#6b4fbb",
  ankle: "#c0392b",
  band: "rgba(192,57,43,0.15)",
  passive: "#2874d8",
  active: "#e67e22",
};

export function qs(name) {
  return new URLSearchParams(location.search).get(name);
}

/** True when WebGL runs without a graphics processor: the 3D view would then take the
 * processor time the live plots need, so it starts hidden (the therapist can show it). */
export function softwareWebGL() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "";
    return /swiftshader|llvmpipe|softpipe|software/i.test(name);
  } catch {
    return true;
  }
}
