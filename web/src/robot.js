// A robot's own page: its daily robot checks (friction both ways and the gravity torque,
// each with its uncertainty and the change since the check before), newest first, and a
// button that runs the check (therapists and admins) on an offline simulated robot, and one
// that runs it on the robot itself, with its progress. The check is run before the patient
// is strapped in: the robot moves over its whole range on its own.
import { api, chrome, claims, el, fmt, fmtDate, notice } from "./common.js";

await chrome("robots");
const app = document.getElementById("app");
const robotId = decodeURIComponent(location.pathname.split("/").filter(Boolean)[1] || "");
const role = (claims() || {}).role;
const mayRun = role === "admin" || role === "therapist";

const runButton = el("button", { class: "primary", id: "run-check", type: "button",
  disabled: mayRun ? null : "" }, "Run the robot check (simulated)");
const robotButton = el("button", { class: "primary", id: "run-on-robot", type: "button",
  disabled: mayRun ? null : "" }, "Run on the robot");
const progress = el("progress", { id: "run-progress", max: "1", value: "0", hidden: "" });
const progressText = el("span", { class: "muted", id: "run-status" }, "");
const why = el("p", { class: "muted", id: "run-why" }, mayRun
  ? "Before the patient is strapped in: the robot sweeps its whole range on its own "
    + "(about a minute)."
  : "Only a therapist or an administrator may run the robot check.");
const latest = el("div", { class: "card", id: "check-latest" }, "No robot check yet.");
const table = el("table", { id: "check-history" },
  el("thead", {}, el("tr", {}, ...["Version", "When", "Source", "Static + / − (N·m)",
    "Coulomb + / − (N·m)", "Viscous + / − (N·m·s/rad)", "Gravity (N·m)", "Change"]
    .map((h) => el("th", {}, h)))),
  el("tbody", {}));
app.append(
  el("h1", {}, `Robot ${robotId}`),
  el("p", { class: "sub" }, "Its own friction (+ dorsiflexion, − plantarflexion) and gravity "
    + "torque, as the daily robot check measured them. Every subject's profile on this robot "
    + "takes its friction from here: run the check every morning, and again when the "
    + "session's profile check says the robot no longer fits."),
  el("div", { class: "row" }, runButton, robotButton, progress, progressText), why, latest,
  table);

const pm = (a, b, d = 2) => `${fmt(a, d)} / ${fmt(b, d)}`;

function changeText(diff) {
  const keys = Object.keys(diff || {});
  if (!keys.length) return "first check";
  const big = keys.filter((k) => k.includes("static") || k.includes("gravity"))
    .map((k) => `${k.replace("friction", "")} ${diff[k] >= 0 ? "+" : ""}${fmt(diff[k], 2)}`);
  return big.join(", ");
}

function render(checks) {
  const body = table.querySelector("tbody");
  body.replaceChildren(...[...checks].reverse().map((c) => {
    const f = c.result.friction;
    return el("tr", { "data-version": c.version },
      el("td", {}, String(c.version)), el("td", {}, fmtDate(c.created_at)),
      el("td", {}, c.source),
      el("td", {}, pm(f["+"].static_nm, f["-"].static_nm)),
      el("td", {}, pm(f["+"].coulomb_nm, f["-"].coulomb_nm)),
      el("td", {}, pm(f["+"].viscous_nm_s_per_rad, f["-"].viscous_nm_s_per_rad)),
      el("td", {}, `${fmt(c.result.gravity_torque_nm, 3)} ± `
        + `${fmt(c.result.gravity_torque_se_nm, 3)}`),
      el("td", { class: "change" }, changeText(c.result.difference)));
  }));
  if (!checks.length) return;
  const last = checks[checks.length - 1];
  const f = last.result.friction;
  latest.replaceChildren(
    el("h2", {}, `Check ${last.version}, ${fmtDate(last.created_at)}`),
    el("p", { id: "latest-friction" },
      `Static friction ${fmt(f["+"].static_nm, 2)} N·m in dorsiflexion, `
      + `${fmt(f["-"].static_nm, 2)} N·m in plantarflexion (± ${fmt(f["+"].static_se_nm, 2)}); `
      + `gravity torque ${fmt(last.result.gravity_torque_nm, 3)} N·m.`),
    el("p", { id: "latest-change" }, `Since the check before: ${changeText(last.result.difference)}.`));
}

async function load() {
  try {
    render(await api(`/robots/${encodeURIComponent(robotId)}/checks`,
      { params: { limit: 1000 } }));
  } catch (err) {
    notice(`Cannot read the robot checks: ${err.message}`);
  }
}

runButton.addEventListener("click", async () => {
  runButton.disabled = true;
  runButton.textContent = "Checking…";
  try {
    await api(`/robots/${encodeURIComponent(robotId)}/checks`,
      { method: "POST", body: { simulate: {} } });
    notice("Robot check done.", "info");
    await load();
  } catch (err) {
    notice(`The robot check failed: ${err.message}`);
  } finally {
    runButton.disabled = !mayRun;
    runButton.textContent = "Run the robot check (simulated)";
  }
});

// On the robot itself (the streaming robot, no session recording on it): the API answers
// 202 at once and records the run; its progress is read until it is done or failed.
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const PHASES = { "park-low": "parking", "ramp-up": "friction ramp up",
  "park-high": "parking", "ramp-down": "friction ramp down", "park-mid": "parking",
  sweep: "gravity sweep" };

robotButton.addEventListener("click", async () => {
  const path = `/robots/${encodeURIComponent(robotId)}/checks`;
  robotButton.disabled = runButton.disabled = true;
  progress.hidden = false;
  progress.value = 0;
  try {
    let run = await api(path, { method: "POST", body: { on_robot: true } });
    while (run.status === "starting" || run.status === "running") {
      progress.value = run.fraction;
      progressText.textContent = `${PHASES[run.phase] || run.phase || "starting"}, `
        + `${Math.round(run.elapsed_s)} of ${Math.round(run.duration_s)} s`;
      await sleep(500);
      run = await api(`${path}/run`);
    }
    if (run.status === "done") {
      progress.value = 1;
      progressText.textContent = `done: version ${run.check.version}`;
      notice(`Robot check on the robot done: version ${run.check.version}.`, "info");
    } else {
      progressText.textContent = "failed";
      notice(`The robot check on the robot failed: ${run.error}`);
    }
    await load();
  } catch (err) {
    progressText.textContent = "";
    notice(`The robot check on the robot could not run: ${err.message}`);
  } finally {
    robotButton.disabled = runButton.disabled = !mayRun;
  }
});

window.__talus = { reload: load };
await load();
