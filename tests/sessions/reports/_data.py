"""A closed-form session for the report tests: a 0.25 Hz sine, a passive ankle of known
stiffness K = 29.78 N m/rad, and an active torque in the two active phases."""

from __future__ import annotations

import copy
import math
from datetime import UTC, datetime

import numpy as np

from estimation.dynamometry import session_dynamometry
from estimation.metrics import summarize

K_TRUE = 29.78
FS = 200.0
W = 2 * math.pi * 0.25
A = 0.174


def session_report(session_id: int = 7, code: str = "S-001", seed: int = 0) -> dict:
    t = np.arange(0, 48, 1 / FS)
    ref = A * np.sin(W * t)
    th = 0.9 * A * np.sin(W * t - 0.2)
    thd = 0.9 * A * W * np.cos(W * t - 0.2)
    mode = np.where(t < 16, "passive", np.where(t < 32, "active-1", "active-3"))
    act = np.where(mode == "passive", 0.0, 3 * np.sin(W * t + 0.5) * np.exp(-(t - 16) / 40))
    rng = np.random.default_rng(seed)
    ank = -K_TRUE * th - 1.5 * thd + act + rng.normal(0, 0.1, t.size)
    pas = -K_TRUE * th
    rob = 40 * (ref - th) - 5 * thd
    data = dict(t_s=t, theta_rad=th, theta_ref_rad=ref, theta_dot_rad_s=thd, tau_ankle_nm=ank,
                tau_passive_nm=pas, tau_active_nm=ank - pas, tau_robot_nm=rob,
                tau_ankle_std_nm=np.full(t.size, 0.4))
    groups = [(m, np.flatnonzero(mode == m)) for m in ("passive", "active-1", "active-3")]
    dyn = session_dynamometry(data, groups, body_mass_kg=68.0)
    phases = []
    for k, ((m, idx), d) in enumerate(zip(groups, dyn["phases"], strict=True)):
        row = summarize(t[idx], th[idx], rob[idx], ank[idx], pas[idx], (ank - pas)[idx])
        metrics = {**row["overall"], "dynamometry": d}
        phases.append(dict(index=k, mode=m, k_v=40.0, b_v=5.0, t_start_s=float(t[idx[0]]),
                           t_end_s=float(t[idx[-1]]), metrics=metrics))
    overall = {**summarize(t, th, rob, ank, pas, ank - pas)["overall"],
               "dynamometry": dyn["overall"]}
    return dict(
        subject=dict(code=code, body_mass_kg=68.0, affected_side="left"),
        session=dict(id=session_id, started_at=datetime(2026, 12, 1, 9, 30, tzinfo=UTC),
                     ended_at=datetime(2026, 12, 1, 9, 31, tzinfo=UTC), robot_id="sim-1",
                     estimator="kalman", params={}, profile_version=2, status="completed",
                     n_samples=int(t.size), first_sample_t_s=0.0,
                     last_sample_t_s=float(t[-1])),
        phases=phases, overall=overall,
        series={k: v[::4] for k, v in data.items()},
        notes=["Active-1: the joint was held by friction 80 % of the time; raise K_v."],
        generator="Talus test")


def progress_report(n: int = 4) -> dict:
    """``n`` weekly sessions of one subject whose peak torque grows 15 % a week."""
    base = session_report()
    sessions = []
    for j in range(n):
        ov = copy.deepcopy(base["overall"])
        d = ov["dynamometry"]
        for key in ("peak_active_dorsi_nm", "peak_active_plantar_nm", "mean_work_j"):
            d[key] *= 1 + 0.15 * j
        d["passive_stiffness_nm_per_rad"] *= 1 - 0.04 * j
        sessions.append(dict(id=3 + j, started_at=datetime(2026, 11, 3 + 7 * j, 9, 0, tzinfo=UTC),
                             ended_at=datetime(2026, 11, 3 + 7 * j, 9, 20, tzinfo=UTC),
                             robot_id="sim-1", estimator="kalman", status="completed",
                             duration_s=1200.0, overall=ov, phases=base["phases"]))
    return dict(subject=base["subject"], sessions=sessions, generator="Talus test")
