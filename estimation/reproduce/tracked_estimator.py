"""Fixed against tracked inertia/damping in the estimator, on ankle tests 1-4.

For each test and seed the estimator (registry defaults, with intervals) runs from (i) the
simulator's own profile and (ii) that profile with B and I both +50 % (``--scale``), once
with the profile's values fixed and once retuned from the online tracker
(:func:`estimation.identify.tracked_estimator.tracked_estimate`). Per phase: the RMSE of
the ankle torque against the simulator's load-cell torque (``tau_ext_nm``, as
:func:`estimation.reproduce.experiments.chapter5`), and the tracker's retunes.

``python -m estimation.reproduce.tracked_estimator [--seeds 1,2,3] [--estimator kalman]
[--track-inertia]`` prints the table docs/identification.md quotes.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import numpy as np

from estimation.estimators import make_estimator
from estimation.identify.tracked_estimator import tracked_estimate
from estimation.identify.tracked_split import passive_mask, prior_for
from estimation.reproduce.tracked import TESTS
from estimation.sim import run_protocol


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a - b)))) if a.size else float("nan")


def run_test(protocol: str, seed: int, estimator: str = "kalman", scale: float = 1.5,
             track_inertia: bool = False) -> list[dict[str, Any]]:
    """Per-phase RMSE, fixed and tracked, from the true and the scaled profile."""
    res = run_protocol(protocol, seed=seed)
    c, prof = res.columns, res.profile
    phase = np.asarray(c["phase"])
    args = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    passive = passive_mask(phase, phase.size)
    wrong = dataclasses.replace(prof, inertia_kg_m2=prof.inertia_kg_m2 * scale,
                                damping_nm_s_per_rad=prof.damping_nm_s_per_rad * scale)
    truth = c["tau_ext_nm"]
    out: dict[str, Any] = {}
    for case, p in (("true", prof), ("wrong", wrong)):
        out[f"{case}_fixed"] = make_estimator(estimator, p).process(*args).tau_ankle_nm
        # the tracker's prior is the profile the estimator starts from
        trk = tracked_estimate(make_estimator(estimator, p), *args, passive,
                               prior=prior_for(p), track_inertia=track_inertia)
        out[f"{case}_tracked"] = trk["output"].tau_ankle_nm
        out[f"{case}_changes"] = trk["changes"]
    rows = []
    for label in dict.fromkeys(phase.tolist()):
        m = phase == label
        row = {"test": protocol, "seed": seed, "phase": label}
        for case in ("true", "wrong"):
            row[f"{case}_fixed"] = _rmse(out[f"{case}_fixed"][m], truth[m])
            row[f"{case}_tracked"] = _rmse(out[f"{case}_tracked"][m], truth[m])
            last = out[f"{case}_changes"][-1] if out[f"{case}_changes"] else None
            row[f"{case}_retunes"] = len(out[f"{case}_changes"])
            start = prof if case == "true" else wrong
            row[f"{case}_b_final"] = (last["new_damping_nm_s_per_rad"] if last
                                      else start.damping_nm_s_per_rad)
            row[f"{case}_i_final"] = (last["new_inertia_kg_m2"] if last
                                      else start.inertia_kg_m2)
        rows.append(row)
    return rows


def experiment(seeds, estimator: str = "kalman", scale: float = 1.5,
               track_inertia: bool = False) -> list[dict[str, Any]]:
    """:func:`run_test` over the four tests and ``seeds``, averaged per (test, phase)."""
    keep: dict[tuple[str, str], list[dict]] = {}
    for name in TESTS:
        for seed in seeds:
            for row in run_test(name, seed, estimator, scale, track_inertia):
                keep.setdefault((name, row["phase"]), []).append(row)
    table = []
    for (name, label), rows in keep.items():
        avg = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]
               if k not in ("test", "seed", "phase")}
        table.append({"test": name, "phase": label, "seeds": len(rows), **avg})
    return table


COLUMNS = ("true_fixed", "true_tracked", "wrong_fixed", "wrong_tracked", "true_retunes",
           "wrong_retunes", "wrong_b_final", "wrong_i_final")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m estimation.reproduce.tracked_estimator")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--estimator", default="kalman")
    ap.add_argument("--scale", type=float, default=1.5,
                    help="the wrong profile's B and I as a multiple of the true ones")
    ap.add_argument("--track-inertia", action="store_true")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    print("RMSE (N m) against tau_ext_nm; true/wrong = started from the simulator's profile /"
          f" B and I x {a.scale:g}")
    print("test         phase     " + " ".join(f"{c:>13s}" for c in COLUMNS))
    for row in experiment(seeds, a.estimator, a.scale, a.track_inertia):
        print(f"{row['test']:12s} {row['phase']:9s} "
              + " ".join(f"{row[c]:13.3f}" for c in COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
