"""Fixed against tracked stiffness on the simulator's ankle tests 1-4.

For each test and seed: the estimator's ankle torque (registry defaults, with intervals),
split with the profile's fixed K and with the tracked K
(:func:`estimation.identify.tracked_split.tracked_stiffness`, active phases tracked),
and per phase:

- ``k_eff``: the simulator's true stiffness ``K (1 + r_K a)`` (column
  ``stiffness_true_nm_per_rad``), mean over the phase; ``k_tracked`` the tracked K's mean,
  ``k_se`` its mean standard error; ``k_err_fixed`` / ``k_err_tracked``: RMS of
  ``K - K_eff(t)`` over the phase's samples;
- ``rmse_active_fixed`` / ``rmse_active_tracked`` against the simulator's active torque
  (``tau_active_true_nm = tau_ankle + K theta``, the passive K's split, so the
  stiffening counts as active), and ``..._vol_...`` against its voluntary torque
  (``tau_voluntary_true_nm``, the split a tracked K aims at: the stiffening not active);
  ``rmse_vol_oracle``: the same with the true ``K_eff(t)`` in the split, the most any
  tracking could gain.

:func:`truth_fit` is the best the data allow. ``python -m estimation.reproduce.tracked
[--seeds 1,2,3] [--estimator kalman]`` prints both (docs/identification.md quotes them).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from estimation.estimators import estimate_batch
from estimation.identify.tracked_split import passive_mask, tracked_stiffness
from estimation.model import SAMPLE_TIME_S
from estimation.sim import run_protocol

TESTS = ("ankle-test1", "ankle-test2", "ankle-test3", "ankle-test4")


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def run_test(protocol: str, seed: int, estimator: str = "kalman",
             track_active: bool = True) -> list[dict[str, Any]]:
    """Per-phase figures of the module docstring for one seeded run."""
    res = run_protocol(protocol, seed=seed)
    c, prof = res.columns, res.profile
    phase = np.asarray(c["phase"])
    out = estimate_batch(estimator, prof, c["theta_rad"], c["theta_dot_rad_s"],
                         c["tau_robot_nm"], dt_s=SAMPLE_TIME_S, intervals=True)
    tau = out.tau_ankle_nm
    trk = tracked_stiffness(c["theta_rad"], c["tau_robot_nm"], passive_mask(phase, tau.size),
                            prof, track_active=track_active)
    theta = c["theta_rad"]
    k_fix = prof.stiffness_nm_per_rad
    k_trk = trk["stiffness_nm_per_rad"]
    act_fix = tau + k_fix * theta
    act_trk = tau + k_trk * theta
    act_oracle = tau + c["stiffness_true_nm_per_rad"] * theta    # the true K_eff(t)
    rows = []
    for label in dict.fromkeys(phase.tolist()):
        m = phase == label
        k_eff = c["stiffness_true_nm_per_rad"][m]
        rows.append({
            "test": protocol, "seed": seed, "phase": label,
            "k_eff": float(k_eff.mean()), "k_tracked": float(k_trk[m].mean()),
            "k_se": float(trk["stiffness_se_nm_per_rad"][m].mean()),
            "k_err_fixed": _rms(k_fix - k_eff), "k_err_tracked": _rms(k_trk[m] - k_eff),
            "rmse_active_fixed": _rms(act_fix[m] - c["tau_active_true_nm"][m]),
            "rmse_active_tracked": _rms(act_trk[m] - c["tau_active_true_nm"][m]),
            "rmse_vol_fixed": _rms(act_fix[m] - c["tau_voluntary_true_nm"][m]),
            "rmse_vol_tracked": _rms(act_trk[m] - c["tau_voluntary_true_nm"][m]),
            "rmse_vol_oracle": _rms(act_oracle[m] - c["tau_voluntary_true_nm"][m]),
        })
    return rows


def truth_fit(protocol: str, seed: int) -> dict[str, float]:
    """What the data allow at best: least squares of the simulator's *true* ankle torque on
    ``[theta, theta_d, 1]`` (a constant voluntary torque) over the active phase, against
    the mean true ``K_eff``. Far from ``K_eff`` where the voluntary torque moves with the
    angle, whatever the estimator or the tracker."""
    res = run_protocol(protocol, seed=seed)
    c = res.columns
    m = np.asarray(c["phase"]) != "passive"
    X = np.column_stack([c["theta_true_rad"][m], c["theta_dot_true_rad_s"][m],
                         np.ones(int(m.sum()))])
    p = np.linalg.lstsq(X, -c["tau_ext_nm"][m], rcond=None)[0]
    return {"k_fit": float(p[0]), "k_eff": float(c["stiffness_true_nm_per_rad"][m].mean())}


def experiment(seeds, estimator: str = "kalman", track_active: bool = True
               ) -> list[dict[str, Any]]:
    """:func:`run_test` over the four tests and ``seeds``, averaged per (test, phase)."""
    keep: dict[tuple[str, str], list[dict]] = {}
    for name in TESTS:
        for seed in seeds:
            for row in run_test(name, seed, estimator, track_active):
                keep.setdefault((name, row["phase"]), []).append(row)
    table = []
    for (name, label), rows in keep.items():
        avg = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]
               if k not in ("test", "seed", "phase")}
        table.append({"test": name, "phase": label, "seeds": len(rows), **avg})
    return table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m estimation.reproduce.tracked")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--estimator", default="kalman")
    ap.add_argument("--hold-active", action="store_true",
                    help="hold the passive K through active phases (no active filter)")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    cols = ("k_eff", "k_tracked", "k_se", "k_err_fixed", "k_err_tracked",
            "rmse_active_fixed", "rmse_active_tracked", "rmse_vol_fixed", "rmse_vol_tracked",
            "rmse_vol_oracle")
    print("test         phase     " + " ".join(f"{c:>12s}" for c in cols))
    for row in experiment(seeds, a.estimator, not a.hold_active):
        print(f"{row['test']:12s} {row['phase']:9s} "
              + " ".join(f"{row[c]:12.3f}" for c in cols))
    print("least squares of the true ankle torque on [theta, theta_d, 1], active phases:")
    for name in TESTS:
        fits = [truth_fit(name, seed) for seed in seeds]
        print(f"{name:12s} K fit " + " ".join(f"{f['k_fit']:7.1f}" for f in fits)
              + "   K_eff " + " ".join(f"{f['k_eff']:5.1f}" for f in fits))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
