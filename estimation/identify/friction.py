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
zero torque). The line is read on the angle (``theta = a t^2 / 2 - b t + c``, its
integral), which a lagging velocity filter does not shift; the thesis's velocity line is
fitted as well and reported with the lag it shows.

The inertia comes from the caller (a profile, ``--inertia``) or is fitted on the
transient: from rest at the breakaway time ``t_b`` the ODE's solution is, with
``u = t - t_b``, ``T = I / tau_v`` and ``v_b = a t_b - b``::

    theta(t) = theta_b + a u^2 / 2 + v_b (u - T (1 - exp(-u / T)))

and a least-squares fit of ``(t_b, T)`` on the angle gives the breakaway (so the static
friction ``tau_s = tau_ramp(t_b)``, eq. 3.11) and ``I = T m / a``. A fit of the full ODE
in integral form, ``I (v - v0) + tau_v (theta - theta0) + tau_c (t - t0) = int tau dt``,
is the cross-check (``method="ode"``) and the route when the applied torque is not a
pure ramp (gravity subtracted).

Standard errors: least squares (inflated for serially correlated residuals), the ramp's
own slope and offset, half the difference between the two halves of the fitted window
(model error), and one sample of torque/angle timing (``m dt``) on the torques.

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
from scipy import optimize

from estimation.errors import IdentificationError

#: The thesis's ramp (eq. 3.9-3.11), for :func:`thesis_arithmetic`.
THESIS_RAMP_SLOPE_NM_PER_S = 10.0
THESIS_FITTED_SLOPE_RAD_PER_S2 = 16.36
THESIS_FITTED_INTERCEPT_RAD_PER_S = 6.158

