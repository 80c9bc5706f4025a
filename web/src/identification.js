// Online identification: the worker's tracked K and B with their 95 % bands,
// from the `identification` field of the robot's status JSON (docs/protocol.md), and the
// subject page's per-session points (offline fits and accepted online fits).
// Pure functions: no DOM here.

const Z95 = 1.96;

/** {value, lo, hi} of a tracked value and its standard error (95 % band). */
export function band(value, se) {
  if (!Number.isFinite(value)) return null;
  const s = Number.isFinite(se) ? se : 0;
  return { value, lo: value - Z95 * s, hi: value + Z95 * s };
}

function fmtBand(b, digits, unit) {
  if (!b) return "—";
  const f = (x) => x.toFixed(digits);
  return b.hi > b.lo ? `${f(b.value)} ${unit} (95 %: ${f(b.lo)}–${f(b.hi)})`
    : `${f(b.value)} ${unit} (prior)`;
}

/** The live page's line for `status.identification` ("" when the worker tracks nothing). */
export function trackedText(ident) {
  if (!ident) return "";
  const k = band(ident.stiffness_nm_per_rad, ident.stiffness_se_nm_per_rad);
  const b = band(ident.damping_nm_s_per_rad, ident.damping_se_nm_s_per_rad);
  const state = ident.learning ? "learning" : "held (learns in passive phases only)";
  return `Tracked K ${fmtBand(k, 1, "N m/rad")} · B ${fmtBand(b, 2, "N m s/rad")} · `
    + `phase ${ident.phase || "—"}, ${state}${ident.accepted ? " · can be accepted" : ""}`;
}

/**
 * Points for the subject page's K and B chart from the subject's profile versions:
 * one per version identified from a recording (offline) or accepted from a session
 * (online), in version order, with standard errors from the provenance.
 */
export function identifiedPoints(profiles) {
  const out = [];
  for (const p of profiles || []) {
    const src = String(p.source || "");
    // any identification is one: the online fit, and offline ones whatever their kind
    // ("identification", "identification:impedance", ...; the demo's is the first)
    const kind = src === "identification:online" ? "online"
      : src === "identification" || src.startsWith("identification:") ? "offline" : null;
    if (!kind) continue;
    const prof = p.profile || {};
    const unc = (prof.provenance || {}).uncertainties || {};
    out.push({
      kind, version: p.version, robot_id: p.robot_id, created_at: p.created_at,
      session_id: (p.recording || {}).session_id ?? null,
      k: band(prof.stiffness_nm_per_rad, unc.stiffness_nm_per_rad),
      b: band(prof.damping_nm_s_per_rad, unc.damping_nm_s_per_rad),
    });
  }
  return out;
}
