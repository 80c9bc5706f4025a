"""Calibration of the 95 % intervals: every protocol, estimator and friction scale.

For each built-in protocol at friction x0.1, x0.5 and x1 and each estimator, the
simulated truth ``tau_ext`` is set beside two intervals:

- **before** (the estimators alone, as Talus was): ``tau_hat +- 2 std`` with the
  estimator's own standard deviation; the momentum observer has none, so its interval
  is the point itself (zero width);
- **now**: the estimator with :mod:`estimation.intervals` (its point, ``lo``, ``hi`` and
  the held flag).

Figures per run: coverage of the interval (share of samples with ``lo <= y <= hi``)
overall, on the samples where the joint moves and where it is at rest (the simulator's
true velocity is exactly 0), the median width, the mean interval (Winkler) score::

    S = (hi - lo) + (2 / a) max(lo - y, 0) + (2 / a) max(y - hi, 0),   a = 0.05

and the RMSE per phase of both points. :func:`calibration` computes them,
:func:`section` writes the report's Markdown.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from estimation.estimators import ESTIMATOR_NAMES, estimate_batch
from estimation.intervals import coverage, winkler_score
from estimation.sim import list_protocols, run_protocol

FRICTION_SCALES = (0.1, 0.5, 1.0)
ALPHA = 0.05


def _figures(lo, hi, y, point, phase, rest) -> dict[str, Any]:
    finite = np.isfinite(lo) & np.isfinite(hi)
    lo = np.where(finite, lo, point)
    hi = np.where(finite, hi, point)
    return {
        "coverage": coverage(lo, hi, y),
        "coverage_moving": coverage(lo[~rest], hi[~rest], y[~rest]),
        "coverage_rest": coverage(lo[rest], hi[rest], y[rest]),
        "median_width_nm": float(np.median(hi - lo)),
        "mean_score": float(np.mean(winkler_score(lo, hi, y, ALPHA))),
        "rmse_per_phase_nm": {str(p): float(np.sqrt(np.mean((point - y)[phase == p] ** 2)))
                              for p in dict.fromkeys(phase)},
    }


def run_one(protocol: str, scale: float, name: str, seed: int = 0,
            columns: dict | None = None, profile=None) -> dict[str, Any]:
    """Before/now figures of one protocol, friction scale and estimator."""
    if columns is None:
        res = run_protocol(protocol, seed=seed, friction_scale=scale)
        columns, profile = res.columns, res.profile
    c = columns
    y = c["tau_ext_nm"]
    rest = c["theta_dot_true_rad_s"] == 0.0
    phase = np.asarray(c["phase"])
    args = (profile, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    raw = estimate_batch(name, *args, intervals=False)
    now = estimate_batch(name, *args)
    std = np.nan_to_num(raw.tau_ankle_std_nm, nan=0.0)
    before = _figures(raw.tau_ankle_nm - 2.0 * std, raw.tau_ankle_nm + 2.0 * std, y,
                      raw.tau_ankle_nm, phase, rest)
    after = _figures(now.tau_ankle_lo_nm, now.tau_ankle_hi_nm, y, now.tau_ankle_nm, phase,
                     rest)
    return {"protocol": protocol, "friction_scale": scale, "estimator": name,
            "rest_share": float(np.mean(rest)), "held_share": float(np.mean(now.held)),
            "before": before, "now": after}


def calibration(seed: int = 0, protocols: Iterable[str] | None = None,
                scales: Iterable[float] = FRICTION_SCALES,
                log: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """:func:`run_one` for every protocol x friction scale x estimator (one seed)."""
    rows = []
    for protocol in (list(protocols) if protocols is not None else list_protocols()):
        for scale in scales:
            if log is not None:
                log(f"calibration: {protocol} friction x{scale:g}")
            res = run_protocol(protocol, seed=seed, friction_scale=scale)
            for name in ESTIMATOR_NAMES:
                rows.append(run_one(protocol, scale, name, seed, res.columns, res.profile))
    return rows


def limits(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Which rows meet the calibration's limits: coverage >= 90 % overall and at rest, mean score
    <= 0.7 x before, RMSE per phase <= 1.05 x before."""
    out = {"coverage": [], "score": [], "rmse": []}
    for r in rows:
        b, a = r["before"], r["now"]
        key = f"{r['protocol']} x{r['friction_scale']:g} {r['estimator']}"
        rest = a["coverage_rest"]
        if a["coverage"] < 0.9 or (math.isfinite(rest) and rest < 0.9):
            out["coverage"].append(key)
        if a["mean_score"] > 0.7 * b["mean_score"]:
            out["score"].append(key)
        worst = max(a["rmse_per_phase_nm"][p] / max(b["rmse_per_phase_nm"][p], 1e-12)
                    for p in b["rmse_per_phase_nm"])
        if worst > 1.05:
            out["rmse"].append(key)
    out["rows"] = len(rows)
    return out


