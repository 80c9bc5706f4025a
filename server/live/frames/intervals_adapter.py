"""The estimator's output as the live frames need it: the point, its 95 % interval, the
"held by friction" flag, the proven band and the passive/active split with their bands,
per frame.

One function reads the estimator's output, :func:`interval_fields`. In this order it takes
the point, the interval, the flag and the proven band

1. from the output, when the estimator gives them (``tau_ankle_lo_nm``,
   ``tau_ankle_hi_nm``, ``held``, ``tau_ankle_min_nm``, ``tau_ankle_max_nm``: attributes
   or ``extra`` keys, as :mod:`estimation.intervals` names them; an estimator with an
   interval of its own but no band gets the band NaN: it claims nothing proven);
2. else from an :class:`estimation.intervals.IntervalTracker` run beside the estimator
   (:class:`IntervalSource` keeps one per robot): its point (inside the physically
   possible band at rest), 95 % interval, held flag and proven band;
3. else ``tau +- z std`` (NaN without a covariance) with ``held`` False and no band (NaN).

The proven band as sent is never narrower than the interval: where something widened the
interval after the tracker (the online recalibration against a load cell,
:mod:`estimation.conformal`), the band widens with it, as ``talus estimate`` writes it, so
``min <= lo <= point <= hi <= max`` holds in every frame.

The split (docs/design.md) with its uncertainty::

    tau_passive = -K theta,            half_p = z se_K |theta|
    tau_active  = tau - tau_passive
    active_lo   = tau_active - hypot(tau - lo, half_p)
    active_hi   = tau_active + hypot(hi - tau, half_p)

with ``se_K`` the stiffness's standard error from the profile's
``provenance.uncertainties["stiffness_nm_per_rad"]`` (identification gives it), else
:data:`estimation.intervals.DEFAULT_RELATIVE_SE` of K. The passive part's error and the
ankle torque's are taken as independent, so the active half-widths add in quadrature.

:func:`interval_fields` is the readable numpy version. The worker's hot path,
:meth:`IntervalSource.frames`, computes the same split in one compiled pass
(:func:`_fill_frames`) that writes the kind-2 and kind-6 records straight into the
payloads, so a frame costs one kernel call, never a Python loop over samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from estimation.intervals import DEFAULT_RELATIVE_SE, Z95, IntervalTracker
from estimation.profile import Profile
from server.live import wire

#: :data:`server.live.wire.FLAG_HELD`, as a constant the compiled kernel can read.
_FLAG_HELD = wire.FLAG_HELD
#: 8-byte words per kind-6 record (the last one the flags), for the compiled fill.
_V3_WORDS = wire.ESTIMATE_V3_DTYPE.itemsize // 8


@dataclass
class IntervalColumns:
    """One frame's columns for the kind-6 estimate frame (all float arrays but ``held``)."""

    tau_ankle_nm: np.ndarray
    tau_ankle_std_nm: np.ndarray
    tau_ankle_lo_nm: np.ndarray
    tau_ankle_hi_nm: np.ndarray
    held: np.ndarray
    tau_passive_nm: np.ndarray
    tau_passive_lo_nm: np.ndarray
    tau_passive_hi_nm: np.ndarray
    tau_active_nm: np.ndarray
    tau_active_lo_nm: np.ndarray
    tau_active_hi_nm: np.ndarray
    tau_ankle_min_nm: np.ndarray
    tau_ankle_max_nm: np.ndarray


def stiffness_se_nm_per_rad(profile: Profile) -> float:
    """``se_K``: the identified standard error of K, else the default fraction of K."""
    prov = profile.provenance if isinstance(profile.provenance, Mapping) else {}
    unc = prov.get("uncertainties", {})
    se = unc.get("stiffness_nm_per_rad") if isinstance(unc, Mapping) else None
    if isinstance(se, (int, float)) and not isinstance(se, bool) and math.isfinite(se) \
            and se >= 0.0:
        return float(se)
    return DEFAULT_RELATIVE_SE * abs(profile.stiffness_nm_per_rad)


def _given(out, name: str, n: int) -> np.ndarray | None:
    """The output's column ``name`` (attribute or ``extra`` key) if it has one of length n."""
    value = getattr(out, name, None)
    if value is None:
        value = (getattr(out, "extra", None) or {}).get(name)
    if value is None:
        return None
    a = np.asarray(value)
    return a if a.shape == (n,) else None


def has_intervals(out) -> bool:
    """Whether the estimator's output carries its own interval (case 1 of the docstring)."""
    n = np.asarray(out.tau_ankle_nm).size
    return _given(out, "tau_ankle_lo_nm", n) is not None \
        and _given(out, "tau_ankle_hi_nm", n) is not None


