"""Adaptive conformal inference (Gibbs & Candès 2021): the 95 % interval recalibrated online
against a load cell.

Where a load-cell torque ``y`` is known (the recording's ``tau_ext_nm``, or its
``load_cell_v`` through eq. 4.1-4.2, :mod:`estimation.loadcell`; the simulator writes
both), the interval ``[lo, hi]`` of :mod:`estimation.intervals` around the point ``p`` is
rescaled so that it covers ``y`` a share ``1 - alpha`` of the time, whatever its own
calibration. Each sample's nonconformity score is the truth's distance from the point in
units of the interval's half-width on its side::

    s_t = (y_t - p_t) / (hi_t - p_t)    if y_t >= p_t,    (p_t - y_t) / (p_t - lo_t)  else

The interval at ``t`` is ``[p - q_t (p - lo), p + q_t (hi - p)]`` (so ``lo <= p <= hi``
always), ``q_t`` the ``ceil((1 - alpha_t)(n + 1))``-th smallest of the last ``n`` scores
(``window_s`` of them; ``q_t = 1``, the interval itself, before any). ``alpha_t``
follows the coverage it gets (Gibbs & Candès, eq. 2)::

    err_t       = 1 if s_t > q_t else 0            (the truth fell outside)
    alpha_t+1   = alpha_t + gamma (alpha - err_t)

``alpha_t <= 0`` asks for the whole line (``q_t = inf``, ``err_t = 0``), ``alpha_t >= 1``
for the empty set (``err_t = 1``). Then, for any sequence whatever (their Prop. 4.1), over
``T`` samples with a truth::

    | mean(err) - alpha |  <=  (max(alpha_1, 1 - alpha_1) + gamma) / (gamma T)

The whole line cannot be drawn: where ``q_t = inf`` the interval shown is the wider of
the base interval and the largest score in the window (the interval that would have held
every recent truth), and every
factor shown is capped at ``max_scale``. The bound counts such a sample as covered; the
coverage the report measures is that of the interval shown. Samples without a truth use
the current ``q_t`` and change nothing.

**Held by friction.** While the joint is held, the interval must still contain the band
static friction allows (:mod:`estimation.intervals`), so a second, separate calibrator
runs on the held samples and may only widen them: ``q_shown = max(q_t, 1)``; its
``alpha_t`` follows its own conformal set, unclamped, so the bound above holds for each
calibrator on its own samples. The moving samples' calibrator may narrow or widen.

:class:`ConformalRecalibrator` keeps the state (the two ``alpha_t``, the score windows,
sorted) between frames, so a stream cut into frames equals one batch; the loop is
compiled (:func:`conformal_run`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from estimation.errors import ParameterError
from estimation.loadcell import load_cell_torque_nm
from estimation.model import SAMPLE_TIME_S

#: The recalibrator's constants (name -> (default, unit, meaning)).
CONFORMAL_PARAMS: dict[str, tuple[float, str, str]] = {
    "alpha": (0.05, "", "target miscoverage (0.05: a 95 % interval)"),
    "gamma": (0.001, "", "step of alpha_t per sample with a truth (Gibbs & Candès's gamma)"),
    "window_s": (2.0, "s", "how far back the scores whose quantile scales the interval go"),
    "max_scale": (10.0, "", "largest factor shown on the base half-widths"),
}

# constant layout
P_ALPHA, P_GAMMA, P_MAX = range(3)
# state layout per calibrator (row 0 moving, row 1 held): alpha_t, scores held, ring head
S_ALPHA, S_N, S_HEAD = range(3)


def resolve_conformal_params(params: Mapping[str, Any] | None) -> dict[str, float]:
    """Defaults of :data:`CONFORMAL_PARAMS` overlaid with checked ``params``."""
    out = {k: v[0] for k, v in CONFORMAL_PARAMS.items()}
    for key, value in (params or {}).items():
        if key not in CONFORMAL_PARAMS:
            raise ParameterError(f"unknown conformal parameter {key!r}; known: "
                                 f"{', '.join(CONFORMAL_PARAMS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                or not (math.isfinite(float(value)) and float(value) > 0.0):
            raise ParameterError(f"conformal parameter {key!r} must be a finite number > 0, "
                                 f"got {value!r}")
        out[key] = float(value)
    if not out["alpha"] < 1.0:
        raise ParameterError(f"conformal parameter 'alpha' must be in (0, 1), "
                             f"got {out['alpha']!r}")
    if out["max_scale"] < 1.0:
        raise ParameterError(f"conformal parameter 'max_scale' must be >= 1, "
                             f"got {out['max_scale']!r}")
    return out


def aci_bound(alpha_1: float, gamma: float, samples: int) -> float:
    """Gibbs & Candès's bound on ``|mean(err) - alpha|`` after ``samples`` updates."""
    return (max(alpha_1, 1.0 - alpha_1) + gamma) / (gamma * samples) if samples else math.inf


