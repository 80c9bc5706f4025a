"""The passive/active split with a tracked stiffness (the ``--track-impedance`` option).

:class:`~estimation.identify.online.SessionTracker` runs over a recording frame by frame;
each sample gets the stiffness the tracker held *before* its frame (causal, as live)::

    passive = -K(t) theta,   half_p = z se_K(t) |theta|,   active = tau - passive

(:func:`estimation.model.passive_active_bands` with per-sample ``K`` and ``se_K``). In
passive phases ``K(t)`` is the recursive fit's; in active phases, with ``track_active``,
the active filter's (:mod:`estimation.identify.active`), else the passive fit's, held.
The estimators are untouched: ``K`` enters only the split (docs/design.md).
"""

from __future__ import annotations

import numpy as np

from estimation.identify.online import (
    ImpedancePrior,
    SessionTracker,
    body_mass_prior,
    profile_prior,
)
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile

#: Body mass of the prior when the profile holds no subject impedance, kg.
DEFAULT_BODY_MASS_KG = 68.0
#: Samples per tracker update over a recording.
FRAME_SAMPLES = 40


def prior_for(profile: Profile) -> ImpedancePrior:
    """The profile as the prior, or the case-study ankle at 68 kg when it has no K, B."""
    if profile.stiffness_nm_per_rad > 0 and profile.damping_nm_s_per_rad > 0:
        return profile_prior(profile)
    return body_mass_prior(DEFAULT_BODY_MASS_KG, inertia_kg_m2=profile.inertia_kg_m2 or None)


def passive_mask(phase, n: int) -> np.ndarray:
    """True where a recording's ``phase`` column says ``passive`` (mode name, any case)."""
    if phase is None:
        return np.ones(n, dtype=bool)
    return np.array([str(p).strip().lower() == "passive" for p in phase], dtype=bool)


def tracked_stiffness(theta_rad, tau_robot_nm, passive, profile: Profile, *,
                      dt_s: float = SAMPLE_TIME_S, track_active: bool = True,
                      prior: ImpedancePrior | None = None,
                      frame_samples: int = FRAME_SAMPLES) -> dict[str, np.ndarray]:
    """Per-sample ``stiffness_nm_per_rad``, ``stiffness_se_nm_per_rad``, ``active``
    (True where the active filter gave it) and ``method`` (``passive``, or the active
    filter's: ``filter``, ``band``, ``band-held``), plus the tracker's ``phase_records``."""
    theta = np.asarray(theta_rad, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    passive = np.asarray(passive, dtype=bool)
    n = theta.size
    grav = profile.gravity if profile.gravity.mass_kg > 0 else None
    st = SessionTracker(profile.friction, prior or prior_for(profile), dt_s=dt_s,
                        gravity=grav, track_active=track_active)
    k = np.empty(n)
    se = np.empty(n)
    src = np.zeros(n, dtype=bool)
    method = np.full(n, "passive", dtype=object)
    phase_no = np.r_[0, np.cumsum(passive[1:] != passive[:-1])]
    start = 0
    while start < n:
        stop = min(n, start + frame_samples)
        # a frame never spans a change of phase
        cut = np.flatnonzero(phase_no[start:stop] != phase_no[start])
        if cut.size:
            stop = start + int(cut[0])
        k_now, se_now, source = st.stiffness()
        k[start:stop], se[start:stop], src[start:stop] = k_now, se_now, source == "active"
        if source == "active":
            method[start:stop] = st.tracker.active.estimate(st.tracker.samples_seen).method
        st.update(theta[start:stop], tau[start:stop], phase=f"{phase_no[start] + 1}",
                  passive=bool(passive[start]))
        start = stop
    return {"stiffness_nm_per_rad": k, "stiffness_se_nm_per_rad": se, "active": src,
            "method": method, "phase_records": st.phase_records()}
