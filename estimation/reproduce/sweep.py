"""The held-joint logic over many noise draws, and on recordings from elsewhere.

One seed can flatter or shame any default: whether the logic for a joint held by friction
helps or harms can turn on nothing but the sensor noise. So the reproduction runs every test
protocol at friction x0.1, x0.5 and x1 over at least ten noise seeds, for every estimator,
with the default output beside the estimator alone, and reports the median and the worst
case of each figure, not one run:

- the RMSE of the default over that of the estimator alone, per phase (1: no change; the
  default must stay within 1.05 in every phase of every run);
- the 95 % interval's coverage of the simulated truth, overall and on the held samples;
- the proven band's coverage of the truth where the simulated joint is truly stuck;
- the mean interval score.

Talus's own simulator shares Talus's friction model, so it cannot show where the model is
wrong; :func:`reference_table` runs the same figures on the recordings of an independent
simulator kept in ``tests/data/reference/recordings`` (:mod:`estimation.validate`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from estimation.estimators import ESTIMATOR_NAMES, estimate_batch
from estimation.intervals import winkler_score
from estimation.reproduce.calibration import FRICTION_SCALES
from estimation.sim import run_protocol

#: The protocols of the sweep: the thesis's validation tests (chapters 4 and 5).
SWEEP_PROTOCOLS = ("mockup-test1", "mockup-test2", "ankle-test1", "ankle-test2",
                   "ankle-test3", "ankle-test4")


def _one(protocol: str, scale: float, seed: int, estimators: Sequence[str]) -> list[dict]:
    res = run_protocol(protocol, seed=seed, friction_scale=scale)
    c, prof = res.columns, res.profile
    args = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    y = c["tau_ext_nm"]
    phase = np.asarray(c["phase"]).astype(str)
    stuck = np.asarray(c["theta_dot_true_rad_s"]) == 0.0
    out = []
    for name in estimators:
        alone = estimate_batch(name, prof, *args, intervals=False).tau_ankle_nm
        d = estimate_batch(name, prof, *args)
        inside = (y >= d.tau_ankle_lo_nm) & (y <= d.tau_ankle_hi_nm)
        proven = (y >= d.tau_ankle_min_nm) & (y <= d.tau_ankle_max_nm)
        ratios = {}
        for p in dict.fromkeys(phase.tolist()):
            m = phase == p
            ra = math.sqrt(float(np.mean((alone[m] - y[m]) ** 2)))
            rd = math.sqrt(float(np.mean((d.tau_ankle_nm[m] - y[m]) ** 2)))
            ratios[p] = rd / ra if ra > 0 else math.nan
        out.append({
            "protocol": protocol, "friction_scale": scale, "seed": seed, "estimator": name,
            "ratio": ratios, "coverage": float(np.mean(inside)),
            "coverage_held": float(np.mean(inside[d.held])) if d.held.any() else math.nan,
            "proven_stuck": float(np.mean(proven[stuck])) if stuck.any() else math.nan,
            "score": float(np.mean(winkler_score(d.tau_ankle_lo_nm, d.tau_ankle_hi_nm, y)))})
    return out


def seed_sweep(seeds: Iterable[int], estimators: Sequence[str] = ESTIMATOR_NAMES,
               protocols: Sequence[str] = SWEEP_PROTOCOLS,
               scales: Sequence[float] = FRICTION_SCALES,
               log: Callable[[str], Any] | None = None) -> list[dict]:
    """Every run's figures (one dict per protocol x friction x seed x estimator)."""
    seeds = list(seeds)
    runs: list[dict] = []
    for protocol in protocols:
        for scale in scales:
            if log is not None:
                log(f"  seed sweep: {protocol} at friction x{scale:g}, {len(seeds)} seeds")
            for seed in seeds:
                runs.extend(_one(protocol, scale, seed, estimators))
    return runs


def _nan_stat(values: list[float], fn) -> float:
    v = [x for x in values if isinstance(x, float) and math.isfinite(x)]
    return float(fn(v)) if v else math.nan