STICK_BAND_SIGMAS = 5.0
MIN_STICK_VELOCITY_RAD_S = 0.01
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
    velocity_line: dict[str, float] = field(default_factory=dict)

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
        out = {k: _clean(v) for k, v in self.__dict__.items()
               if k not in ("ode", "velocity_line")}
        out["ode"] = {k: _clean(v) for k, v in self.ode.items()}
        out["velocity_line"] = {k: _clean(v) for k, v in self.velocity_line.items()}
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
    """OLS: coefficients, their covariance (residual variance, autocorrelation) and R^2."""
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    dof = max(y.size - A.shape[1], 1)
    s2 = float(r @ r) / dof
    # serially correlated residuals carry fewer independent samples: inflate the
    # covariance by n / n_eff, n_eff = n (1 - rho) / (1 + rho) with rho the lag-1
    # autocorrelation of the residuals (Bretherton et al. 1999)
    rho = float(r[1:] @ r[:-1]) / float(r @ r) if r.size > 2 and float(r @ r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    cov = s2 * np.linalg.pinv(A.T @ A) * (1.0 + rho) / (1.0 - rho)
    ss = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(r @ r) / ss if ss > 0 else math.nan
    return coef, cov, r2


def _integral(t: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral, starting at 0."""
    out = np.zeros_like(tau)
    out[1:] = np.cumsum(0.5 * (tau[1:] + tau[:-1]) * np.diff(t))
    return out


#: The angle has left rest when it is this far from its rest value (rad: four counts of
#: the Anklebot's 0.00878 deg encoder), or this many of its noise sigmas if more.
ONSET_ANGLE_RAD = 6e-4
ONSET_SIGMAS = 6.0


def onset_breakaway(t: np.ndarray, theta: np.ndarray, quiet: int, m: float,
                    inertia_kg_m2: float) -> float:
    """The breakaway instant from the angle's first departure from rest (a rising ramp).

    Just after breakaway the friction still holds at about its static level while the
    ramp's excess torque ``m u`` accelerates the joint: ``I theta''' = m``, so
    ``theta - theta_rest = m u^3 / (6 I)`` and a departure ``d`` seen at ``t_k`` began
    ``u = (6 I d / m)^(1/3)`` earlier. The threshold is small enough that the Stribeck
    drop has not yet released much friction, large enough to be no encoder count or noise.
    """
    rest = float(np.median(theta[:quiet]))
    limit = max(ONSET_ANGLE_RAD, ONSET_SIGMAS * float(np.std(theta[:quiet])))
    gone = np.flatnonzero(theta - rest > limit)
    if gone.size == 0:
        raise IdentificationError("the angle never leaves rest: no breakaway")
    k = int(gone[0])
    return float(t[k]) - (6.0 * inertia_kg_m2 * float(theta[k] - rest) / m) ** (1.0 / 3.0)


def identify_friction(t_s: np.ndarray, theta_rad: np.ndarray, theta_dot_rad_s: np.ndarray,
                      tau_robot_nm: np.ndarray, *, inertia_kg_m2: float | None = None,
                      inertia_source: str = "given", tau_other_nm: np.ndarray | None = None,
                      method: str = "asymptote",
                      stick_velocity_rad_s: float | None = None,
                      breakaway: str = "transient") -> FrictionFit:
    """Identify static, Coulomb and viscous friction from an open-loop torque ramp.

    ``inertia_kg_m2`` (from a profile or the user) corrects eq. 3.10's lag bias; without
    it the inertia is fitted (the ODE fit). ``tau_other_nm`` is a known torque acting on
    the joint besides the robot's (gravity, with the sign of eq. 3.6: it is subtracted);
    giving it switches to ``method="ode"``. Refuses, with
    :class:`~estimation.errors.IdentificationError`, a recording that is too short, is
    not a ramp, or never breaks away.

    ``breakaway`` says how the static friction's instant is read: ``transient`` (the fit
    of the transient on the angle, which assumes the friction drops to Coulomb at once) or
    ``onset`` (:func:`onset_breakaway`: where the angle first leaves rest, less the time a
    joint still held by its static friction takes to move that far; a Stribeck drop that
    releases the friction gradually, as on a real actuator, delays the transient and
    biases the first reading high - by 5 % on a weak friction's slow ramp).
    """
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    v = np.asarray(theta_dot_rad_s, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    if breakaway not in ("transient", "onset"):
        raise IdentificationError(f"breakaway must be 'transient' or 'onset', got "
                                  f"{breakaway!r}")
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
    (m, c0), ramp_cov, ramp_r2 = _lstsq(A, tau)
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

    # --- motion starts (coarse): the velocity leaves its noise band for good ----------------
    # the noise at rest: first from the opening samples, then again from the first half
    # of the time before the velocity leaves its noise band for good
    quiet = min(MIN_FIT_SAMPLES // 2, n // 4)
    for _ in range(2):
        sigma_v = float(np.std(v[:quiet]))
        threshold = max(BREAKAWAY_SIGMAS * sigma_v, 1e-4)
        above = v > threshold
        if not above[-1] or above.sum() < MIN_FIT_SAMPLES:
            raise IdentificationError(
                f"the joint never breaks away: the velocity does not leave its noise band "
                f"(+/-{threshold:.3g} rad/s) for good; raise the ramp's final torque above "
                f"the static friction")
        k_cross = int(np.flatnonzero(~above)[-1]) + 1 if (~above).any() else 0
        quiet = max(k_cross // 2, quiet)
    if k_cross < quiet:
        raise IdentificationError(
            "the joint moves from the start: no sticking phase before breakaway, so the "
            "static friction cannot be read (start the ramp from rest at zero torque)")
    dt = float(np.median(np.diff(t)))
    if stick_velocity_rad_s is None:
        stick = max(STICK_BAND_SIGMAS * sigma_v, MIN_STICK_VELOCITY_RAD_S)
    else:
        stick = float(stick_velocity_rad_s)

    # --- full ODE in integral form (cross-check; first guess of the time constant) -------
    mv = slice(k_cross, n)
    tm, thm, vm = t[mv], theta[mv], v[mv]
    if tm.size < MIN_FIT_SAMPLES:
        raise IdentificationError(f"only {tm.size} samples after breakaway; record longer")
    torque = tau[mv] if other is None else tau[mv] - other[mv]
    y = _integral(tm, torque)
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
    T0 = float(I_ode / tv_ode)

    # --- the thesis's asymptote (eq. 3.9-3.10), after the transient -----------------------
    # read on the angle, theta = a t^2 / 2 - b t + c (the velocity line v = a t - b
    # integrated), which a lagging velocity filter does not shift; the velocity line of
    # the thesis is fitted too and reported
    t_start = float(t[k_cross]) + TRANSIENT_TIME_CONSTANTS * T0
    win = t >= t_start
    nw = int(win.sum())
    if nw < MIN_FIT_SAMPLES:
        raise IdentificationError(
            f"too little of the ramp after breakaway and its {TRANSIENT_TIME_CONSTANTS:g} "
            f"time constants (fit would start at {t_start:.3g} s, recording ends at "
            f"{t[-1]:.3g} s); record a longer ramp")
    tw = t[win]
    (a, b, _), qcov, line_r2 = _lstsq(np.column_stack([0.5 * tw**2, -tw, np.ones(nw)]),
                                      theta[win])
    (a_v, nb_v), _, v_r2 = _lstsq(np.column_stack([tw, np.ones(nw)]), v[win])
    if not a > 0:
        raise IdentificationError(f"the velocity does not rise after breakaway (slope {a:.3g})")
    viscous_line = m / a

    # --- breakaway (eq. 3.11) and inertia: the transient, fitted on the angle ---------------
    # from rest at t_b the ODE's solution is, with u = t - t_b, T = I / tau_v = I a / m and
    # v_b = a t_b - b (the asymptote at t_b):
    #     theta = theta_b + a u^2 / 2 + v_b (u - T (1 - exp(-u / T)))
    quiet_theta = float(np.median(theta[:quiet]))
    lo = max(0, k_cross - int(round(0.1 / dt)))
    hi = min(n, k_cross + max(int(round(4 * T0 / dt)), 40))
    tt, th_w = t[lo:hi], theta[lo:hi]
    fit_T = inertia_kg_m2 is None
    T_fixed = (inertia_kg_m2 * a / m) if not fit_T else T0

    def motion(p: np.ndarray) -> np.ndarray:
        t_b = p[0]
        T = abs(p[1]) if fit_T else T_fixed
        u = np.clip(tt - t_b, 0.0, None)
        return quiet_theta + 0.5 * a * u**2 + (a * t_b - b) * (u - T * (1.0 - np.exp(-u / T)))

    p0 = [float(t[k_cross]), T0] if fit_T else [float(t[k_cross])]
    scale = [T0, T0] if fit_T else [T0]
    res = optimize.least_squares(lambda p: th_w - motion(p), p0, x_scale=scale)
    dof = max(tt.size - len(p0), 1)
    s2 = float(res.fun @ res.fun) / dof
    try:
        pcov = np.linalg.inv(res.jac.T @ res.jac) * s2
    except np.linalg.LinAlgError:
        pcov = np.full((len(p0), len(p0)), np.nan)
    t_b = float(res.x[0])
    se_tb = math.sqrt(max(pcov[0, 0], 0.0))
    if fit_T:
        T_tr = abs(float(res.x[1]))
        inertia = T_tr * m / a
        inertia_se = math.sqrt(max(pcov[1, 1], 0.0)) * m / a
        inertia_source = "transient fit"
        if not (0.1 * T0 < T_tr < 10 * T0):
            inertia, inertia_se, inertia_source = float(I_ode), float(se_I), "ode fit"
    else:
        inertia, inertia_se = float(inertia_kg_m2), 0.0
    if not (t[lo] <= t_b <= t[min(hi, n - 1)]):
        raise IdentificationError("could not locate the breakaway on the angle; is this a "
                                  "torque ramp from rest (eq. 3.8)?")
    if breakaway == "onset":
        t_b = onset_breakaway(t, theta, quiet, m, inertia)
    k_break = int(np.clip(np.searchsorted(t, t_b), 1, k_cross))
    tau_ramp = m * t + c0
    sigma_tau = float(np.std(tau[:k_break] - tau_ramp[:k_break])) if k_break > 2 else 0.0
    static = float(m * t_b + c0)
    if other is not None:
        # the known torques (gravity) at breakaway are not friction: eq. 3.11 reads the
        # static friction as what the ramp applies beyond them
        static -= float(other[k_break])
    static_se = math.hypot(m * se_tb, sigma_tau) + m * dt

    coulomb_naive = m * b / a + c0          # eq. 3.10: b m / a (plus the ramp's offset)
    coulomb_line = coulomb_naive - inertia * a
    # delta method: coulomb = m b / a + c0 - I a, viscous = m / a; inertia's error added
    var_a, var_b, cov_ab = qcov[0, 0], qcov[1, 1], qcov[0, 1]
    g_a, g_b = -m * b / a**2 - inertia, m / a
    var_c = g_a**2 * var_a + g_b**2 * var_b + 2 * g_a * g_b * cov_ab + (a * inertia_se) ** 2
    se_v_line = m / a**2 * math.sqrt(max(var_a, 0.0))
    # model error: the asymptote read on each half of the window must agree; half their
    # difference is added in quadrature, and one sample of torque/angle timing to Coulomb
    halves = []
    for part in np.array_split(np.flatnonzero(win), 2):
        th_p = t[part]
        (a_p, b_p, _), _, _ = _lstsq(np.column_stack([0.5 * th_p**2, -th_p,
                                                      np.ones(th_p.size)]), theta[part])
        halves.append((m / a_p, m * b_p / a_p + c0 - inertia * a_p))
    split_v = 0.5 * abs(halves[0][0] - halves[1][0])
    split_c = 0.5 * abs(halves[0][1] - halves[1][1])
    se_v_line = math.hypot(se_v_line, split_v)
    var_c += split_c**2
    # the ramp's own slope and offset, fitted on the measured torque
    var_m, var_c0, cov_mc0 = ramp_cov[0, 0], ramp_cov[1, 1], ramp_cov[0, 1]
    se_v_line = math.hypot(se_v_line, math.sqrt(max(var_m, 0.0)) / a)
    var_c += (b / a) ** 2 * var_m + var_c0 + 2 * (b / a) * cov_mc0
    velocity_line = {"slope_rad_per_s2": float(a_v), "intercept_rad_per_s": float(-nb_v),
                     "r2": float(v_r2), "viscous_nm_s_per_rad": float(m / a_v),
                     "coulomb_naive_nm": float(-m * nb_v / a_v + c0),
                     "coulomb_corrected_nm": float(-m * nb_v / a_v + c0 - inertia * a_v),
                     "velocity_lag_s": float((-nb_v - b) / a)}

    if method == "asymptote":
        viscous, coulomb = float(viscous_line), float(coulomb_line)
        viscous_se = float(se_v_line)
        coulomb_se = math.sqrt(max(var_c, 0.0)) + m * dt
    else:
        viscous, coulomb = float(tv_ode), float(tc_ode)
        viscous_se, coulomb_se = float(se_tv), float(se_tc) + m * dt
    if coulomb < 0 or viscous <= 0:
        raise IdentificationError(
            f"non-physical friction identified (Coulomb {coulomb:.3g} N m, viscous "
            f"{viscous:.3g} N m s/rad); check the protocol and the inertia")
    return FrictionFit(
        static_nm=static, coulomb_nm=coulomb, viscous_nm_s_per_rad=viscous,
        stick_velocity_rad_s=float(stick), static_se_nm=float(static_se),
        coulomb_se_nm=coulomb_se, viscous_se_nm_s_per_rad=viscous_se, method=method,
        inertia_kg_m2=inertia, inertia_source=inertia_source, inertia_se_kg_m2=inertia_se,
        ramp_slope_nm_per_s=float(sign * m), breakaway_time_s=t_b,
        line_slope_rad_per_s2=float(a), line_intercept_rad_per_s=float(b),
        line_fit_start_s=t_start, line_r2=float(line_r2), ode_r2=float(ode_r2),
        coulomb_naive_nm=float(coulomb_naive), ode=ode, velocity_noise_rad_s=sigma_v,
        velocity_line=velocity_line,
    )
