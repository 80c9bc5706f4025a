"""Repetitions of a phase, their work and the fatigue index (part of :mod:`estimation.dynamometry`).

Sign convention (docs/design.md): theta > 0 is dorsiflexion; ``tau_active`` is the part
of the estimated ankle torque the subject produces.

Repetitions. A repetition is one full cycle of the motion: the span between two
successive upward crossings of the midline ``c = (max x + min x) / 2`` of the driving
signal ``x``, which is the reference angle ``theta_ref`` when the robot follows one that
moves (peak to peak at least :data:`MIN_CYCLE_RAD`), otherwise the measured angle. A
crossing counts only if ``x`` went below ``c - h`` since the previous one (hysteresis
``h = HYSTERESIS * (max x - min x) / 2``), so noise at the midline does not split a
cycle. Partial cycles at the ends of a phase are not repetitions. Per repetition::

    work_j        = sum_i max(tau_mid_i * dtheta_i, 0)       (positive work of the active torque,
                                                              the dynamometer's "work": J = N m rad)
    net_work_j    = sum_i tau_mid_i * dtheta_i               (= integral tau_active dtheta)
    mean_power_w  = work_j / (t_end - t_start)

with ``tau_mid_i = (tau_i + tau_{i+1}) / 2`` and ``dtheta_i = theta_{i+1} - theta_i``
(the trapezoid rule for the integral of tau over theta). The work's uncertainty is
``sum_i s_mid_i * |dtheta_i|`` (fully correlated errors, as above).

Fatigue index (the dynamometers' "work fatigue": work of the last third of the
repetitions against the first third), for ``n >= 3`` repetitions, ``k = n // 3``::

    fatigue_index_percent = (1 - sum_{last k} work / sum_{first k} work) * 100

Positive when the subject did less work at the end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: The driving signal must move at least this much (peak to peak) to make repetitions: 1 deg.
MIN_CYCLE_RAD = math.radians(1.0)
#: Hysteresis of the midline crossing, as a fraction of the half range.
HYSTERESIS = 0.25

__all__ = ["HYSTERESIS", "MIN_CYCLE_RAD", "Repetition", "fatigue_index_percent",
           "repetition_bounds", "repetitions_of", "work_j"]


def repetition_bounds(x: np.ndarray, hysteresis: float = HYSTERESIS) -> list[tuple[int, int]]:
    """``[(i0, i1), ...]``: sample spans ``x[i0:i1]`` of complete cycles of ``x``.

    Cycles run from an upward crossing of the midline to the next one (see the module
    docstring); ``x`` must be finite."""
    x = np.asarray(x, dtype=float)
    if x.size < 3:
        return []
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi - lo <= 0.0:
        return []
    c = 0.5 * (hi + lo)
    h = hysteresis * 0.5 * (hi - lo)
    up = np.flatnonzero((x[:-1] < c) & (x[1:] >= c)) + 1
    low_count = np.cumsum(x < c - h)
    kept: list[int] = []
    for i in up:
        since = low_count[i - 1] - (low_count[kept[-1] - 1] if kept else 0)
        if since > 0:
            kept.append(int(i))
    return list(zip(kept[:-1], kept[1:], strict=True))


def work_j(theta_rad: np.ndarray, tau_nm: np.ndarray) -> tuple[float, float]:
    """``(positive work, net work)`` of ``tau`` over the path ``theta`` (trapezoid), J."""
    dtheta = np.diff(theta_rad)
    tau_mid = 0.5 * (tau_nm[1:] + tau_nm[:-1])
    p = tau_mid * dtheta
    return float(np.sum(np.maximum(p, 0.0))), float(np.sum(p))


def fatigue_index_percent(work_per_repetition_j: Sequence[float]) -> float | None:
    """``(1 - W_last_third / W_first_third) * 100``; None below 3 repetitions or no work."""
    w = np.asarray(work_per_repetition_j, dtype=float)
    k = w.size // 3
    if k < 1:
        return None
    first, last = float(np.sum(w[:k])), float(np.sum(w[-k:]))
    if not first > 0.0:
        return None
    return (1.0 - last / first) * 100.0

@dataclass(frozen=True)
class Repetition:
    index: int
    t_start_s: float
    t_end_s: float
    work_j: float
    work_std_j: float | None
    net_work_j: float
    mean_power_w: float
    peak_active_dorsi_nm: float | None
    peak_active_plantar_nm: float | None
    time_to_peak_dorsi_s: float | None
    time_to_peak_plantar_s: float | None


def repetitions_of(b: Mapping[str, np.ndarray]) -> tuple[list[Repetition], str | None]:
    """The repetitions of block means ``b`` and the signal that drove them."""
    t, th, tau = b["t_s"], b["theta_rad"], b["tau_active_nm"]
    ref = b["theta_ref_rad"]
    source, driver = None, None
    if ref.size and np.isfinite(ref).all() and np.ptp(ref) >= MIN_CYCLE_RAD:
        source, driver = "theta_ref_rad", ref
    elif th.size and np.ptp(th) >= MIN_CYCLE_RAD:
        source, driver = "theta_rad", th
    if driver is None:
        return [], None
    std = b["tau_active_std_nm"]
    reps = []
    for j, (i0, i1) in enumerate(repetition_bounds(driver)):
        sl = slice(i0, i1 + 1)  # the closed cycle: it ends on the sample where the next starts
        w_pos, w_net = work_j(th[sl], tau[sl])
        w_std = None
        if np.isfinite(std[sl]).all():
            s_mid = 0.5 * (std[sl][1:] + std[sl][:-1])
            w_std = float(np.sum(s_mid * np.abs(np.diff(th[sl]))))
        dur = float(t[i1] - t[i0])
        seg = tau[i0:i1]
        kd, kp = int(np.argmax(seg)), int(np.argmin(seg))
        reps.append(Repetition(
            index=j + 1, t_start_s=float(t[i0]), t_end_s=float(t[i1]), work_j=w_pos,
            work_std_j=w_std, net_work_j=w_net,
            mean_power_w=w_pos / dur if dur > 0 else math.nan,
            peak_active_dorsi_nm=float(seg[kd]) if seg[kd] > 0 else None,
            peak_active_plantar_nm=float(-seg[kp]) if seg[kp] < 0 else None,
            time_to_peak_dorsi_s=float(t[i0 + kd] - t[i0]) if seg[kd] > 0 else None,
            time_to_peak_plantar_s=float(t[i0 + kp] - t[i0]) if seg[kp] < 0 else None))
    return reps, source
