"""Rows and regressors of the friction-aware impedance fit, and its least squares.

The method is :mod:`estimation.identify.friction_aware`'s (its docstring has the model):
the equation of motion with the profile's friction subtracted where the joint moves,
fitted on ``[G theta_dd, G theta_d, G theta, 1, -G sgn, d/dt G tau]`` (:func:`design`),
``G`` the zero-phase low-pass at ``FIT_FILTER_HZ``; rows are moving samples whose window
(``GUARD_S`` either side) holds no stick and no change of sign. :func:`held_torque` is the
actuator's zero-order hold, :func:`angle_noise_rad` the angle noise from second
differences, :func:`regressor_noise_cov` that noise in the regressors, which :func:`ols`
takes out (``(X'X - n S)^-1 X'y``); :func:`jackknife_se` gives the delete-one-block
standard errors. :mod:`estimation.identify.online` runs :func:`design` window by window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from estimation.identify import _zero_phase
from estimation.identify.excitation import motion_velocity
from estimation.model import (
    DORSIFLEXION_LIMIT_RAD,
    PLANTARFLEXION_LIMIT_RAD,
    gravity_torque_nm,
)
from estimation.profile import FrictionParams, GravityParams

FIT_FILTER_HZ = 80.0
MOTION_FILTER_HZ = 150.0
#: Rows closer than this to a stick or a change of sign are left out, s.
GUARD_S = 0.004
#: Edge of the run dropped for the zero-phase filters' start-up, s.
EDGE_S = 0.2
#: Speed below which a sample does not count as moving, whatever the profile's stick
#: velocity (a ramp's ``delta`` is 5 noise sigmas at rest, 0.01 rad/s on our encoder,
#: below the wide motion filter's noise): the thesis's 0.05 rad/s (fig. 7c).
MIN_MOTION_VELOCITY_RAD_S = 0.05
#: ... and this many standard deviations of the motion filter's velocity noise.
NOISE_SIGMAS = 1.5

__all__ = ["EDGE_S", "FIT_FILTER_HZ", "GUARD_S", "MIN_MOTION_VELOCITY_RAD_S",
           "MOTION_FILTER_HZ", "NOISE_SIGMAS", "Design", "angle_noise_rad", "design",
           "held_torque", "jackknife_se", "motion_threshold", "ols", "regressor_noise_cov"]


@dataclass(frozen=True)
class Design:
    X: np.ndarray          # [G theta_dd, G theta_d, G theta, 1, -G sgn, d/dt G tau]
    y: np.ndarray          # G (tau - tau_G - tau_c sgn) - tau_v G theta_d
    rows: np.ndarray       # bool
    moving: np.ndarray     # bool, per sample
    sign: np.ndarray
    fs: float


def design(theta, tau, fs, friction: FrictionParams, gravity: GravityParams | None,
            coulomb_nm: float, edge_samples: int | None = None,
            noise_rad: float | None = None, fit_filter_hz: float = FIT_FILTER_HZ) -> Design:
    """Rows and regressors of the module docstring (also used, window by window, online).

    ``noise_rad``: the angle noise for the motion threshold (default: measured on ``theta``).
    """
    if noise_rad is None:
        noise_rad = angle_noise_rad(theta)
    v_m = motion_velocity(theta, fs, MOTION_FILTER_HZ)
    moving = np.abs(v_m) > motion_threshold(friction, noise_rad, fs)
    sign = np.where(moving, np.sign(v_m), 0.0)
    # rows: moving, one sign throughout the filter's window, away from the hard stops
    change = np.zeros(theta.size, dtype=bool)
    change[1:] = sign[1:] != sign[:-1]
    change |= ~moving
    change |= (theta > DORSIFLEXION_LIMIT_RAD) | (theta < -PLANTARFLEXION_LIMIT_RAD)
    h = max(int(round(GUARD_S * fs)), 1)
    bad = ndimage.binary_dilation(change, structure=np.ones(2 * h + 1, dtype=bool))
    rows = ~bad
    edge = int(round(EDGE_S * fs)) if edge_samples is None else int(edge_samples)
    rows[:edge] = False
    rows[theta.size - edge:] = False
    torque = held_torque(tau) - (gravity_torque_nm(theta, gravity) if gravity is not None
                                 else 0.0)
    # one zero-phase pass over the three channels: G theta, G torque, G sgn
    th_f, g_tau, g_sign = _zero_phase.lowpass(np.vstack([theta, torque, sign]),
                                              fit_filter_hz, fs)
    v_f = np.gradient(th_f) * fs                        # G theta_d
    a_f = np.gradient(v_f) * fs                         # G theta_dd
    y = g_tau - coulomb_nm * g_sign - friction.viscous_nm_s_per_rad * v_f
    # a torque/angle timing offset dT: tau(t - dT) ~ tau - dT tau', so the column
    # d/dt G tau (coefficient dT) takes it; it is identifiable where I s^2 dominates
    d_tau = np.gradient(g_tau) * fs
    X = np.column_stack([a_f, v_f, th_f, np.ones_like(th_f), -g_sign, d_tau])
    return Design(X, y, rows, moving, sign, fs)


def held_torque(tau_robot_nm: np.ndarray) -> np.ndarray:
    """The torque acting about each sample instant: ``(tau_{k-1} + tau_k) / 2``.

    The actuator holds each sample's torque until the next (a zero-order hold), so the
    sampled torque leads the angle by half a sample; uncorrected, that moves I by
    ``(B + B_v) dt / 2`` (+1.3 % on the case study) and B by ``K dt / 2``.
    """
    tau = np.asarray(tau_robot_nm, dtype=float)
    return np.r_[tau[:1], 0.5 * (tau[1:] + tau[:-1])]


def angle_noise_rad(theta_rad: np.ndarray) -> float:
    """White angle noise from the second differences (robust: median absolute deviation).

    ``theta_{k+1} - 2 theta_k + theta_{k-1}`` of white noise has variance ``6 sigma^2``;
    the motion's own share is ``theta_dd dt^2``, a few 1e-5 rad at 2 kHz.
    """
    d2 = np.diff(np.asarray(theta_rad, dtype=float), 2)
    if d2.size < 8:
        return 0.0
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return 1.4826 * mad / math.sqrt(6.0)


def motion_threshold(friction: FrictionParams, noise_rad: float = 0.0,
                     fs_hz: float = 2000.0) -> float:
    """Speed above which a sample moves: the stick velocity, at least 0.05 rad/s, and at
    least ``NOISE_SIGMAS`` times the motion filter's velocity noise for an angle noise
    ``noise_rad`` (``sigma_v = sigma 2 pi sqrt(2 f_m^3 / (3 fs))``)."""
    fm = min(MOTION_FILTER_HZ, 0.45 * fs_hz)
    sigma_v = noise_rad * 2.0 * math.pi * math.sqrt(2.0 * fm**3 / (3.0 * fs_hz))
    return max(friction.stick_velocity_rad_s, MIN_MOTION_VELOCITY_RAD_S,
               NOISE_SIGMAS * sigma_v)


def regressor_noise_cov(noise_rad: float, fs_hz: float,
                        fit_filter_hz: float = FIT_FILTER_HZ) -> np.ndarray:
    """Covariance per row of the angle noise in the design's columns (``X`` of
    :class:`Design`; only the angle's three columns carry it).

    White noise of variance ``sigma^2`` through the kernel ``k`` and its central
    differences: ``E[(G n)^2] = sigma^2 sum k^2``, ``E[(D G n)^2] = sigma^2 sum (D k)^2``,
    ``E[(D^2 G n)^2] = sigma^2 sum (D^2 k)^2``, ``E[G n D^2 G n] = sigma^2 sum k D^2 k``
    (the odd cross terms vanish: ``k`` is symmetric).
    """
    k = _zero_phase.kernel(float(fit_filter_hz), float(fs_hz))
    kv = np.gradient(k) * fs_hz
    ka = np.gradient(kv) * fs_hz
    c = np.zeros((6, 6))
    s2 = noise_rad**2
    c[0, 0] = s2 * float(ka @ ka)
    c[1, 1] = s2 * float(kv @ kv)
    c[2, 2] = s2 * float(k @ k)
    c[0, 2] = c[2, 0] = s2 * float(k @ ka)
    return c


def ols(X, y, noise_cov=None):
    """Least squares, corrected for noise in the regressors: ``(X'X - n S)^-1 X'y``."""
    xtx = X.T @ X
    if noise_cov is not None:
        xtx = xtx - y.size * noise_cov
    try:
        coef = np.linalg.solve(xtx, X.T @ y)
        inv = np.linalg.inv(xtx)
    except np.linalg.LinAlgError:
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        inv = np.full((X.shape[1], X.shape[1]), np.nan)
    r = y - X @ coef
    dof = max(y.size - X.shape[1], 1)
    s2 = float(r @ r) / dof
    ss = float(((y - y.mean()) ** 2).sum())
    return coef, s2 * inv, (1.0 - float(r @ r) / ss if ss > 0 else math.nan)


def jackknife_se(X, y, n_blocks, noise_cov=None):
    """Delete-one-block jackknife standard errors, from per-block ``X'X`` and ``X'y``."""
    n = y.size
    if n <= X.shape[1] * 4 * n_blocks:
        return None
    edges = np.linspace(0, n, n_blocks + 1).astype(int)
    xtx = np.array([X[a:b].T @ X[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)])
    xty = np.array([X[a:b].T @ y[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)])
    counts = np.diff(edges)
    ests = []
    for j in range(n_blocks):
        A = xtx.sum(axis=0) - xtx[j]
        if noise_cov is not None:
            A = A - (n - counts[j]) * noise_cov
        try:
            ests.append(np.linalg.solve(A, xty.sum(axis=0) - xty[j]))
        except np.linalg.LinAlgError:
            return None
    e = np.asarray(ests)
    return np.sqrt((n_blocks - 1) / n_blocks * ((e - e.mean(axis=0)) ** 2).sum(axis=0))