THERAPIST_NOTE = (
    "**What \"held by friction\" means.** The robot's own joint has friction: below a "
    "certain push (about 3.9 N m on the Anklebot) it does not turn at all. While the foot "
    "is still, that friction absorbs whatever part of the ankle's effort the robot does not "
    "balance, so the motion tells us only that the ankle torque lies somewhere in a band "
    "about 8 N m wide; it cannot say where. Talus then shows that whole band (shaded on "
    "the plots, the samples flagged \"held\") and its best guess inside it, taken from what "
    "the joint showed the last time it moved or slipped. Once the foot moves again the "
    "torque is measured closely and the band narrows to a few tenths of a N m. A phase "
    "that was held most of the time says little about the ankle's torque: ask for larger "
    "movements, or raise the robot's stiffness K_v, so that the joint moves.")


def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{100.0 * x:.0f}"


def section(rows: list[dict[str, Any]], seed: int = 0) -> list[str]:
    """The report's Markdown section for :func:`calibration`'s rows."""
    if not rows:
        return []
    lim = limits(rows)
    out = ["## Calibration of the 95 % intervals", "",
           f"Every protocol at friction ×0.1, ×0.5 and ×1 (seed {seed}), every estimator. "
           "**Before**: the estimator alone, its point ± 2 standard deviations (the momentum "
           "observer has none: zero width). **Now**: the estimator with "
           "`estimation.intervals` (the band that static friction allows while the joint "
           "is held, the estimator's error model while it moves, the point projected into "
           "what physics allows). Coverage is the share of samples whose true torque lies "
           "in the interval (overall / moving / at rest, at rest = the simulator's joint "
           "exactly still), width the median, S the mean interval score "
           "(hi − lo) + (2/α)·max(lo − y, 0) + (2/α)·max(y − hi, 0) with α = 0.05 (lower "
           "is better), RMSE the worst phase's.", "",
           THERAPIST_NOTE, "",
           "| protocol | friction | estimator | at rest | coverage before (%) | coverage now "
           "(%) all / moving / rest | width before / now (N m) | S before | S now | "
           "worst-phase RMSE before / now (N m) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        b, a = r["before"], r["now"]
        worst_b = max(b["rmse_per_phase_nm"].values())
        worst_a = max(a["rmse_per_phase_nm"].values())
        out.append(
            f"| {r['protocol']} | ×{r['friction_scale']:g} | {r['estimator']} | "
            f"{_pct(r['rest_share'])} % | {_pct(b['coverage'])} | {_pct(a['coverage'])} / "
            f"{_pct(a['coverage_moving'])} / {_pct(a['coverage_rest'])} | "
            f"{b['median_width_nm']:.2f} / {a['median_width_nm']:.2f} | "
            f"{b['mean_score']:.2f} | {a['mean_score']:.2f} | {worst_b:.3f} / {worst_a:.3f} |")
    n = lim["rows"]
    out += ["",
            f"The calibration's limits over these {n} rows: coverage ≥ 90 % overall and at rest "
            f"missed in {len(lim['coverage'])}"
            + (f" ({', '.join(lim['coverage'])})" if lim["coverage"] else "")
            + f"; mean score ≤ 0.7 × before missed in {len(lim['score'])}"
            + (f" ({', '.join(lim['score'])})" if lim["score"] else "")
            + f"; RMSE per phase within 5 % of before missed in {len(lim['rmse'])}"
            + (f" ({', '.join(lim['rmse'])})" if lim["rmse"] else "") + ".",
            "",
            "Where the score is missed, the interval before was narrow because the error "
            "was small and the joint rarely moved under a load (the mock-up's Kalman filter, "
            "the friction protocols without an ankle): an interval that must contain the "
            "whole band static friction allows while the joint is held cannot be narrower "
            "than that band, 2 τ_s wide, however good the point inside it is.", ""]
    return out