def _point_interval(out, z: float, tracked) -> tuple[np.ndarray, ...]:
    """``(tau, std, lo, hi, held, min, max)`` by the order of the module docstring."""
    tau = np.asarray(out.tau_ankle_nm, dtype=float)
    n = tau.size
    std = np.asarray(out.tau_ankle_std_nm, dtype=float)
    lo, hi = _given(out, "tau_ankle_lo_nm", n), _given(out, "tau_ankle_hi_nm", n)
    if (lo is None or hi is None) and tracked is not None:
        out = tracked
        tau = np.asarray(tracked.tau_ankle_nm, dtype=float)
        lo, hi = tracked.tau_ankle_lo_nm, tracked.tau_ankle_hi_nm
    band_source = out
    if lo is None or hi is None:
        lo, hi = tau - z * std, tau + z * std           # NaN where there is no std
        band_source = None                              # and nothing proven
    else:
        lo, hi = lo.astype(float, copy=False), hi.astype(float, copy=False)
    held = _given(out, "held", n)
    held = np.zeros(n, dtype=np.bool_) if held is None else held.astype(np.bool_, copy=False)
    mn, mx = _band(band_source, n)
    return tau, std, lo, hi, held, mn, mx


def _band(out, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The proven band the source of the interval gives, NaN (unknown) where it gives none."""
    mn = None if out is None else _given(out, "tau_ankle_min_nm", n)
    mx = None if out is None else _given(out, "tau_ankle_max_nm", n)
    if mn is None or mx is None:
        return np.full(n, np.nan), np.full(n, np.nan)
    return mn.astype(float, copy=False), mx.astype(float, copy=False)


def outer_band(mn, lo, hi, mx) -> tuple[np.ndarray, np.ndarray]:
    """The proven band never narrower than the interval (module docstring), NaN kept:
    the numpy form of what :func:`_fill_frames` writes."""
    mn, lo, hi, mx = (np.asarray(a, dtype=float) for a in (mn, lo, hi, mx))
    return np.where(mn > lo, lo, mn), np.where(mx < hi, hi, mx)


def interval_fields(out, theta_rad: np.ndarray, stiffness_nm_per_rad: float,
                    stiffness_se: float, z: float = Z95, tracked=None) -> IntervalColumns:
    """The kind-6 columns of one frame from an estimator output (see the module docstring);
    ``tracked`` is the frame's :class:`estimation.intervals.IntervalOutput`, if any."""
    tau, std, lo, hi, held, mn, mx = _point_interval(out, z, tracked)
    mn, mx = outer_band(mn, lo, hi, mx)
    theta = np.asarray(theta_rad, dtype=float)
    passive = -stiffness_nm_per_rad * theta
    half_p = z * stiffness_se * np.abs(theta)
    active = tau - passive
    return IntervalColumns(
        tau_ankle_nm=tau, tau_ankle_std_nm=std, tau_ankle_lo_nm=lo, tau_ankle_hi_nm=hi,
        held=held, tau_passive_nm=passive, tau_passive_lo_nm=passive - half_p,
        tau_passive_hi_nm=passive + half_p, tau_active_nm=active,
        tau_active_lo_nm=active - np.hypot(tau - lo, half_p),
        tau_active_hi_nm=active + np.hypot(hi - tau, half_p),
        tau_ankle_min_nm=mn, tau_ankle_max_nm=mx)


class IntervalSource:
    """The kind-6 columns of one robot's frames, with the tracker's state between frames.

    ``IntervalSource(profile, dt_s)``; ``process(out, theta, theta_dot, tau_robot)`` per
    frame; ``reset()`` with the estimator. The tracker (compiled, one call per frame) runs
    only while the estimator's output has no interval of its own. If the tracker cannot be
    made or fails on a frame, that frame falls back to ``tau +- z std`` (``failures``
    counts them)."""

    def __init__(self, profile: Profile, dt_s: float):
        self.stiffness_nm_per_rad = profile.stiffness_nm_per_rad
        self.stiffness_se_nm_per_rad = stiffness_se_nm_per_rad(profile)
        self.failures = 0
        try:
            self.tracker = IntervalTracker(profile, dt_s)
        except Exception:   # noqa: BLE001 - an interval is an addition: never block estimates
            self.tracker = None
            self.failures += 1

    def reset(self) -> None:
        if self.tracker is not None:
            self.tracker.reset()

    def _track(self, out, theta_rad, theta_dot_rad_s, tau_robot_nm):
        if self.tracker is None or has_intervals(out):
            return None
        try:
            return self.tracker.process(theta_rad, theta_dot_rad_s, tau_robot_nm,
                                        out.tau_ankle_nm)
        except Exception:   # noqa: BLE001 - as above: this frame gets the fallback
            self.failures += 1
            return None

    def process(self, out, theta_rad, theta_dot_rad_s, tau_robot_nm) -> IntervalColumns:
        """The frame's columns (the readable path; :meth:`frames` is the worker's)."""
        return interval_fields(out, theta_rad, self.stiffness_nm_per_rad,
                               self.stiffness_se_nm_per_rad,
                               tracked=self._track(out, theta_rad, theta_dot_rad_s,
                                                   tau_robot_nm))

    def frames(self, first_seq: int, t_s, out, theta_rad, theta_dot_rad_s, tau_robot_nm
               ) -> tuple[bytes, bytes, np.ndarray]:
        """``(kind-2 payload, kind-6 payload, kind-6 records)`` of one frame: kind 2 with
        the estimator's own point (as before the intervals), kind 6 with the point of its
        interval and the proven band; the records are a read-only
        :data:`server.live.wire.ESTIMATE_V3_DTYPE` view of the kind-6 payload (for the
        alerts and the store)."""
        tracked = self._track(out, theta_rad, theta_dot_rad_s, tau_robot_nm)
        tau, std, lo, hi, held, mn, mx = _point_interval(out, Z95, tracked)
        n = tau.size
        v1 = bytearray(wire.HEADER_SIZE + n * wire.ESTIMATE_DTYPE.itemsize)
        v2 = bytearray(wire.HEADER_SIZE + n * wire.ESTIMATE_V3_DTYPE.itemsize)
        v1[:wire.HEADER_SIZE] = wire.encode_header(wire.KIND_ESTIMATES, n, first_seq)
        v2[:wire.HEADER_SIZE] = wire.encode_header(wire.KIND_ESTIMATES_V3, n, first_seq)
        m1 = np.frombuffer(v1, np.float64, offset=wire.HEADER_SIZE).reshape(n, 5)
        m2 = np.frombuffer(v2, np.float64, offset=wire.HEADER_SIZE).reshape(n, _V3_WORDS)
        _fill_frames(np.asarray(t_s, dtype=np.float64), np.asarray(out.tau_ankle_nm,
                     dtype=np.float64), std, tau, lo, hi, held, mn, mx,
                     np.asarray(theta_rad, dtype=np.float64), self.stiffness_nm_per_rad,
                     self.stiffness_se_nm_per_rad, Z95, m1, m2,
                     m2.view(np.uint64)[:, _V3_WORDS - 1])
        p2 = bytes(v2)
        return bytes(v1), p2, np.frombuffer(p2, wire.ESTIMATE_V3_DTYPE,
                                            offset=wire.HEADER_SIZE)


@njit(cache=True, nogil=True)
def fill_payloads(t, tau, std, lo, hi, held, mn, mx, theta, k, k_se, z, v1, v2):
    """:func:`_fill_frames` into the kind-2 and kind-6 payloads ``v1``, ``v2`` (bytearrays
    with their headers), the point ``tau`` in both (the compiled frame path,
    :mod:`server.live.frames.frame_path`); ``held`` nonzero where held, ``mn``, ``mx`` the
    proven band."""
    n = t.size
    m1 = np.frombuffer(v1, np.uint8).view(np.float64)[2:].reshape((n, 5))
    b2 = np.frombuffer(v2, np.uint8)
    m2 = b2.view(np.float64)[2:].reshape((n, _V3_WORDS))
    flags = b2.view(np.uint64)[2:].reshape((n, _V3_WORDS))[:, _V3_WORDS - 1]
    _fill_frames(t, tau, std, tau, lo, hi, held, mn, mx, theta, k, k_se, z, m1, m2, flags)


@njit(cache=True, nogil=True)
def _fill_frames(t, tau_raw, std, tau, lo, hi, held, mn, mx, theta, k, k_se, z, v1, v2,
                 flags):
    """Kind-2 rows ``v1`` and kind-6 rows ``v2`` (+ ``flags``) with the split of the module
    docstring: ``passive = -K theta``, ``active = tau - passive``, and the bands. The proven
    band is widened to hold an interval that was widened after the tracker (a NaN edge, no
    band, stays NaN: a comparison with NaN is false)."""
    for i in range(t.size):
        passive = -k * theta[i]
        half_p = z * k_se * abs(theta[i])
        v1[i, 0] = t[i]
        v1[i, 1] = tau_raw[i]
        v1[i, 2] = passive
        v1[i, 3] = tau_raw[i] - passive
        v1[i, 4] = std[i]
        active = tau[i] - passive
        v2[i, 0] = t[i]
        v2[i, 1] = tau[i]
        v2[i, 2] = passive
        v2[i, 3] = active
        v2[i, 4] = std[i]
        v2[i, 5] = lo[i]
        v2[i, 6] = hi[i]
        v2[i, 7] = passive - half_p
        v2[i, 8] = passive + half_p
        v2[i, 9] = active - math.hypot(tau[i] - lo[i], half_p)
        v2[i, 10] = active + math.hypot(hi[i] - tau[i], half_p)
        v2[i, 11] = lo[i] if mn[i] > lo[i] else mn[i]
        v2[i, 12] = hi[i] if mx[i] < hi[i] else mx[i]
        flags[i] = _FLAG_HELD if held[i] else 0