@njit(cache=True)
def _insert(srt, n, v):
    pos = np.searchsorted(srt[:n], v)
    for i in range(n, pos, -1):
        srt[i] = srt[i - 1]
    srt[pos] = v


@njit(cache=True)
def _remove(srt, n, v):
    pos = np.searchsorted(srt[:n], v)
    for i in range(pos, n - 1):
        srt[i] = srt[i + 1]


@njit(cache=True)
def _quantile(srt, n, a):
    """``q`` for level ``1 - a``: -1 (the empty set), inf (the whole line) or a score."""
    if a >= 1.0:
        return -1.0
    if a <= 0.0:
        return math.inf
    if n == 0:
        return 1.0
    idx = math.ceil((1.0 - a) * (n + 1))
    if idx > n:
        return math.inf
    return srt[max(idx, 1) - 1]


@njit(cache=True)
def conformal_run(point, lo, hi, held, y, c, s, ring, srt, out_lo, out_hi, out_alpha,
                  out_err, out_scale):
    """The recalibration over a frame (compiled); state ``s`` (2 x 3), ``ring`` and ``srt``
    (2 x window) updated in place."""
    w = ring.shape[1]
    for k in range(point.size):
        j = 1 if held[k] != 0.0 else 0
        a = s[j, S_ALPHA]
        n = int(s[j, S_N])
        q = _quantile(srt[j], n, a)
        if q == math.inf:          # the whole line: the base and the widest recent score
            q_show = max(srt[j, n - 1], 1.0) if n > 0 else c[P_MAX]
        else:
            q_show = max(q, 0.0)
        shown = min(q_show, c[P_MAX])
        if j == 1:
            shown = max(shown, 1.0)          # held: only widen (the friction band stays)
        p = point[k]
        if shown == 1.0:                      # the base interval, exactly
            out_lo[k] = lo[k]
            out_hi[k] = hi[k]
        else:
            out_lo[k] = p - shown * (p - lo[k])
            out_hi[k] = p + shown * (hi[k] - p)
        out_alpha[k] = a
        out_scale[k] = shown
        yk = y[k]
        if yk != yk:                          # no truth: nothing learnt
            out_err[k] = math.nan
            continue
        side = hi[k] - p if yk >= p else p - lo[k]
        d = abs(yk - p)
        score = d / side if side > 0.0 else (0.0 if d == 0.0 else math.inf)
        err = 1.0 if (q < 0.0 or score > q) else 0.0
        out_err[k] = err
        s[j, S_ALPHA] = a + c[P_GAMMA] * (c[P_ALPHA] - err)   # alpha_t+1
        head = int(s[j, S_HEAD])
        if n == w:                            # the oldest score leaves the window
            _remove(srt[j], n, ring[j, head])
            n -= 1
        ring[j, head] = score
        _insert(srt[j], n, score)
        s[j, S_N] = n + 1
        s[j, S_HEAD] = (head + 1) % w