def summarise(runs: list[dict]) -> list[dict]:
    """Median and worst per protocol x friction x estimator x phase."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["protocol"], r["friction_scale"], r["estimator"]), []).append(r)
    rows = []
    for (protocol, scale, name), rs in groups.items():
        for p in rs[0]["ratio"]:
            ratios = [r["ratio"][p] for r in rs]
            rows.append({
                "protocol": protocol, "friction_scale": scale, "estimator": name, "phase": p,
                "seeds": len(rs),
                "ratio_median": _nan_stat(ratios, np.median),
                "ratio_worst": _nan_stat(ratios, max),
                "coverage_median": _nan_stat([r["coverage"] for r in rs], np.median),
                "coverage_worst": _nan_stat([r["coverage"] for r in rs], min),
                "coverage_held_median": _nan_stat([r["coverage_held"] for r in rs], np.median),
                "coverage_held_worst": _nan_stat([r["coverage_held"] for r in rs], min),
                "proven_stuck_worst": _nan_stat([r["proven_stuck"] for r in rs], min),
                "score_median": _nan_stat([r["score"] for r in rs], np.median)})
    return rows


def _f(v: float, spec: str = ".2f") -> str:
    return "-" if not (isinstance(v, float) and math.isfinite(v)) else format(v, spec)


def sweep_section(r: dict[str, Any]) -> list[str]:
    """The Markdown of the seed sweep (medians and worst cases)."""
    rows = r.get("seed_sweep")
    if not rows:
        return []
    seeds = rows[0]["seeds"]
    L = ["## The held-joint logic over many noise draws\n",
         f"Every protocol x friction x0.1 / x0.5 / x1 x {seeds} noise seeds, every estimator, "
         "the default output (held-joint logic and intervals) beside the estimator alone. "
         "*ratio*: RMSE of the default over the estimator alone in that phase, median and "
         "worst of the seeds (1.05 is the most the default may lose); *coverage*: of the "
         "95 % interval, overall and on held samples, median [worst]; *proven*: the proven "
         "band's worst coverage of the truth where the joint is truly stuck; *score*: the "
         "median mean interval score (N m).\n",
         "| protocol | friction | estimator | phase | ratio median | ratio worst | coverage "
         "| held coverage | proven | score |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        L.append(f"| {x['protocol']} | x{x['friction_scale']:g} | {x['estimator']} | "
                 f"{x['phase']} | {_f(x['ratio_median'])} | {_f(x['ratio_worst'])} | "
                 f"{_f(x['coverage_median'], '.3f')} [{_f(x['coverage_worst'], '.3f')}] | "
                 f"{_f(x['coverage_held_median'], '.3f')} "
                 f"[{_f(x['coverage_held_worst'], '.3f')}] | "
                 f"{_f(x['proven_stuck_worst'], '.3f')} | {_f(x['score_median'])} |")
    worst = max(rows, key=lambda x: x["ratio_worst"] if math.isfinite(x["ratio_worst"])
                else -1.0)
    active = [x["ratio_median"] for x in rows if x["phase"].startswith("active")
              and x["friction_scale"] >= 0.5]
    L.append("")
    L.append(f"Worst ratio of any phase of any run: {_f(worst['ratio_worst'])} "
             f"({worst['protocol']}, x{worst['friction_scale']:g}, {worst['estimator']}, "
             f"{worst['phase']}). Median ratio over the active phases at friction >= x0.5: "
             f"{_f(float(np.median(active)) if active else math.nan)}.\n")
    return L


def reference_section(r: dict[str, Any]) -> list[str]:
    """The Markdown of the independent recordings' table."""
    rows = r.get("reference_recordings")
    if rows is None:
        return []
    L = ["## On recordings from an independent simulator\n",
         "Recordings made by a simulator that is not Talus's (another friction curve, with a "
         "Stribeck drop no profile names; `tests/data/reference/recordings`), each with its "
         "true profile and its noiseless truth. Per phase: RMSE of the default and of the "
         "estimator alone (N m) and their ratio; coverage of the 95 % interval overall, "
         "moving and held; the proven band's coverage on the truly stuck rows (where the "
         "truth says which) or the held ones; mean width and interval score (N m). "
         "`talus validate` prints the same table for any recording with a load cell.\n",
         "| recording | estimator | phase | RMSE | alone | ratio | coverage | moving | held "
         "| proven | width | score |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        pc = x["proven_coverage_stuck"]
        if not (isinstance(pc, float) and math.isfinite(pc)):
            pc = x["proven_coverage"]
        L.append(f"| {x['recording'].split('.csv')[0]} | {x['estimator']} | {x['phase']} | "
                 f"{_f(x['rmse_default_nm'], '.3f')} | {_f(x['rmse_alone_nm'], '.3f')} | "
                 f"{_f(x['ratio'])} | {_f(x['coverage'], '.3f')} | "
                 f"{_f(x['coverage_moving'], '.3f')} | {_f(x['coverage_held'], '.3f')} | "
                 f"{_f(pc, '.3f')} | {_f(x['mean_width_nm'])} | {_f(x['interval_score'])} |")
    L.append("")
    return L
