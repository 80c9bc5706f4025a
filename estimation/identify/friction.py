"""Anklebot friction from an open-loop torque ramp (sec. 3.3.1, eq. 3.8-3.11, fig. 7).

The robot is driven open loop with ``tau_robot = m t`` (eq. 3.8). While it sticks the
velocity is zero; at the static friction ``tau_s`` it breaks away (eq. 3.11), and then::

    I theta_dd + tau_v theta_d + tau_c = m t                                   (3.6 + 3.7)

whose solution, once the transient ``exp(-t tau_v / I)`` has died out, is the line::

    theta_d(t) = a t - b,    a = m / tau_v,    b = tau_c / tau_v + I m / tau_v^2

The thesis fits that line and reads ``tau_v = m / a`` (eq. 3.9) and ``tau_c = b m / a``
(eq. 3.10). Eq. 3.10 ignores the inertia's lag ``I m / tau_v^2``, which biases the
Coulomb term by ``I m / tau_v = I a`` (0.46 N m on the thesis's ramp). Here::

    tau_c = tau_ramp(t0) - I a,   t0 = b / a  (where the velocity line crosses zero)

which is eq. 3.10 minus the lag term (``tau_ramp(t0) = b m / a`` when the ramp starts at
zero torque). The inertia comes from the caller (a profile, ``--inertia``) or, when not
given, from a least-squares fit of the full ODE in integral form, which needs no
differentiation of the measured velocity::

    I (v(t) - v0) + tau_v (theta(t) - theta0) + tau_c (t - t0) = integral tau dt

That fit (``method="ode"``) is also offered on its own; it is the one to use when the
applied torque is not a pure ramp (gravity subtracted).

The stick velocity ``delta`` (eq. 3.7) is read graphically in the thesis (fig. 7c:
about 0.05 rad/s). Without a Stribeck term it is not identifiable from the data; what
an estimator's friction switch needs is a band that a joint at rest stays inside, so
we return ``STICK_BAND_SIGMAS`` times the velocity noise measured before breakaway
(at least ``MIN_STICK_VELOCITY_RAD_S``), unless the caller fixes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.errors import IdentificationError

#: The thesis's ramp (eq. 3.9-3.11), for :func:`thesis_arithmetic`.
THESIS_RAMP_SLOPE_NM_PER_S = 10.0
THESIS_FITTED_SLOPE_RAD_PER_S2 = 16.36
THESIS_FITTED_INTERCEPT_RAD_PER_S = 6.158

STICK_BAND_SIGMAS = 5.0
MIN_STICK_VELOCITY_RAD_S = 1e-3
#: Motion is declared when the velocity leaves this many noise sigmas for good.
BREAKAWAY_SIGMAS = 6.0
#: The asymptote is fitted this many mechanical time constants (I / tau_v) after breakaway.
TRANSIENT_TIME_CONSTANTS = 6.0
MIN_DURATION_S = 0.2
MIN_FIT_SAMPLES = 40
MIN_RAMP_R2 = 0.98


@dataclass(frozen=True)
class FrictionFit:
    """Identified friction (eq. 3.7 fields) with standard errors and the fit's details."""

    static_nm: float
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    stick_velocity_rad_s: float
    static_se_nm: float
    coulomb_se_nm: float
    viscous_se_nm_s_per_rad: float
    method: str
    inertia_kg_m2: float
    inertia_source: str
    inertia_se_kg_m2: float
    ramp_slope_nm_per_s: float
    breakaway_time_s: float
    line_slope_rad_per_s2: float
    line_intercept_rad_per_s: float
    line_fit_start_s: float
    line_r2: float
    ode_r2: float
    coulomb_naive_nm: float
    ode: dict[str, float] = field(default_factory=dict)
    velocity_noise_rad_s: float = math.nan

    def friction_dict(self) -> dict[str, float]:
        """The profile's ``friction`` object."""
        return {"static_nm": self.static_nm, "coulomb_nm": self.coulomb_nm,
                "viscous_nm_s_per_rad": self.viscous_nm_s_per_rad,
                "stick_velocity_rad_s": self.stick_velocity_rad_s}

    def uncertainties(self) -> dict[str, float]:
        """Standard errors under the profile's field names."""
        return {"friction.static_nm": self.static_se_nm,
                "friction.coulomb_nm": self.coulomb_se_nm,
                "friction.viscous_nm_s_per_rad": self.viscous_se_nm_s_per_rad}

    def summary(self) -> dict[str, Any]:
        """Everything worth keeping in a profile's provenance (JSON-ready)."""
        out = {k: _clean(v) for k, v in self.__dict__.items() if k != "ode"}
        out["ode"] = {k: _clean(v) for k, v in self.ode.items()}
        out["thesis_eq_3_10_naive_coulomb_nm"] = _clean(self.coulomb_naive_nm)
        return out


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def thesis_arithmetic(slope_rad_per_s2: float = THESIS_FITTED_SLOPE_RAD_PER_S2,
                      intercept_rad_per_s: float = THESIS_FITTED_INTERCEPT_RAD_PER_S,
                      ramp_nm_per_s: float = THESIS_RAMP_SLOPE_NM_PER_S,
                      inertia_kg_m2: float | None = None) -> dict[str, float]:
    """Eq. 3.9-3.10 as printed, and the Coulomb term corrected for an inertia.

    ``tau_v = m / a``, ``tau_c = b m / a`` (thesis) and ``tau_c - I a`` (corrected).
    With the thesis's a = 16.36, b = 6.158, m = 10: 0.611 and 3.764 N m; with
    I = 0.0281 kg m^2 the corrected Coulomb term is 3.304 N m.
    """
    a, b, m = slope_rad_per_s2, intercept_rad_per_s, ramp_nm_per_s
    out = {"viscous_nm_s_per_rad": m / a, "coulomb_nm": b / a * m}
    if inertia_kg_m2 is not None:
        out["coulomb_corrected_nm"] = b / a * m - inertia_kg_m2 * a
        out["inertia_kg_m2"] = inertia_kg_m2
    return out


