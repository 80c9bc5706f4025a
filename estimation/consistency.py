"""Is a Kalman filter's covariance honest? NIS and NEES with chi-square bounds.

A filter whose model is exact has white innovations ``y_k = z_k - H x_k-`` with covariance
``S_k = H P_k- H' + R``, so the **normalized innovation squared**::

    NIS_k = y_k' S_k^-1 y_k  ~  chi2(m)        m = the measurement's dimension

(``m`` = 2 for :mod:`estimation.kalman`, ``z = [theta_dot, theta]``; 1 for
:mod:`estimation.kalman_momentum`, ``z = I theta_dot``). The filters write ``NIS_k`` in
``extra["nis"]`` (NaN on a run's first sample, which has no prediction). Where the truth
is known (the simulator), the **normalized estimation error squared** of the torque
state::

    NEES_k = (tau_hat_k - tau_k)^2 / P_tau,k  ~  chi2(1)      P_tau = std^2

Both have the mean of their degrees of freedom. Over a window of ``n`` samples the mean of
``n`` independent chi2(m) values lies, with probability 95 %, in::

    [chi2.ppf(0.025, n m) / n,  chi2.ppf(0.975, n m) / n]                 (the 95 % band)

(the NEES of a filter is correlated from sample to sample, so its band is a guide, not a
test). :func:`windowed` cuts a run into windows of ``window_s`` (the last, partial one
dropped) and :func:`check` gives the run's verdict: **consistent** when at least
:data:`CONSISTENT_SHARE` of the windows lie in the band, else **optimistic** (the mean above
the band more often than below: the covariance is too small, the filter trusts itself too
much) or **pessimistic** (too large).

:class:`NisScaler` is the option that rescales the moving interval of
:mod:`estimation.intervals` by ``sqrt(NIS_ema / m)`` (an exponential mean over
``window_s``), clipped to ``[1 / max_scale, max_scale]``; the held interval is never
narrowed (it must contain the band static friction allows). A stream cut into frames
equals one batch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit
from scipy import stats

from estimation import kalman, kalman_momentum
from estimation.errors import ParameterError
from estimation.model import SAMPLE_TIME_S

#: Measurement dimension m of each filter (the rows of its ``H``): NIS ~ chi2(m).
MEASUREMENT_DIM: dict[str, int] = {kalman.NAME: int(kalman.H.shape[0]),
                                   kalman_momentum.NAME: int(kalman_momentum.H.shape[0])}
#: Degrees of freedom of the torque state's NEES.
NEES_DIM = 1
#: Two-sided level of the windows' chi-square band.
BAND_LEVEL = 0.95
#: Default window of the windowed means, s.
WINDOW_S = 0.1
#: Share of windows inside the band for the verdict "consistent".
CONSISTENT_SHARE = 0.9


def chi2_band(dof: int, n: int, level: float = BAND_LEVEL) -> tuple[float, float]:
    """The ``level`` two-sided band of the mean of ``n`` independent chi2(``dof``) values."""
    if dof < 1 or n < 1:
        raise ParameterError(f"chi2_band needs dof >= 1 and n >= 1, got {dof}, {n}")
    a = 0.5 * (1.0 - level)
    return (float(stats.chi2.ppf(a, n * dof)) / n, float(stats.chi2.ppf(1.0 - a, n * dof)) / n)


def nees(tau_hat_nm, std_nm, tau_true_nm) -> np.ndarray:
    """The torque state's NEES ``(tau_hat - tau)^2 / std^2`` per sample (NaN where std is 0
    or a value is missing)."""
    tau_hat, std, tau = (np.asarray(a, dtype=float) for a in (tau_hat_nm, std_nm, tau_true_nm))
    var = std * std
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(var > 0.0, (tau_hat - tau) ** 2 / var, np.nan)


def windowed(values, window: int) -> np.ndarray:
    """Means over consecutive windows of ``window`` samples (the last, partial one dropped;
    a window holding a NaN, e.g. a run's first NIS, is the mean of the rest)."""
    v = np.asarray(values, dtype=float)
    n = v.size // window
    if n == 0:
        return np.empty(0)
    with np.errstate(invalid="ignore"):
        return np.nanmean(v[:n * window].reshape(n, window), axis=1)


@dataclass
class Consistency:
    """A run's NIS or NEES figures (:func:`check`)."""

    dof: int
    mean: float                  # over the run; the expected value is ``dof``
    window_s: float
    windows: int
    band_lo: float
    band_hi: float
    share_in_band: float         # of the windows
    share_above: float
    share_below: float
    verdict: str                 # consistent / optimistic / pessimistic / "-" (no window)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def check(values, dof: int, dt_s: float = SAMPLE_TIME_S, window_s: float = WINDOW_S,
          mask=None) -> Consistency:
    """The verdict on per-sample NIS or NEES ``values`` of ``dof`` degrees of freedom.

    ``mask`` (optional) keeps only some samples (e.g. the moving ones) before windowing.
    """
    v = np.asarray(values, dtype=float)
    if mask is not None:
        v = v[np.asarray(mask, dtype=bool)]
    window = max(1, int(round(window_s / dt_s)))
    w = windowed(v, window)
    w = w[np.isfinite(w)]
    lo, hi = chi2_band(dof, window)
    finite = v[np.isfinite(v)]
    mean = float(finite.mean()) if finite.size else math.nan
    if w.size == 0:
        return Consistency(dof, mean, window_s, 0, lo, hi, math.nan, math.nan, math.nan, "-")
    inside = float(np.mean((w >= lo) & (w <= hi)))
    above, below = float(np.mean(w > hi)), float(np.mean(w < lo))
    verdict = ("consistent" if inside >= CONSISTENT_SHARE else
               "optimistic" if above >= below else "pessimistic")
    return Consistency(dof, mean, window_s, int(w.size), lo, hi, inside, above, below, verdict)


