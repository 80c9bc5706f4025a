"""The calibration section's online checks: NIS/NEES of the Kalman filters and the
interval recalibrated against a load cell by adaptive conformal inference.

- :func:`consistency_rows`: every protocol at friction x0.1, x0.5, x1, each Kalman filter:
  the mean NIS against its expected value ``m`` and the share of 0.1 s windows inside the
  95 % chi-square band, the torque state's NEES likewise (:mod:`estimation.consistency`),
  and what the option that scales the moving interval by the windowed NIS would give
  (coverage, score) beside the interval as it is.
- :func:`conformal_rows`: a few protocols (:data:`ACI_PROTOCOLS`), ``kalman``: coverage and
  score of the interval as it is and recalibrated online (:mod:`estimation.conformal`)
  against the simulator's load cell (``load_cell_v`` through eq. 4.1-4.2 on the mock-up,
  the simulated ankle torque otherwise).
- :func:`long_runs`: ten passes of a protocol in one run, the base interval deliberately
  too narrow (x0.3) or too wide (x3): the long-run coverage of the recalibrated interval
  while moving, its mean miscoverage against Gibbs & Candès's bound.

:func:`online_calibration` collects all three; :func:`section` writes the Markdown.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from estimation.conformal import (
    ConformalRecalibrator,
    aci_bound,
    load_cell_truth,
    resolve_conformal_params,
)
from estimation.consistency import MEASUREMENT_DIM, NisScaler, run_consistency
from estimation.estimators import estimate_batch
from estimation.intervals import coverage, winkler_score
from estimation.sim import Simulation, list_protocols, run_protocol

FRICTION_SCALES = (0.1, 0.5, 1.0)
ALPHA = 0.05
#: Protocols of the recalibration table (the mock-up has a load cell; on the ankle the
#: simulator's truth stands in for one).
ACI_PROTOCOLS = ("mockup-test1", "mockup-test2", "ankle-test1", "ankle-test2", "ankle-test3")
#: (protocol, friction scale) of the long mis-scaled runs, and their length in passes.
LONG_RUNS = (("mockup-test2", 0.1), ("mockup-test2", 1.0), ("ankle-test3", 0.1),
             ("ankle-test3", 1.0))
LONG_PASSES = 10
#: Factors on the base interval's half-widths of the long runs.
MIS_SCALES = (0.3, 1.0, 3.0)


def _load_cell(columns: dict) -> np.ndarray:
    return load_cell_truth(columns["tau_ext_nm"], columns.get("load_cell_v"))


def _figures(lo, hi, y, rest) -> dict[str, float]:
    return {"coverage": coverage(lo, hi, y),
            "coverage_moving": coverage(lo[~rest], hi[~rest], y[~rest]),
            "coverage_rest": coverage(lo[rest], hi[rest], y[rest]),
            "median_width_nm": float(np.median(hi - lo)),
            "mean_score": float(np.mean(winkler_score(lo, hi, y, ALPHA)))}


def consistency_rows(seed: int = 0, protocols: Iterable[str] | None = None,
                     scales: Iterable[float] = FRICTION_SCALES,
                     log: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """NIS/NEES and the NIS-scaled option for each protocol x friction x Kalman filter."""
    rows = []
    for protocol in (list(protocols) if protocols is not None else list_protocols()):
        for scale in scales:
            if log is not None:
                log(f"consistency: {protocol} friction x{scale:g}")
            res = run_protocol(protocol, seed=seed, friction_scale=scale)
            c, y = res.columns, res.columns["tau_ext_nm"]
            rest = c["theta_dot_true_rad_s"] == 0.0
            for name in MEASUREMENT_DIM:
                out = estimate_batch(name, res.profile, c["theta_rad"], c["theta_dot_rad_s"],
                                     c["tau_robot_nm"])
                p, lo, hi = out.tau_ankle_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm
                s_lo, s_hi, s = NisScaler(name).process(p, lo, hi, out.held, out.extra["nis"])
                rows.append({"protocol": protocol, "friction_scale": scale, "estimator": name,
                             **run_consistency(name, out, y),
                             "now": _figures(lo, hi, y, rest),
                             "nis_scaled": _figures(s_lo, s_hi, y, rest),
                             "nis_scale_median": float(np.median(s[~out.held]))
                             if (~out.held).any() else math.nan})
    return rows


def conformal_rows(seed: int = 0, protocols: Iterable[str] = ACI_PROTOCOLS,
                   scales: Iterable[float] = FRICTION_SCALES, name: str = "kalman",
                   log: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """The interval as it is and recalibrated online, per protocol x friction."""
    rows = []
    for protocol in protocols:
        for scale in scales:
            if log is not None:
                log(f"conformal: {protocol} friction x{scale:g}")
            res = run_protocol(protocol, seed=seed, friction_scale=scale)
            c = res.columns
            y, truth = _load_cell(c), c["tau_ext_nm"]
            rest = c["theta_dot_true_rad_s"] == 0.0
            out = estimate_batch(name, res.profile, c["theta_rad"], c["theta_dot_rad_s"],
                                 c["tau_robot_nm"])
            r = ConformalRecalibrator().process(out.tau_ankle_nm, out.tau_ankle_lo_nm,
                                                out.tau_ankle_hi_nm, out.held, y)
            rows.append({"protocol": protocol, "friction_scale": scale, "estimator": name,
                         "now": _figures(out.tau_ankle_lo_nm, out.tau_ankle_hi_nm, truth,
                                         rest),
                         "conformal": _figures(r.tau_ankle_lo_nm, r.tau_ankle_hi_nm, truth,
                                               rest)})
    return rows


def long_runs(seed: int = 0, cases: Iterable[tuple[str, float]] = LONG_RUNS,
              passes: int = LONG_PASSES, factors: Iterable[float] = MIS_SCALES,
              name: str = "kalman", log: Callable[[str], Any] | None = None
              ) -> list[dict[str, Any]]:
    """``passes`` passes of a protocol in one run; the base interval scaled by each factor,
    then recalibrated: coverage while not held (what the moving calibrator controls),
    overall, the mean miscoverage and Gibbs & Candès's bound, the scores."""
    gamma = resolve_conformal_params(None)["gamma"]
    rows = []
    for protocol, scale in cases:
        if log is not None:
            log(f"conformal long run: {protocol} friction x{scale:g}, {passes} passes")
        sim = Simulation(protocol, seed=seed, loop=True, friction_scale=scale)
        c = sim.step(passes * int(round(sim.protocol.duration_s / sim.dt_s)))
        y = _load_cell(c)
        out = estimate_batch(name, sim.profile, c["theta_rad"], c["theta_dot_rad_s"],
                             c["tau_robot_nm"])
        p, held = out.tau_ankle_nm, out.held
        mv = ~held
        for f in factors:
            lo = p - f * (p - out.tau_ankle_lo_nm)
            hi = p + f * (out.tau_ankle_hi_nm - p)
            r = ConformalRecalibrator().process(p, lo, hi, held, y)
            a_lo, a_hi = r.tau_ankle_lo_nm, r.tau_ankle_hi_nm
            rows.append({
                "protocol": protocol, "friction_scale": scale, "estimator": name,
                "factor": f, "samples": int(y.size), "moving_samples": int(mv.sum()),
                "base_coverage_moving": coverage(lo[mv], hi[mv], y[mv]),
                "coverage_moving": coverage(a_lo[mv], a_hi[mv], y[mv]),
                "base_coverage": coverage(lo, hi, y), "coverage": coverage(a_lo, a_hi, y),
                "mean_err_moving": float(np.nanmean(r.err[mv])),
                "bound": aci_bound(ALPHA, gamma, int(mv.sum())),
                "base_score": float(np.mean(winkler_score(lo, hi, y, ALPHA))),
                "score": float(np.mean(winkler_score(a_lo, a_hi, y, ALPHA)))})
    return rows


