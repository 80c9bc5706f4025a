"""The estimator with the tracked inertia and damping (``--track-estimator``).

:class:`~estimation.identify.online.SessionTracker` runs beside the estimator frame by frame
(learning in passive phases only); before each frame the tracker's estimate so far
(causal, as live) is checked by :func:`retune_values` and, when it is confident and says
something new, handed to :meth:`estimation.base.Estimator.retune`, which keeps the filter
state. The criterion (:data:`RETUNE_RELATIVE_SE`, :data:`RETUNE_MIN_PASSIVE_S`,
:data:`RETUNE_MIN_CHANGE`):

- the tracker has used at least ``RETUNE_MIN_PASSIVE_S`` of passive rows (moving samples);
- a value's standard error is under ``RETUNE_RELATIVE_SE`` of it (I only when the tracker
  tracks I; by default it keeps the profile's, :class:`OnlineImpedanceTracker`);
- it differs from the estimator's current value by more than ``RETUNE_MIN_CHANGE`` of it
  and by more than one standard error (no retune on every frame's noise).

Each change is recorded: the time of the first sample it applies to, old and new values,
the standard errors behind it. The same function decides in the worker
(:mod:`server.live.frames.online_id`, ``talus worker --online-id-estimator``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from estimation.base import EstimateOutput, Estimator
from estimation.identify.online import ImpedancePrior, SessionTracker, TrackedImpedance
from estimation.identify.tracked_split import FRAME_SAMPLES, prior_for
from estimation.model import SAMPLE_TIME_S

RETUNE_RELATIVE_SE = 0.05
RETUNE_MIN_PASSIVE_S = 1.0
RETUNE_MIN_CHANGE = 0.02
_FIELDS = ("inertia_kg_m2", "damping_nm_s_per_rad")


def retune_values(est: TrackedImpedance, passive_rows_s: float, current: dict[str, float]
                  ) -> dict[str, float] | None:
    """The values ``Estimator.retune`` should take now (module docstring), or None."""
    if passive_rows_s < RETUNE_MIN_PASSIVE_S:
        return None
    v, se = est.values(), est.uncertainties()
    out = {}
    for name in _FIELDS:
        new, s, old = v[name], se[name], current[name]
        if not (new > 0 and 0 < s < RETUNE_RELATIVE_SE * new):
            continue            # not tracked (se 0) or not confident
        if abs(new - old) > max(RETUNE_MIN_CHANGE * abs(old), s):
            out[name] = float(new)
    return out or None


def current_values(est: Estimator) -> dict[str, float]:
    """The estimator's inertia and damping now."""
    return {name: float(getattr(est.constants, name)) for name in _FIELDS}


def retune_from(est: Estimator, tracked: TrackedImpedance, passive_rows_s: float,
                t_s: float) -> dict[str, Any] | None:
    """Retune ``est`` if :func:`retune_values` says so; the change's record, or None."""
    values = retune_values(tracked, passive_rows_s, current_values(est))
    if values is None:
        return None
    change = est.retune(**values)
    if change is None:
        return None
    se = tracked.uncertainties()
    return {"t_s": float(t_s), **change,
            "inertia_se_kg_m2": se["inertia_kg_m2"],
            "damping_se_nm_s_per_rad": se["damping_nm_s_per_rad"],
            "passive_rows_s": float(passive_rows_s)}


def tracked_estimate(est: Estimator, theta_rad, theta_dot_rad_s, tau_robot_nm, passive, *,
                     dt_s: float = SAMPLE_TIME_S, prior: ImpedancePrior | None = None,
                     track_inertia: bool = False, t0_s: float = 0.0,
                     frame_samples: int = FRAME_SAMPLES) -> dict[str, Any]:
    """Run ``est`` over a recording, retuned from the tracker (module docstring).

    Returns ``output`` (:class:`EstimateOutput` of the whole recording), ``changes``
    (the records of :func:`retune_from`, ``t_s`` from ``t0_s``) and the tracker's
    ``phase_records``."""
    theta = np.ascontiguousarray(theta_rad, dtype=float)
    theta_dot = np.ascontiguousarray(theta_dot_rad_s, dtype=float)
    tau = np.ascontiguousarray(tau_robot_nm, dtype=float)
    passive = np.asarray(passive, dtype=bool)
    n = theta.size
    prof = est.profile
    grav = prof.gravity if prof.gravity.mass_kg > 0 else None
    st = SessionTracker(prof.friction, prior or prior_for(prof), dt_s=dt_s, gravity=grav,
                        track_inertia=track_inertia)
    phase_no = np.r_[0, np.cumsum(passive[1:] != passive[:-1])]
    parts: list[EstimateOutput] = []
    changes: list[dict[str, Any]] = []
    start = 0
    while start < n:
        stop = min(n, start + frame_samples)
        cut = np.flatnonzero(phase_no[start:stop] != phase_no[start])
        if cut.size:                      # a frame never spans a change of phase
            stop = start + int(cut[0])
        change = retune_from(est, st.last, st.tracker.rows_used * dt_s, t0_s + start * dt_s)
        if change is not None:
            changes.append(change)
        parts.append(est.process(theta[start:stop], theta_dot[start:stop], tau[start:stop]))
        st.update(theta[start:stop], tau[start:stop], phase=f"{phase_no[start] + 1}",
                  passive=bool(passive[start]))
        start = stop
    return {"output": _join(parts), "changes": changes, "phase_records": st.phase_records()}


def _join(parts: list[EstimateOutput]) -> EstimateOutput:
    def cat(name: str):
        first = getattr(parts[0], name)
        return None if first is None else np.concatenate([getattr(p, name) for p in parts])

    return EstimateOutput(
        tau_ankle_nm=cat("tau_ankle_nm"), tau_ankle_std_nm=cat("tau_ankle_std_nm"),
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in parts[0].extra},
        tau_ankle_lo_nm=cat("tau_ankle_lo_nm"), tau_ankle_hi_nm=cat("tau_ankle_hi_nm"),
        held=cat("held"))