def _lstsq(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """OLS: coefficients, their covariance (residual variance scaled) and R^2."""
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    dof = max(y.size - A.shape[1], 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(A.T @ A)
    ss = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(r @ r) / ss if ss > 0 else math.nan
    return coef, cov, r2


def _integral(t: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral, starting at 0."""
    out = np.zeros_like(tau)
    out[1:] = np.cumsum(0.5 * (tau[1:] + tau[:-1]) * np.diff(t))
    return out


def identify_friction(t_s: np.ndarray, theta_rad: np.ndarray, theta_dot_rad_s: np.ndarray,
                      tau_robot_nm: np.ndarray, *, inertia_kg_m2: float | None = None,
                      inertia_source: str = "given", tau_other_nm: np.ndarray | None = None,
                      method: str = "asymptote",
                      stick_velocity_rad_s: float | None = None) -> FrictionFit:
    """Identify static, Coulomb and viscous friction from an open-loop torque ramp.

    ``inertia_kg_m2`` (from a profile or the user) corrects eq. 3.10's lag bias; without
    it the inertia is fitted (the ODE fit). ``tau_other_nm`` is a known torque acting on
    the joint besides the robot's (gravity, with the sign of eq. 3.6: it is subtracted);
    giving it switches to ``method="ode"``. Refuses, with
    :class:`~estimation.errors.IdentificationError`, a recording that is too short, is
    not a ramp, or never breaks away.
    """
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    v = np.asarray(theta_dot_rad_s, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    if method not in ("asymptote", "ode"):
        raise IdentificationError(f"friction method must be 'asymptote' or 'ode', got {method!r}")
    if inertia_kg_m2 is not None and not (math.isfinite(inertia_kg_m2) and inertia_kg_m2 > 0):
        raise IdentificationError(f"inertia_kg_m2 must be > 0, got {inertia_kg_m2!r}")
    n = t.size
    duration = float(t[-1] - t[0]) if n > 1 else 0.0
    if n < 2 * MIN_FIT_SAMPLES or duration < MIN_DURATION_S:
        raise IdentificationError(
            f"recording too short for a friction ramp: {n} samples over {duration:.3g} s "
            f"(need at least {2 * MIN_FIT_SAMPLES} samples and {MIN_DURATION_S} s)")

    # --- the ramp itself (eq. 3.8) --------------------------------------------------------
    A = np.column_stack([t, np.ones(n)])
    (m, c0), _, ramp_r2 = _lstsq(A, tau)
    span = float(np.ptp(tau))
    if span < 0.1 or not math.isfinite(ramp_r2):
        raise IdentificationError(
            f"no excitation: the robot torque spans only {span:.3g} N m; a friction ramp "
            f"(eq. 3.8) drives tau_robot = m t through the static friction")
    if ramp_r2 < MIN_RAMP_R2:
        raise IdentificationError(
            f"not a torque ramp: a line explains R^2 = {ramp_r2:.3f} of tau_robot "
            f"(need >= {MIN_RAMP_R2}); the friction protocol is eq. 3.8, tau_robot = m t, "
            f"open loop")
    sign = 1.0 if m > 0 else -1.0  # a falling ramp is identified mirrored
    theta, v, tau, m, c0 = sign * theta, sign * v, sign * tau, abs(m), sign * c0
    other = None if tau_other_nm is None else sign * np.asarray(tau_other_nm, dtype=float)
    if other is not None:
        method = "ode"

    # --- breakaway (eq. 3.11) ---------------------------------------------------------------
    quiet = max(int(0.1 * n), 20)
    sigma_v = float(np.std(v[:quiet]))
    threshold = max(BREAKAWAY_SIGMAS * sigma_v, 1e-4)
    above = v > threshold
    if not above[-1] or above.sum() < MIN_FIT_SAMPLES:
        raise IdentificationError(
            f"the joint never breaks away: the velocity does not leave its noise band "
            f"(+/-{threshold:.3g} rad/s) for good; raise the ramp's final torque above "
            f"the static friction")
    k_cross = int(np.flatnonzero(~above)[-1]) + 1 if (~above).any() else 0
    if k_cross < quiet:
        raise IdentificationError(
            "the joint moves from the start: no sticking phase before breakaway, so the "
            "static friction cannot be read (start the ramp from rest at zero torque)")
    # the velocity's rise extrapolated back to zero: a quadratic through the first
    # samples above the noise band (the velocity is noisy; the ramp bends the rise)
    dt = float(np.median(np.diff(t)))
    k_end = min(n, k_cross + max(int(round(0.015 / dt)), 8))
    tt = t[k_cross:k_end] - t[k_cross]
    (q2, q1, q0), qcov, _ = _lstsq(np.column_stack([tt**2, tt, np.ones_like(tt)]),
                                   v[k_cross:k_end])
    roots = np.roots([q2, q1, q0]) if abs(q2) > 0 else np.array([-q0 / q1])
    roots = roots[np.isreal(roots)].real
    roots = roots[(roots <= 0.0) & (roots > -0.05)]
    if roots.size:
        t_b = float(t[k_cross] + roots.max())
        se_tb = math.sqrt(max(qcov[2, 2], 0.0)) / max(abs(q1), 1e-12)
    else:  # no clean root: take the threshold crossing itself
        t_b, se_tb = float(t[k_cross]), float(t[k_cross] - t[k_cross - 1])
    k_break = int(np.clip(np.searchsorted(t, t_b), 1, k_cross))
    tau_ramp = m * t + c0
    sigma_tau = float(np.std(tau[:k_break] - tau_ramp[:k_break])) if k_break > 2 else 0.0
    static = float(m * t_b + c0)
    static_se = math.hypot(m * se_tb, m * dt, sigma_tau)
    if stick_velocity_rad_s is None:
        stick = max(STICK_BAND_SIGMAS * sigma_v, MIN_STICK_VELOCITY_RAD_S)
    else:
        stick = float(stick_velocity_rad_s)

    # --- full ODE in integral form over the moving part ---------------------------------
    mv = slice(k_break, n)
    tm, thm, vm = t[mv], theta[mv], v[mv]
    torque = tau[mv] if other is None else tau[mv] - other[mv]
    y = _integral(tm, torque)
    if tm.size < MIN_FIT_SAMPLES:
        raise IdentificationError(f"only {tm.size} samples after breakaway; record longer")
    ones = np.ones_like(tm)
    if inertia_kg_m2 is None:
        X = np.column_stack([vm, thm, tm - tm[0], ones])
        coef, cov, ode_r2 = _lstsq(X, y)
        I_ode, tv_ode, tc_ode = coef[0], coef[1], coef[2]
        se_I, se_tv, se_tc = np.sqrt(np.diag(cov)[:3])
    else:
        X = np.column_stack([thm, tm - tm[0], ones])
        coef, cov, ode_r2 = _lstsq(X, y - inertia_kg_m2 * vm)
        I_ode, tv_ode, tc_ode = inertia_kg_m2, coef[0], coef[1]
        se_I, (se_tv, se_tc) = 0.0, np.sqrt(np.diag(cov)[:2])
    ode = {"inertia_kg_m2": float(I_ode), "inertia_se_kg_m2": float(se_I),
           "viscous_nm_s_per_rad": float(tv_ode), "viscous_se_nm_s_per_rad": float(se_tv),
           "coulomb_nm": float(tc_ode), "coulomb_se_nm": float(se_tc), "r2": float(ode_r2)}
    if not (I_ode > 0 and tv_ode > 0):
        raise IdentificationError(
            f"the ramp does not fit the friction model (fitted inertia {I_ode:.3g} kg m^2, "
            f"viscous {tv_ode:.3g} N m s/rad); is this an open-loop ramp of eq. 3.8?")
    if inertia_kg_m2 is None:
        inertia, inertia_se, inertia_source = float(I_ode), float(se_I), "ode fit"
    else:
        inertia, inertia_se = float(inertia_kg_m2), 0.0

    # --- the thesis's asymptote (eq. 3.9-3.10), after the transient -----------------------
    t_start = float(t[k_break]) + TRANSIENT_TIME_CONSTANTS * inertia / float(tv_ode)
    win = t >= t_start
    if win.sum() < MIN_FIT_SAMPLES:
        raise IdentificationError(
            f"too little of the ramp after breakaway and its {TRANSIENT_TIME_CONSTANTS:g} "
            f"time constants (fit would start at {t_start:.3g} s, recording ends at "
            f"{t[-1]:.3g} s); record a longer ramp")
    (a, nb), lcov, line_r2 = _lstsq(np.column_stack([t[win], np.ones(int(win.sum()))]), v[win])
    b = -nb
    if not a > 0:
        raise IdentificationError(f"the velocity does not rise after breakaway (slope {a:.3g})")
    viscous_line = m / a
    t0 = b / a
    coulomb_naive = m * t0 + c0          # eq. 3.10: b m / a (with the ramp's offset)
    coulomb_line = coulomb_naive - inertia * a
    # standard errors: delta method on (a, intercept); inertia's own error added
    var_a, var_nb, cov_anb = lcov[0, 0], lcov[1, 1], lcov[0, 1]
    # coulomb = -m nb / a + c0 - I a
    g_a = m * nb / a**2 - inertia
    g_nb = -m / a
    var_c = g_a**2 * var_a + g_nb**2 * var_nb + 2 * g_a * g_nb * cov_anb + (a * inertia_se) ** 2
    se_v_line = m / a**2 * math.sqrt(var_a)

    if method == "asymptote":
        viscous, coulomb = float(viscous_line), float(coulomb_line)
        viscous_se, coulomb_se = float(se_v_line), math.sqrt(max(var_c, 0.0))
    else:
        viscous, coulomb = float(tv_ode), float(tc_ode)
        viscous_se, coulomb_se = float(se_tv), float(se_tc)
    if coulomb < 0 or viscous <= 0:
        raise IdentificationError(
            f"non-physical friction identified (Coulomb {coulomb:.3g} N m, viscous "
            f"{viscous:.3g} N m s/rad); check the protocol and the inertia")
    return FrictionFit(
        static_nm=static, coulomb_nm=coulomb, viscous_nm_s_per_rad=viscous,
        stick_velocity_rad_s=float(stick), static_se_nm=float(static_se),
        coulomb_se_nm=coulomb_se, viscous_se_nm_s_per_rad=viscous_se, method=method,
        inertia_kg_m2=inertia, inertia_source=inertia_source, inertia_se_kg_m2=inertia_se,
        ramp_slope_nm_per_s=float(sign * m), breakaway_time_s=float(t[k_break]),
        line_slope_rad_per_s2=float(a), line_intercept_rad_per_s=float(b),
        line_fit_start_s=t_start, line_r2=float(line_r2), ode_r2=float(ode_r2),
        coulomb_naive_nm=float(coulomb_naive), ode=ode, velocity_noise_rad_s=sigma_v,
    )
