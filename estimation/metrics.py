"""Error metrics of the thesis, overall and per phase, and the time lag of an estimate.

RMSE against a reference torque (eq. 4.13)::

    RMSE = sqrt( 1/N * sum_i (tau_hat_i - tau_ext_i)^2 )

RMS error of the estimated ankle torque against the robot's torque (eq. 5.1; the
printed formula misplaces a bar, the text makes it a relative error)::

    e = | (RMS(tau_hat) - RMS(tau_robot)) / RMS(tau_robot) | * 100 %

It is relative to the robot's torque, so it means nothing where the robot applies almost
none (an idle phase, the controller off: RMS(tau_robot) of a few hundredths of a N m
gives thousands of percent): below :data:`E_MIN_ROBOT_RMS_NM` it is not given (None).

Time lag (sec. 4.2.1 reports how far an estimate trails the load cell): the shift
that maximises the correlation coefficient of the two signals over their overlap,
refined to a fraction of a sample by a parabola through the peak; positive when the
estimate lags.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import fft as sp_fft

# the dynamometry metrics live in their own module; re-exported here
from estimation.dynamometry import Dynamometry, dynamometry, session_dynamometry  # noqa: F401

#: Eq. 5.1 is given only where the robot's torque has at least this RMS (N m): four times
#: the torque sensor's noise (about 0.05 N m), three times under the smallest phase the
#: thesis reports it for (ankle test 4, active-3: 0.60 N m, docs/reproduction).
E_MIN_ROBOT_RMS_NM = 0.2
#: Modes whose phases get no advice on observability: the controller is off (no K_v to
#: raise, no movement to ask for), so a joint held at rest is what the phase is.
NO_ADVICE_MODES = frozenset({"idle"})


def rmse(estimate: np.ndarray, reference: np.ndarray) -> float:
    """Eq. 4.13, ignoring samples where either signal is NaN."""
    est = np.asarray(estimate, dtype=float)
    ref = np.asarray(reference, dtype=float)
    ok = np.isfinite(est) & np.isfinite(ref)
    if not ok.any():
        return math.nan
    d = est[ok] - ref[ok]
    return float(np.sqrt(np.mean(d * d)))


def rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def rms_error_percent(tau_estimate_nm: np.ndarray, tau_robot_nm: np.ndarray) -> float:
    """Eq. 5.1: relative difference of the RMS values, in percent (NaN where the robot's
    torque RMS is under :data:`E_MIN_ROBOT_RMS_NM`)."""
    r = rms(tau_robot_nm)
    if not r >= E_MIN_ROBOT_RMS_NM:
        return math.nan
    return abs((rms(tau_estimate_nm) - r) / r) * 100.0


@dataclass
class RunningError:
    """Eq. 4.13 and eq. 5.1 accumulated batch by batch (the live feed's per-phase figures).

    Keeps sums of squares only, so :meth:`add` costs one pass over a batch. A sample counts
    for eq. 5.1 when the estimate and the robot torque are finite, and for eq. 4.13 when
    the reference torque is finite too; over the same samples the results equal
    :func:`rmse` and :func:`rms_error_percent` of the whole series.
    """

    sq_err_nm2: float = 0.0     # sum (tau_hat - tau_ext)^2 where tau_ext is known
    n_ref: int = 0
    sq_hat_nm2: float = 0.0     # sum tau_hat^2
    sq_robot_nm2: float = 0.0   # sum tau_robot^2
    count: int = 0

    def add(self, tau_hat_nm: np.ndarray, tau_robot_nm: np.ndarray,
            tau_ext_nm: np.ndarray) -> None:
        ok = np.isfinite(tau_hat_nm) & np.isfinite(tau_robot_nm)
        fin = ok & np.isfinite(tau_ext_nm)
        self.sq_err_nm2 += float(np.sum((tau_hat_nm[fin] - tau_ext_nm[fin]) ** 2))
        self.n_ref += int(fin.sum())
        self.sq_hat_nm2 += float(np.sum(tau_hat_nm[ok] ** 2))
        self.sq_robot_nm2 += float(np.sum(tau_robot_nm[ok] ** 2))
        self.count += int(ok.sum())

    def rmse_nm(self) -> float | None:
        """Eq. 4.13 so far; None before any sample with a reference."""
        return math.sqrt(self.sq_err_nm2 / self.n_ref) if self.n_ref else None

    def e_percent(self) -> float | None:
        """Eq. 5.1 so far; None before any sample or while the robot's torque RMS is under
        :data:`E_MIN_ROBOT_RMS_NM`."""
        if not self.count:
            return None
        rms_hat = math.sqrt(self.sq_hat_nm2 / self.count)
        rms_robot = math.sqrt(self.sq_robot_nm2 / self.count)
        if not rms_robot >= E_MIN_ROBOT_RMS_NM:
            return None
        return abs((rms_hat - rms_robot) / rms_robot) * 100.0


def time_lag_s(estimate: np.ndarray, reference: np.ndarray, dt_s: float,
               max_lag_s: float = 2.0) -> float:
    """Lag of ``estimate`` behind ``reference`` by cross-correlation (positive = late)."""
    est = np.asarray(estimate, dtype=float)
    ref = np.asarray(reference, dtype=float)
    ok = np.isfinite(est) & np.isfinite(ref)
    est = est[ok]
    est -= est.mean()
    ref = ref[ok]
    ref -= ref.mean()
    del ok
    n = est.size
    if n < 3 or not (np.any(est) and np.any(ref)):
        return math.nan
    max_lag = min(int(round(max_lag_s / dt_s)), n - 3)
    lags = np.arange(-max_lag, max_lag + 1)
    xc = _pearson_per_lag(est, ref, lags, _cross_correlation(est, ref, max_lag))
    k = int(np.argmax(xc))
    frac = 0.0
    if 0 < k < xc.size - 1:
        y0, y1, y2 = xc[k - 1], xc[k], xc[k + 1]
        denom = y0 - 2.0 * y1 + y2
        if denom != 0.0:
            frac = 0.5 * (y0 - y2) / denom
    return float((lags[k] + frac) * dt_s)


def _cross_correlation(est: np.ndarray, ref: np.ndarray, max_lag: int) -> np.ndarray:
    """``sum_i est[i + L] * ref[i]`` for ``L = -max_lag .. max_lag``: the products of
    ``scipy.signal.correlate(est, ref, method="fft")`` (the same transforms, so the same
    numbers), with one spectrum at a time and only the lags asked for kept (a third of
    the memory of the full correlation: it ran on every long phase's window)."""
    n = est.size
    size = sp_fft.next_fast_len(2 * n - 1, True)
    spec = sp_fft.rfft(est, size)
    spec *= sp_fft.rfft(ref[::-1], size)
    full = sp_fft.irfft(spec, size)       # full[j] is the lag j - (n - 1)
    del spec
    return full[n - 1 - max_lag:n + max_lag].copy()


def _cumsum0(v: np.ndarray) -> np.ndarray:
    out = np.empty(v.size + 1)
    out[0] = 0.0
    np.cumsum(v, out=out[1:])
    return out


def _pearson_per_lag(est: np.ndarray, ref: np.ndarray, lags: np.ndarray,
                     sxy: np.ndarray) -> np.ndarray:
    """Correlation coefficient of ``est[i + L]`` with ``ref[i]`` over each lag's overlap."""
    n = est.size
    pos = np.maximum(lags, 0)
    neg = np.maximum(-lags, 0)
    m = n - np.abs(lags)
    # est covers [pos, pos + m), ref covers [neg, neg + m)
    c = _cumsum0(est)
    sx = c[pos + m] - c[pos]
    c = _cumsum0(est * est)
    sxx = c[pos + m] - c[pos]
    c = _cumsum0(ref)
    sy = c[neg + m] - c[neg]
    c = _cumsum0(ref * ref)
    syy = c[neg + m] - c[neg]
    del c
    cov = sxy - sx * sy / m
    var = np.maximum(sxx - sx * sx / m, 1e-300) * np.maximum(syy - sy * sy / m, 1e-300)
    return cov / np.sqrt(var)


@dataclass(frozen=True)
class PhaseMetrics:
    """Metrics of one phase (or of the whole run when ``phase`` is ``"all"``)."""

    phase: str
    t_start_s: float
    t_end_s: float
    n_samples: int
    rmse_nm: float | None
    e_percent: float
    lag_s: float | None
    peak_active_nm: float
    mean_active_nm: float
    peak_passive_nm: float
    mean_passive_nm: float
    rom_rad: float

    def to_dict(self) -> dict[str, float | int | str | None]:
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v
        return {k: clean(v) for k, v in self.__dict__.items()}


def phase_groups(phase: Sequence[str] | np.ndarray | None, n: int) -> list[tuple[str, np.ndarray]]:
    """Index arrays of each phase label, in order of first appearance."""
    if phase is None:
        return []
    labels = np.asarray(phase).astype(str)
    order: list[str] = []
    seen: set[str] = set()
    for label in labels[np.r_[True, labels[1:] != labels[:-1]]]:
        if label not in seen and label != "":
            seen.add(label)
            order.append(label)
    return [(label, np.flatnonzero(labels == label)) for label in order]


def _metrics(label: str, idx: np.ndarray, t_s, theta_rad, tau_robot_nm, tau_ankle_nm,
             tau_passive_nm, tau_active_nm, tau_ext_nm, dt_s) -> PhaseMetrics:
    has_ref = tau_ext_nm is not None and np.isfinite(tau_ext_nm[idx]).any()
    active = tau_active_nm[idx]
    passive = tau_passive_nm[idx]
    th = theta_rad[idx]
    return PhaseMetrics(
        phase=label,
        t_start_s=float(t_s[idx[0]]),
        t_end_s=float(t_s[idx[-1]]),
        n_samples=int(idx.size),
        rmse_nm=rmse(tau_ankle_nm[idx], tau_ext_nm[idx]) if has_ref else None,
        e_percent=rms_error_percent(tau_ankle_nm[idx], tau_robot_nm[idx]),
        lag_s=time_lag_s(tau_ankle_nm[idx], tau_ext_nm[idx], dt_s) if has_ref else None,
        peak_active_nm=float(np.nanmax(np.abs(active))),
        mean_active_nm=float(np.nanmean(active)),
        peak_passive_nm=float(np.nanmax(np.abs(passive))),
        mean_passive_nm=float(np.nanmean(passive)),
        rom_rad=float(np.nanmax(th) - np.nanmin(th)),
    )


def summarize(t_s, theta_rad, tau_robot_nm, tau_ankle_nm, tau_passive_nm, tau_active_nm,
              tau_ext_nm=None, phase=None) -> dict[str, object]:
    """Overall and per-phase metrics: RMSE (eq. 4.13) where a reference exists, e (eq. 5.1)."""
    t_s = np.asarray(t_s, dtype=float)
    n = t_s.size
    dt_s = float(np.median(np.diff(t_s))) if n > 1 else 1.0
    arrays = [np.asarray(a, dtype=float) for a in
              (theta_rad, tau_robot_nm, tau_ankle_nm, tau_passive_nm, tau_active_nm)]
    ext = None if tau_ext_nm is None else np.asarray(tau_ext_nm, dtype=float)
    overall = _metrics("all", np.arange(n), t_s, *arrays, ext, dt_s)
    phases = [_metrics(label, idx, t_s, *arrays, ext, dt_s)
              for label, idx in phase_groups(phase, n)]
    return {
        "n_samples": n,
        "duration_s": float(t_s[-1] - t_s[0]) if n else 0.0,
        "reference": "tau_ext_nm" if overall.rmse_nm is not None else None,
        "overall": overall.to_dict(),
        "phases": [p.to_dict() for p in phases],
    }
