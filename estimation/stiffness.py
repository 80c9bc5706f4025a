"""Passive stiffness and the torque-angle curve of a phase (part of :mod:`estimation.dynamometry`).

Sign convention (docs/design.md): theta > 0 is dorsiflexion and every torque is
positive in the same sense.

Passive stiffness, from samples where the subject is relaxed (passive phases): the
ordinary least-squares fit of the estimated ankle torque (not the passive part, which
is the profile's ``-K theta`` and would return the profile's K) on the angle, and on
the velocity when it is known, so the viscous torque does not bias the slope::

    tau_ankle_i = a - K * theta_i - B * theta_dot_i + r_i          K: N m/rad

The residuals of neighbouring samples are strongly correlated (the estimator's lag, an
unmodelled torque), so the ordinary ``sigma^2 (X'X)^-1`` would be far too small. Its
standard error is Newey and West's (1987), robust to that correlation::

    Var(beta) = n/(n - p) (X'X)^-1 S (X'X)^-1,
    S = G_0 + sum_{l=1..L} (1 - l/(L + 1)) (G_l + G_l'),   G_l = sum_i u_i u_{i-l}',  u_i = x_i r_i

with ``L`` the lags in :data:`HAC_WINDOW_S` (2 s), and never below the OLS one.

Torque-angle curve: the phase's angle range cut into ``n_bins`` equal bins; per bin
its centre, the number of samples and the mean ankle, active and passive torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimation.model import SAMPLE_TIME_S
from estimation.repetitions import MIN_CYCLE_RAD

#: Lags of the stiffness's Newey-West standard error: residuals correlated over up to 2 s.
HAC_WINDOW_S = 2.0
#: Bins of the torque-angle curve.
N_ANGLE_BINS = 20

__all__ = ["HAC_WINDOW_S", "N_ANGLE_BINS", "StiffnessFit", "passive_stiffness",
           "torque_angle_curve"]


@dataclass(frozen=True)
class StiffnessFit:
    """``tau = a - K theta (- B theta_dot)``: K with its standard error (see module doc)."""

    stiffness_nm_per_rad: float
    stiffness_se_nm_per_rad: float
    damping_nm_s_per_rad: float | None
    intercept_nm: float
    n_samples: int
    n_effective: float


def passive_stiffness(theta_rad: np.ndarray, tau_ankle_nm: np.ndarray,
                      theta_dot_rad_s: np.ndarray | None = None,
                      t_s: np.ndarray | None = None) -> StiffnessFit | None:
    """Regression of the ankle torque on the angle (and velocity); None if it cannot fit.

    Samples where any used signal is NaN are left out. At least 10 samples and an angle
    that moves (peak to peak at least :data:`MIN_CYCLE_RAD`) are needed. The standard
    error is Newey-West's over :data:`HAC_WINDOW_S` of lags (``t_s`` gives the sampling
    interval; without it, samples are taken 0.5 ms apart)."""
    th = np.asarray(theta_rad, dtype=float)
    tau = np.asarray(tau_ankle_nm, dtype=float)
    cols = [np.ones_like(th), -th]
    ok = np.isfinite(th) & np.isfinite(tau)
    if theta_dot_rad_s is not None:
        thd = np.asarray(theta_dot_rad_s, dtype=float)
        if np.isfinite(thd).mean() > 0.9:
            cols.append(-thd)
            ok &= np.isfinite(thd)
    X = np.column_stack(cols)[ok]
    y = tau[ok]
    n, p = X.shape
    if n < max(10, p + 3) or np.ptp(X[:, 1]) < MIN_CYCLE_RAD:
        return None
    dt = SAMPLE_TIME_S
    if t_s is not None:
        tt = np.asarray(t_s, dtype=float)[ok]
        if tt.size > 1:
            dt = float(np.median(np.diff(tt))) or dt
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ beta
    XtX_inv = np.linalg.inv(X.T @ X)
    u = X * r[:, None]
    S = u.T @ u                                                # Gamma_0
    lags = int(min(max(1, round(HAC_WINDOW_S / dt)), n // 4))
    for lag in range(1, lags + 1):                             # Bartlett weights
        G = u[lag:].T @ u[:-lag]
        S += (1.0 - lag / (lags + 1.0)) * (G + G.T)
    cov = XtX_inv @ S @ XtX_inv * n / (n - p)                  # (X'X)^-1 S (X'X)^-1
    var_hac = max(float(cov[1, 1]), 0.0)
    var_ols = float(r @ r) / (n - p) * float(XtX_inv[1, 1])
    se = math.sqrt(max(var_hac, var_ols))
    return StiffnessFit(
        stiffness_nm_per_rad=float(beta[1]),
        stiffness_se_nm_per_rad=se,
        damping_nm_s_per_rad=float(beta[2]) if p == 3 else None,
        intercept_nm=float(beta[0]),
        n_samples=int(n),
        n_effective=float(n * var_ols / (se * se)) if se > 0 else float(n),
    )


def torque_angle_curve(theta_rad: np.ndarray, tau_ankle_nm: np.ndarray | None,
                       tau_active_nm: np.ndarray, tau_passive_nm: np.ndarray | None = None,
                       n_bins: int = N_ANGLE_BINS) -> dict[str, list[float | int | None]]:
    """Mean torques in ``n_bins`` equal bins of the angle (see the module docstring)."""
    th = np.asarray(theta_rad, dtype=float)
    empty: dict[str, list[float | int | None]] = {
        "theta_rad": [], "n": [], "tau_ankle_nm": [], "tau_active_nm": [], "tau_passive_nm": []}
    if th.size == 0 or not np.ptp(th) > 0.0:
        return empty
    edges = np.linspace(th.min(), th.max(), n_bins + 1)
    which = np.clip(np.searchsorted(edges, th, side="right") - 1, 0, n_bins - 1)
    count = np.bincount(which, minlength=n_bins)
    out = dict(empty)
    out["theta_rad"] = [float(v) for v in 0.5 * (edges[1:] + edges[:-1])]
    out["n"] = [int(v) for v in count]

    def means(v: np.ndarray | None) -> list[float | None]:
        if v is None:
            return [None] * n_bins
        v = np.asarray(v, dtype=float)
        good = np.isfinite(v)
        s = np.bincount(which[good], weights=v[good], minlength=n_bins)
        k = np.bincount(which[good], minlength=n_bins)
        return [float(a / b) if b else None for a, b in zip(s, k, strict=True)]

    out["tau_ankle_nm"] = means(tau_ankle_nm)
    out["tau_active_nm"] = means(tau_active_nm)
    out["tau_passive_nm"] = means(tau_passive_nm)
    return out


# -- the metrics of one span ------------------------------------------------------------