@dataclass
class ConformalOutput:
    """Per sample: the recalibrated interval, the ``alpha_t`` it used, ``err_t`` (NaN
    without a truth) and the factor shown on the base half-widths."""

    tau_ankle_lo_nm: np.ndarray
    tau_ankle_hi_nm: np.ndarray
    alpha: np.ndarray
    err: np.ndarray
    scale: np.ndarray


class ConformalRecalibrator:
    """Adaptive conformal recalibration of one estimator's intervals: ``process``, ``reset``.

    ``ConformalRecalibrator(dt_s, params)``; ``process(point, lo, hi, held, y)`` per frame
    (``y`` the load cell's torque, NaN where there is none) returns a
    :class:`ConformalOutput`; ``params`` overrides :data:`CONFORMAL_PARAMS`.
    """

    def __init__(self, dt_s: float = SAMPLE_TIME_S, params: Mapping[str, Any] | None = None):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0.0 < dt_s <= 1.0):
            raise ParameterError(f"dt_s must be in (0, 1] s, got {dt_s!r}")
        self.params = resolve_conformal_params(params)
        self.c = np.array([self.params["alpha"], self.params["gamma"],
                           self.params["max_scale"]])
        self.window = max(1, int(round(self.params["window_s"] / dt_s)))
        self.reset()

    def reset(self) -> None:
        """Forget the scores; ``alpha_t`` starts at ``alpha``."""
        self.s = np.zeros((2, 3))
        self.s[:, S_ALPHA] = self.params["alpha"]
        self.ring = np.zeros((2, self.window))
        self.srt = np.zeros((2, self.window))

    @property
    def alpha_t(self) -> tuple[float, float]:
        """The current ``alpha_t`` of the moving and the held calibrator."""
        return float(self.s[0, S_ALPHA]), float(self.s[1, S_ALPHA])

    def process(self, point, lo, hi, held, y) -> ConformalOutput:
        """One frame; unequal lengths, a non-finite point or bound, or ``lo <= point <= hi``
        broken are refused (:class:`~estimation.errors.ParameterError`), state unchanged."""
        arrays = [np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
                  for a in (point, lo, hi, held, y)]
        n = arrays[0].size
        if any(a.size != n for a in arrays):
            raise ParameterError(f"inputs must have one length, got {[a.size for a in arrays]}")
        p, lo_, hi_ = arrays[:3]
        if not np.isfinite(p + lo_ + hi_).all():
            raise ParameterError("non-finite point or bound; frame refused")
        if not ((lo_ <= p) & (p <= hi_)).all():
            raise ParameterError("the point must lie inside its interval; frame refused")
        outs = [np.empty(n) for _ in range(5)]
        conformal_run(*arrays, self.c, self.s, self.ring, self.srt, *outs)
        return ConformalOutput(*outs)


def load_cell_truth(tau_ext_nm=None, load_cell_v=None) -> np.ndarray | None:
    """The torque a load cell reads: ``load_cell_v`` by eq. 4.1-4.2 where a recording has
    it, else ``tau_ext_nm``; None without either (or with no finite value)."""
    if load_cell_v is not None:
        y = np.asarray(load_cell_torque_nm(np.asarray(load_cell_v, dtype=float)), dtype=float)
    elif tau_ext_nm is not None:
        y = np.asarray(tau_ext_nm, dtype=float)
    else:
        return None
    return y if np.isfinite(y).any() else None


def recalibrate(out, tau_true_nm, dt_s: float = SAMPLE_TIME_S,
                params: Mapping[str, Any] | None = None) -> ConformalOutput:
    """:class:`ConformalRecalibrator` over an :class:`~estimation.base.EstimateOutput` with
    intervals and the load cell's torque ``tau_true_nm`` (whole arrays)."""
    if out.tau_ankle_lo_nm is None:
        raise ParameterError("conformal recalibration needs the estimator's intervals")
    return ConformalRecalibrator(dt_s, params).process(
        out.tau_ankle_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm, out.held, tau_true_nm)
