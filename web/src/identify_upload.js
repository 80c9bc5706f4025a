// Identify a profile version from a recording upload (the subject page): POST the file to
// /subjects/{id}/profiles/identify, which answers 202 with a job, then poll
// GET /identification-jobs/{id} and show its stage, progress and, at the end, the new
// version or the reason it failed (docs/store-and-api.md, "Identification jobs").
import { API, el, token } from "./common.js";

const POLL_MS = 400;

/** One line for a job: its stage and progress, or how it ended. */
export function jobText(job) {
  if (!job) return "";
  const pct = `${Math.round(100 * (job.progress || 0))} %`;
  if (job.state === "done") {
    return job.profile ? `Done: profile version ${job.profile.version} on ${job.profile.robot_id}`
      : "Done";
  }
  if (job.state === "failed") return `Failed: ${job.error || "no reason given"}`;
  return `${job.state === "queued" ? "Queued" : "Running"} (${pct}): ${job.message || ""}`;
}

function detailOf(body, status) {
  const d = body && body.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((x) => `${(x.loc || []).join(".")}: ${x.msg}`).join("; ");
  return `${status}`;
}

/** The upload form; ``onDone(job)`` runs when a job ends done. Test hook: ``stats.job``. */
export function identifyUploadForm(subjectId, stats, onDone) {
  const file = el("input", { type: "file", id: "identify-file", name: "file", required: true,
    accept: ".csv,.gz,text/csv,application/gzip" });
  const robot = el("input", { id: "identify-robot", name: "robot_id", required: true,
    pattern: "[A-Za-z0-9_-]{1,64}", placeholder: "robot id", value: "sim-1" });
  const kind = el("select", { id: "identify-kind", name: "kind" },
    el("option", { value: "impedance" }, "impedance (perturbation run)"),
    el("option", { value: "friction" }, "friction (torque ramp)"));
  const kv = el("input", { id: "identify-kv", name: "kv_nm_per_rad", type: "number", min: "0",
    max: "10000", step: "any", value: "5" });
  const bv = el("input", { id: "identify-bv", name: "bv_nm_s_per_rad", type: "number", min: "0",
    max: "10000", step: "any", value: "0" });
  const method = el("select", { id: "identify-method", name: "method" },
    ...["auto", "plain", "time-domain", "joint", "frequency"].map((m) => el("option",
      { value: m }, m)));
  const bar = el("progress", { id: "identify-progress", max: "1", value: "0", hidden: true });
  const status = el("div", { id: "identify-status", class: "muted" });
  const error = el("div", { id: "identify-error", class: "error", hidden: true });
  const submit = el("button", { id: "identify-submit", class: "primary", type: "submit" },
    "Identify");
  const form = el("form", { id: "identify-form", class: "row" },
    el("label", {}, "Recording ", file), el("label", {}, "Robot ", robot),
    el("label", {}, "Kind ", kind), el("label", {}, "K_v ", kv), el("label", {}, "B_v ", bv),
    el("label", {}, "Method ", method), submit);

  function show(job) {
    stats.job = job;
    bar.hidden = false;
    bar.value = job.progress || 0;
    status.textContent = jobText(job);
    error.hidden = job.state !== "failed";
    error.textContent = job.state === "failed" ? job.error || "" : "";
  }

  async function follow(location) {
    for (;;) {
      const r = await fetch(location, { headers: { Authorization: `Bearer ${token()}` } });
      const body = await r.json().catch(() => null);
      if (!r.ok) throw new Error(detailOf(body, r.status));
      show(body);
      if (body.state === "done" || body.state === "failed") return body;
      await new Promise((ok) => { setTimeout(ok, POLL_MS); });
    }
  }

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    submit.disabled = true;
    error.hidden = true;
    status.textContent = "Uploading...";
    try {
      const r = await fetch(`${API}/subjects/${encodeURIComponent(subjectId)}/profiles/identify`,
        { method: "POST", headers: { Authorization: `Bearer ${token()}` },
          body: new FormData(form) });
      const body = await r.json().catch(() => null);
      if (r.status !== 202) {
        const wait = r.headers.get("Retry-After");
        throw new Error(detailOf(body, r.status) + (wait ? ` (try again in ${wait} s)` : ""));
      }
      show(body);
      const job = await follow(r.headers.get("Location"));
      if (job.state === "done") await onDone(job);
    } catch (e) {
      stats.job = { state: "refused", error: e.message };
      status.textContent = "";
      error.textContent = e.message;
      error.hidden = false;
    } finally {
      submit.disabled = false;
    }
  });
  return el("div", { class: "card", style: "margin-bottom:1rem", id: "identify-card" },
    el("h2", {}, "Identify from a recording"),
    el("p", { class: "muted" }, "A recording CSV (or .csv.gz): a perturbation run under "
      + "impedance control K_v/B_v, or a friction ramp. The fit runs in the background; a "
      + "new profile version appears when it is done."),
    form, bar, status, error);
}