def run_consistency(name: str, out, tau_true_nm=None, dt_s: float = SAMPLE_TIME_S,
                    window_s: float = WINDOW_S) -> dict[str, Any] | None:
    """NIS (and, with the truth, NEES) verdicts of a Kalman filter's
    :class:`~estimation.base.EstimateOutput` ``out``; None for an estimator without NIS.

    NEES uses the filter's own estimate (``extra["tau_ankle_raw_nm"]`` when intervals ran)
    and its standard deviation.
    """
    if name not in MEASUREMENT_DIM or "nis" not in out.extra:
        return None
    res: dict[str, Any] = {"nis": check(out.extra["nis"], MEASUREMENT_DIM[name], dt_s,
                                        window_s).as_dict()}
    if tau_true_nm is not None:
        y = np.asarray(tau_true_nm, dtype=float)
        if np.isfinite(y).any():
            raw = out.extra.get("tau_ankle_raw_nm", out.tau_ankle_nm)
            res["nees"] = check(nees(raw, out.tau_ankle_std_nm, y), NEES_DIM, dt_s,
                                window_s).as_dict()
    return res


# --- the NIS-scaled moving interval (an option) -------------------------------------------

#: The scaler's constants (name -> (default, unit, meaning)).
NIS_SCALE_PARAMS: dict[str, tuple[float, str, str]] = {
    "window_s": (0.5, "s", "time constant of the exponential mean of the NIS"),
    "max_scale": (4.0, "", "the factor stays in [1 / max_scale, max_scale]"),
}


@njit(cache=True)
def _ema(x, a, e, out):
    """``m_k = m_{k-1} + a (x_k - m_{k-1})`` (a NaN ``x_k`` keeps ``m``); returns the last."""
    for k in range(x.size):
        if x[k] == x[k]:
            e += a * (x[k] - e)
        out[k] = e
    return e


class NisScaler:
    """Rescale the moving interval by ``sqrt(NIS_ema / m)``: ``process`` frames, ``reset``.

    ``NisScaler(name, dt_s, params)`` for a Kalman filter ``name``; ``process(point, lo, hi,
    held, nis)`` returns ``(lo, hi, scale)``: while moving ``point - s (point - lo)``,
    ``point + s (hi - point)``; while held ``s`` is at least 1. A NaN NIS leaves the mean
    unchanged.
    """

    def __init__(self, name: str, dt_s: float = SAMPLE_TIME_S,
                 params: Mapping[str, Any] | None = None):
        if name not in MEASUREMENT_DIM:
            raise ParameterError(f"NIS scaling needs a Kalman filter "
                                 f"({', '.join(MEASUREMENT_DIM)}), got {name!r}")
        p = {k: v[0] for k, v in NIS_SCALE_PARAMS.items()}
        for key, value in (params or {}).items():
            if key not in p:
                raise ParameterError(f"unknown NIS-scaling parameter {key!r}; known: "
                                     f"{', '.join(p)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"NIS-scaling parameter {key!r} must be > 0, "
                                     f"got {value!r}")
            p[key] = float(value)
        if p["max_scale"] < 1.0:
            raise ParameterError(f"NIS-scaling parameter 'max_scale' must be >= 1, "
                                 f"got {p['max_scale']!r}")
        self.dof = MEASUREMENT_DIM[name]
        self.a = 1.0 - math.exp(-dt_s / p["window_s"])
        self.max_scale = p["max_scale"]
        self.reset()

    def reset(self) -> None:
        self.ema = float(self.dof)       # start at the expected value: scale 1

    def process(self, point, lo, hi, held, nis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        point, lo, hi, nis = (np.asarray(v, dtype=float) for v in (point, lo, hi, nis))
        held = np.asarray(held, dtype=bool)
        ema = np.empty(nis.size)
        self.ema = _ema(nis, self.a, self.ema, ema)
        s = np.clip(np.sqrt(ema / self.dof), 1.0 / self.max_scale, self.max_scale)
        s = np.where(held, np.maximum(s, 1.0), s)
        return point - s * (point - lo), point + s * (hi - point), s