def online_calibration(seed: int = 0, log: Callable[[str], Any] | None = None
                       ) -> dict[str, Any]:
    """:func:`consistency_rows`, :func:`conformal_rows` and :func:`long_runs`."""
    return {"consistency": consistency_rows(seed, log=log),
            "conformal": conformal_rows(seed, log=log),
            "long_runs": long_runs(seed, log=log)}


# --- the Markdown ------------------------------------------------------------------------

def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{100.0 * x:.0f}"


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.2e}"


def _covs(f: dict[str, float]) -> str:
    return f"{_pct(f['coverage'])} / {_pct(f['coverage_moving'])} / {_pct(f['coverage_rest'])}"


def _consistency_lines(rows: list[dict[str, Any]]) -> list[str]:
    out = ["### Consistency of the Kalman filters (NIS, NEES)", "",
           "A filter whose model is exact has a normalized innovation squared (NIS, "
           "`y' S⁻¹ y`) of mean m, the measurement's dimension (2 for `kalman`, 1 for "
           "`kalman-momentum`), and a torque NEES `(τ̂ − τ)² / P_τ` of mean 1; the mean of a "
           "0.1 s window lies in its 95 % chi-square band 95 % of the time. The tests check "
           "both on a linear-Gaussian simulation drawn from the filter's own model "
           "(`tests/estimation/test_consistency.py`). Here, on the plant: mean, share of "
           "windows inside the band (%), verdict. **NIS-scaled** is the option that "
           "multiplies the moving interval by √(NIS / m) (0.5 s mean, clipped to ×¼..×4; "
           "the held interval never narrows): coverage all / moving / rest (%) and mean "
           "score S beside the interval as it is.", "",
           "| protocol | friction | filter | NIS mean (m) | NIS in band | NEES mean (1) | "
           "NEES in band | verdict NIS / NEES | coverage now | coverage NIS-scaled | "
           "S now | S NIS-scaled |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        nis, nees = r["nis"], r.get("nees", {})
        out.append(
            f"| {r['protocol']} | ×{r['friction_scale']:g} | {r['estimator']} | "
            f"{_num(nis['mean'])} ({nis['dof']}) | {_pct(nis['share_in_band'])} | "
            f"{_num(nees.get('mean', math.nan))} | {_pct(nees.get('share_in_band', math.nan))}"
            f" | {nis['verdict']} / {nees.get('verdict', '-')} | {_covs(r['now'])} | "
            f"{_covs(r['nis_scaled'])} | {r['now']['mean_score']:.2f} | "
            f"{r['nis_scaled']['mean_score']:.2f} |")
    worst = min((r["nis_scaled"]["coverage"] for r in rows), default=math.nan)
    better = sum(r["nis_scaled"]["mean_score"] < r["now"]["mean_score"] for r in rows)
    verdicts = {}
    for r in rows:
        verdicts[r["nis"]["verdict"]] = verdicts.get(r["nis"]["verdict"], 0) + 1
    full = [r["nees"]["mean"] for r in rows if r["friction_scale"] == 1.0 and "nees" in r
            and math.isfinite(r["nees"]["mean"])]
    nees_text = (f"at the thesis's friction (×1) the torque NEES runs from {_num(min(full))} "
                 f"to {_num(max(full))} (median {_num(float(np.median(full)))}) instead of 1"
                 if full else "")
    out += ["", f"NIS verdicts over these {len(rows)} runs: "
            + ", ".join(f"{v} {k}" for k, v in sorted(verdicts.items()))
            + ". The innovations are far smaller than the filters' covariance expects: the "
            "process noise Q of the angle and velocity (eq. 4.8, 4.11) is set wide so that "
            "the torque state follows the ankle, so NIS says the covariance of the measured "
            "states is too large, and nothing about the torque's own error; "
            + nees_text + " (far too small where the torque barely changes, too large "
            "on the ankle tests, whose friction the filters' model cannot hold). "
            f"The NIS-scaled option therefore narrows the moving interval to its ×¼ floor: "
            f"its lowest overall coverage is {_pct(worst)} % and it lowers the score in "
            f"{better} of {len(rows)} runs, so it stays an option (`talus estimate "
            "--nis-scale`), not the default. The moving interval comes from "
            "`estimation.intervals`' residual model, not from the filter's covariance; its "
            "honest check is the coverage above and the load cell below.", ""]
    return out


def _conformal_lines(rows: list[dict[str, Any]], long: list[dict[str, Any]]) -> list[str]:
    p = resolve_conformal_params(None)
    out = ["### Recalibrated online against a load cell (adaptive conformal inference)", "",
           "With a load cell (`talus estimate --conformal`), the interval's half-widths are "
           "rescaled online by adaptive conformal inference (Gibbs & Candès 2021, "
           "`estimation.conformal`): the scale is the quantile, at the level "
           "1 − α_t, of the last "
           f"{p['window_s']:g} s of scores |y − τ̂| / half-width, and "
           "α_t+1 = α_t + γ (α − err_t) with "
           f"α = {p['alpha']:g}, γ = {p['gamma']:g}; while the joint is held a separate "
           "calibrator may only widen the interval, which must keep the band static friction "
           "allows. It learns from the mock-up's load cell (eq. 4.1-4.2, with its noise) and, "
           "on the ankle, from the simulated torque; coverage and score are measured "
           "against the simulated, noise-free torque (so on the mock-up, whose interval "
           "is learnt around a noisy reading, coverage stays above 95 %). `kalman`, "
           "coverage all / moving / rest (%), median width and mean score S:", "",
           "| protocol | friction | coverage now | coverage recalibrated | width now / "
           "recalibrated (N m) | S now | S recalibrated |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        a, b = r["now"], r["conformal"]
        out.append(f"| {r['protocol']} | ×{r['friction_scale']:g} | {_covs(a)} | {_covs(b)} "
                   f"| {a['median_width_nm']:.2f} / {b['median_width_nm']:.2f} | "
                   f"{a['mean_score']:.2f} | {b['mean_score']:.2f} |")
    if long:
        out += ["", f"Long runs ({long[0]['samples'] // 1000}k+ samples, "
                f"{LONG_PASSES} passes of a protocol in one run) with the base interval made "
                "too narrow (×0.3) or too wide (×3) on purpose: coverage while not held (the "
                "part the moving calibrator controls) against the reading it learns from, "
                "before and after, overall, the mean "
                "miscoverage while moving against Gibbs & Candès's bound "
                "|mean err − α| ≤ (max(α₁, 1 − α₁) + γ) / (γ T), and the scores.", "",
                "| protocol | friction | base × | moving samples | coverage moving base → "
                "recalibrated (%) | overall base → recalibrated (%) | mean err moving "
                "(bound) | S base → recalibrated |",
                "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in long:
            out.append(
                f"| {r['protocol']} | ×{r['friction_scale']:g} | ×{r['factor']:g} | "
                f"{r['moving_samples']} | {100 * r['base_coverage_moving']:.1f} → "
                f"{100 * r['coverage_moving']:.1f} | {100 * r['base_coverage']:.1f} → "
                f"{100 * r['coverage']:.1f} | {r['mean_err_moving']:.4f} "
                f"(± {r['bound']:.4f}) | {r['base_score']:.2f} → {r['score']:.2f} |")
    out += ["", "Overall coverage stays above 95 % where the joint is held much of the time: "
            "there the interval must contain the whole friction band and is not narrowed.", ""]
    return out


def section(d: dict[str, Any] | None) -> list[str]:
    """The Markdown of :func:`online_calibration`'s results (empty without them)."""
    if not d:
        return []
    out: list[str] = []
    if d.get("consistency"):
        out += _consistency_lines(d["consistency"])
    if d.get("conformal") or d.get("long_runs"):
        out += _conformal_lines(d.get("conformal", []), d.get("long_runs", []))
    return out
