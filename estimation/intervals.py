"""The joint held by friction, two levels of honesty, for every estimator.

The equation of motion (eq. 3.6, docs/design.md's signs)::

    I theta_dd + B theta_d + tau_G(theta) + tau_fric = tau_robot + tau_ankle

**What a hold proves.** While static friction holds the joint the friction balances whatever
else acts, up to ``tau_s``, so the data say only::

    tau_ankle in [c - tau_s, c + tau_s],    c = tau_G(theta) + B theta_d + I theta_dd - tau_robot

an inequality constraint on the ankle torque. The *proven band*
``[tau_ankle_min_nm, tau_ankle_max_nm]`` is that band widened by what the profile does not
know (``z sqrt(se_s^2 + se_G^2 + sigma_n^2)``: the standard errors of ``tau_s`` and of the
gravity torque, the robot torque's noise measured online from second differences), by the
viscous friction of the slowest motion still classed as held (``tau_v delta``) and by
``acc_widen |I theta_dd|`` (the inertial torque of a joint that slips slowly, itself an
estimate). While the joint moves the proven band is the 95 % interval: nothing more is
proven than the estimator's error model says.

**Which samples are held.** A sample is held when its measured velocity and a
``hold_filter_s`` average of it are both within the profile's stick velocity ``delta``
(eq. 3.7's test on two time scales; a joint without static friction is never held).

**The point while held: constrained filtering with a few models.** Inside the band every
torque fits the motion equally well, so the estimator's own state-space model carries on:
its prediction is the prior, and the band is a constraint the point is projected onto
(D. Simon, "Kalman filtering with state constraints", 2010). With nothing else the point is
the estimator's, projected. What else there is are *events*: a break-away (a hold of at
least ``min_rest_s`` left, confirmed when the averaged velocity passes ``confirm_fraction
delta`` the same way within ``confirm_s``) or a creep (a ``creep_fast_s`` average of the
angle leaves its ``creep_slow_s`` average by ``creep_angle_rad``) puts the friction at its
limit in a known direction ``d``, so the torque is measured there::

    y = c_2ms + I theta_dd + d tau_s + tau_v theta_d,   var_e = event_sd^2 + jitter + (I theta_dd)^2

(``c_2ms``: the band's centre averaged over ``event_centre_s``; ``jitter``: how much it
moves about its ``lp_s`` average, a random perturbation torque). Each event updates a small
bank of models of the torque through a hold, an interacting multiple model filter (Blom and
Bar-Shalom, 1988), from the anchor ``y_m`` each model set at its last event:

- E  the estimator's course: ``tau_hat + (y_E - h0) e^(-t/estimator_fade_s)`` (the event's
  correction fades as the estimator, which saw the same data, catches up);
- A  a constant ankle torque ``y_A`` (a passive ankle: ``-K theta`` is constant while theta is);
- B  a constant friction ``y_B + (c - c0)`` (the ankle follows the robot's pull);
- T  the torque rate the joint stopped with, carried on: ``y_T + r t``;
- R  the estimator's own value, uncorrected: ``tau_hat`` (E's correction may be wrong).

A model's prediction has the variance ``min(P_m + max(q_m, q_floor) (t + 0.25 (c - c0)^2),
tau_s^2 / 3 + start_sd^2)`` (its posterior at the anchor, a random walk in time and in the
robot's pull, and never more than the band's own uniform variance); ``q_m`` is learned from
this session's events (its innovations' excess over the predicted variance, per unit of that
growth, starting from ``q_prior`` worth ``prior_events`` events), and never below
``q_floor`` where no event has tested it. The weights are the models'
Student-t (``nu`` degrees of freedom: an event now and then is a slip the model missed)
likelihoods of each event, multiplied in, and nothing else: no model is a fixed prior. Before
each event the weights relax toward the estimator's (E and R share all but the floor of the
others) as ``1 - e^(-t / switch_s)`` of the time since the last one; ``switch_s = 0``, the
default, restarts them at every event: on an independent simulator's recordings any memory
of older holds made some runs worse than the estimator alone. Each model is then fused
with the event by its own Kalman gain. The point is the mixture of the models' predictions
(weighed by their weight above the floor: the floor lets a model come back, it adds
nothing), each projected into the band, projected again.

**The 95 % interval while held** is the mixture's posterior: the point ``+-`` the Student-t
quantile times the square root of the mixture's variance times a calibration scale, and
inside the proven band. Events are free labels: the scale is the mean of each event's
squared miss over its predicted variance (starting from 1 worth ``prior_events``), so the
interval says what this session's breaks proved about the point, no more. With no event in
a session the interval is the proven band.

**While moving.** The point is the estimator's, plus the correction the last break-away handed
it (the fused torque minus the estimator's, weighed as two measurements: the estimator's of
its residual variance, the event's), decaying as ``e^(-t / offset_s)``; a release without an
event carries the held point on the same way. The uncertainty comes from a model of the
estimator's error, the same for every estimator: the direct inversion of eq. 3.6 with eq.
3.7's friction (sign known while moving), ``tau_phys = I theta_dd + B theta_d + tau_G +
tau_fric - tau_robot``, low-passed over ``lp_s`` beside the estimate; the residual variance
``v`` is a running mean of their squared difference over ``resid_s`` while moving, less the
inversion's own noise (the velocity's measured noise through ``I / dt``, low-passed), and
with the friction's and the gravity torque's uncertainty (the residual cannot see them: both
sides use the profile's) and the estimator's transient after a hold (its error starts at the
held point's variance ``v_rel`` and decays over ``release_s``)::

    sigma^2 = v + ((tau_s - tau_c)/2)^2 + se_c^2 + (se_v theta_d)^2 + se_G^2
              + v_rel e^(-2t/release_s)
    interval = point +- z sigma

:class:`IntervalTracker` keeps the state between frames; the compiled loop
:func:`interval_run_band` and the readable :func:`interval_step` run the same function
(:func:`_run`, compiled or not), so a stream cut into frames equals one batch. The
estimators run it on their own output (:mod:`estimation.base`).

Long because the docstring above is the whole model and the compiled step reads it line by
line over one flat constant and state layout that :func:`interval_constants` fills; split,
the layout and the equations would live apart from the code that indexes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from scipy import stats

from estimation import model
from estimation.errors import ParameterError
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile

#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054
#: Standard error assumed, as a fraction of the value, where the profile gives none.
DEFAULT_RELATIVE_SE = 0.05

#: Tunable constants of the tracker (name -> (default, unit, meaning)).
INTERVAL_PARAMS: dict[str, tuple[float, str, str]] = {
    "z": (Z95, "", "normal quantile of the moving interval and the proven band (1.96: 95 %)"),
    "nu": (4.0, "", "degrees of freedom of the Student-t held model (likelihoods, quantile)"),
    "hold_filter_s": (0.005, "s", "time constant of the velocity average in the held test"),
    "min_rest_s": (0.02, "s", "a hold shorter than this ends in no break-away event"),
    "confirm_s": (0.02, "s", "time within which a break-away must be confirmed"),
    "confirm_fraction": (0.5, "x delta", "averaged velocity that confirms a break-away"),
    "creep_fast_s": (0.005, "s", "average of the angle that a creep moves"),
    "creep_slow_s": (0.05, "s", "average of the angle a creep is measured against"),
    "creep_angle_rad": (3.0e-4, "rad", "difference of the two averages that is a creep"),
    "event_centre_s": (0.002, "s", "average of the band's centre an event reads"),
    "event_sd": (0.05, "N m", "sd of an event's torque besides the centre's motion"),
    "weight_floor": (0.01, "", "least weight a model keeps"),
    "switch_s": (0.0, "s", "time over which the weights relax back to the estimator's "
                 "(0: each event's likelihood alone weighs the models; on the independent "
                 "recordings any memory of earlier holds made some runs worse than the "
                 "estimator alone)"),
    "calibration_s": (1.0, "s", "time over which what the events proved of the held "
                      "interval fades back to the model's own variance"),
    "estimator_fade_s": (2.0, "s", "decay of an event's correction to model E"),
    "q_prior": (1.0, "(N m)^2/s", "prior random-walk rate of a held model"),
    "q_floor": (1.0, "(N m)^2/s", "least random-walk rate of a held model: what no event "
                "has tested drifts at least this fast"),
    "prior_events": (2.0, "", "events the priors of q_m and of the calibration are worth"),
    "start_sd": (0.3, "N m", "sd of the point the joint stopped with"),
    "max_slope_nm_per_s": (50.0, "N m/s", "largest torque rate model T carries into a hold"),
    "lp_s": (0.01, "s", "low-pass time constant of the inversion and the estimate"),
    "resid_s": (0.5, "s", "averaging time of the residual variance"),
    "resid_prior_nm2": (1.0, "(N m)^2", "residual variance before any motion is seen"),
    "release_s": (0.1, "s", "decay time of the estimator's error after a hold"),
    "noise_s": (1.0, "s", "averaging time of the torque- and velocity-noise estimates"),
    "centre_s": (0.05, "s", "low-pass of the band's centre that model B follows"),
    "offset_s": (0.1, "s", "decay time of the correction a release hands the estimate"),
    "acc_widen": (2.0, "", "proven band widening per N m of inertial torque I theta_dd"),
}

# constant layout
(P_DT, P_I, P_B, P_M, P_L, P_TS, P_TC, P_TV, P_DELTA, P_SE_S, P_SE_C, P_SE_V, P_SE_G_REL,
 P_Z, P_NU, P_TQ, P_HOLD_A, P_MIN_REST, P_CONFIRM, P_CONFIRM_F, P_CF_A, P_CS_A, P_CREEP,
 P_EC_A, P_VAR_EVT, P_WFLOOR, P_SWITCH, P_Q0, P_N0, P_VAR_START, P_MAX_SLOPE, P_LP_A,
 P_RES_A, P_RES0, P_NOISE_A, P_CLP_A, P_ACC_K, P_LP_GAIN, P_Q_FLOOR, P_FADE_K, P_CAL_K,
 P_OFF_K, P_REL_K2) = range(43)
N_CONST = 43

#: Models of the torque through a hold: E the estimator's course, A a constant ankle
#: torque, B a constant friction (the torque follows the robot's pull), T the torque rate
#: the joint stopped with, carried on.
N_MOD = 5
M_E, M_A, M_B, M_T, M_R = range(N_MOD)

# state layout: scalars, then per model its weight, anchor, posterior variance, learned q
# and the sum of its q-samples
(S_STARTED, S_PREV_W, S_LP_PHYS, S_LP_HAT, S_RESID, S_N_RESID, S_NOISE, S_VNOISE, S_TR1,
 S_TR2, S_W1, S_W2, S_N_TR, S_VF, S_VF2, S_CLP, S_CS, S_CVAR, S_CE, S_THF, S_THS,
 S_MODE, S_T_HOLD, S_T_PEND, S_PEND_Y, S_PEND_V, S_PEND_D, S_C0, S_H0, S_SLOPE, S_T_EVT,
 S_T_REL, S_OFFSET, S_LAST, S_CAL_SUM, S_CAL_N, S_N_EVT, S_T_SW, S_REL_V, S_HELD_V,
 S_FADE_F, S_CAL_F, S_OFF_F, S_REL_F2) = range(44)
S_WT = 44
S_Y = S_WT + N_MOD
S_P = S_Y + N_MOD
S_Q = S_P + N_MOD
S_QN = S_Q + N_MOD
N_STATE = S_QN + N_MOD

# modes of the hold state machine
MOVING, HELD, PENDING = 0.0, 1.0, 2.0


def stated_se(profile: Profile, key: str, value: float) -> float:
    """The standard error the profile states for ``key`` (its JSON path, in
    ``provenance.uncertainties``), else :data:`DEFAULT_RELATIVE_SE` of ``value``."""
    return _se(profile, key, value)


def _se(profile: Profile, key: str, value: float) -> float:
    unc = (profile.provenance or {}).get("uncertainties", {}) if profile.provenance else {}
    se = unc.get(key) if isinstance(unc, Mapping) else None
    if isinstance(se, (int, float)) and not isinstance(se, bool) and math.isfinite(se) \
            and se >= 0.0:
        return float(se)
    return DEFAULT_RELATIVE_SE * abs(value)


def stiffness_se_nm_per_rad(profile: Profile) -> float:
    """``se_K``: the identified standard error of the stiffness K (the profile's
    ``provenance.uncertainties``), else :data:`DEFAULT_RELATIVE_SE` of K."""
    return _se(profile, "stiffness_nm_per_rad", profile.stiffness_nm_per_rad)


def resolve_interval_params(params: Mapping[str, Any] | None) -> dict[str, float]:
    """Defaults of :data:`INTERVAL_PARAMS` overlaid with checked ``params``."""
    out = {k: v[0] for k, v in INTERVAL_PARAMS.items()}
    for key, value in (params or {}).items():
        if key not in INTERVAL_PARAMS:
            raise ParameterError(f"unknown interval parameter {key!r}; known: "
                                 f"{', '.join(INTERVAL_PARAMS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                or not math.isfinite(float(value)) or float(value) < 0.0:
            raise ParameterError(f"interval parameter {key!r} must be a finite number >= 0, "
                                 f"got {value!r}")
        out[key] = float(value)
    if out["z"] <= 0.0:
        raise ParameterError("interval parameter 'z' must be > 0")
    if out["nu"] < 1.0:
        raise ParameterError("interval parameter 'nu' must be >= 1")
    return out


def interval_constants(profile: Profile, dt_s: float = SAMPLE_TIME_S,
                       params: Mapping[str, Any] | None = None) -> np.ndarray:
    """The tracker's constant array (layout ``P_*``) for ``profile`` at ``dt_s``."""
    if not isinstance(profile, Profile):
        raise ParameterError(f"profile must be an estimation.profile.Profile, "
                             f"got {type(profile).__name__}")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0.0 < dt_s <= 1.0):
        raise ParameterError(f"dt_s must be in (0, 1] s, got {dt_s!r}")
    p = resolve_interval_params(params)
    f, g = profile.friction, profile.gravity
    c = np.zeros(N_CONST)
    c[P_DT], c[P_I], c[P_B] = dt_s, profile.inertia_kg_m2, profile.damping_nm_s_per_rad
    c[P_M], c[P_L] = g.mass_kg, g.com_distance_m
    c[P_TS], c[P_TC], c[P_TV], c[P_DELTA] = (f.static_nm, f.coulomb_nm,
                                             f.viscous_nm_s_per_rad, f.stick_velocity_rad_s)
    c[P_SE_S] = _se(profile, "friction.static_nm", f.static_nm)
    c[P_SE_C] = _se(profile, "friction.coulomb_nm", f.coulomb_nm)
    c[P_SE_V] = _se(profile, "friction.viscous_nm_s_per_rad", f.viscous_nm_s_per_rad)
    se_m = _se(profile, "gravity.mass_kg", g.mass_kg)
    se_l = _se(profile, "gravity.com_distance_m", g.com_distance_m)
    c[P_SE_G_REL] = math.hypot(se_m / g.mass_kg if g.mass_kg else 0.0,
                               se_l / abs(g.com_distance_m) if g.com_distance_m else 0.0)
    c[P_Z] = p["z"]
    c[P_NU] = p["nu"]
    c[P_TQ] = float(stats.t.ppf(0.5 + 0.5 * math.erf(p["z"] / math.sqrt(2.0)), p["nu"]))

    def alpha(tau_s: float) -> float:
        return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)

    c[P_HOLD_A] = alpha(p["hold_filter_s"])
    c[P_MIN_REST] = p["min_rest_s"]
    c[P_CONFIRM] = p["confirm_s"]
    c[P_CONFIRM_F] = p["confirm_fraction"]
    c[P_CF_A] = alpha(p["creep_fast_s"])
    c[P_CS_A] = alpha(p["creep_slow_s"])
    c[P_CREEP] = p["creep_angle_rad"]
    c[P_EC_A] = alpha(p["event_centre_s"])
    c[P_VAR_EVT] = p["event_sd"] ** 2
    c[P_WFLOOR] = min(p["weight_floor"], 0.2)
    c[P_SWITCH] = p["switch_s"]
    c[P_Q0] = p["q_prior"]
    c[P_Q_FLOOR] = p["q_floor"]

    def decay(tau_s: float) -> float:
        # one sample's factor of e^(-t / tau_s) (0: gone at once): the decays are kept as
        # running products, not recomputed from t every sample
        return math.exp(-dt_s / tau_s) if tau_s > 0.0 else 0.0

    c[P_FADE_K] = decay(p["estimator_fade_s"])
    c[P_CAL_K] = decay(p["calibration_s"])
    c[P_OFF_K] = decay(p["offset_s"])
    c[P_REL_K2] = decay(p["release_s"]) ** 2
    c[P_N0] = max(p["prior_events"], 1e-6)
    c[P_VAR_START] = p["start_sd"] ** 2
    c[P_MAX_SLOPE] = p["max_slope_nm_per_s"]
    c[P_LP_A] = alpha(p["lp_s"])
    c[P_RES_A] = alpha(p["resid_s"])
    c[P_RES0] = p["resid_prior_nm2"]
    c[P_NOISE_A] = alpha(p["noise_s"])
    c[P_CLP_A] = alpha(p["centre_s"])
    c[P_ACC_K] = p["acc_widen"]
    # variance gain of the lp_s low-pass on white noise: a / (2 - a)
    c[P_LP_GAIN] = c[P_LP_A] / (2.0 - c[P_LP_A])
    return c


_gravity = njit(cache=True, error_model="numpy")(model.gravity_torque)
_friction = njit(cache=True, error_model="numpy")(model.friction_torque)


@njit(cache=True, error_model="numpy", inline="always")
def _predict(clp, tau_hat, c, s, pred, var):
    """Each model's torque now (``pred``) and its variance (``var``), from its anchor."""
    t = s[S_T_EVT]
    dc = clp - s[S_C0]
    fade = s[S_FADE_F]
    pred[M_E] = tau_hat + (s[S_Y + M_E] - s[S_H0]) * fade
    pred[M_A] = s[S_Y + M_A]
    pred[M_B] = s[S_Y + M_B] + dc
    pred[M_T] = s[S_Y + M_T] + s[S_SLOPE] * t
    pred[M_R] = tau_hat
    # (never more than the band's own uniform variance: the constraint bounds it)
    cap = c[P_TS] * c[P_TS] / 3.0 + c[P_VAR_START]
    grow = t + 0.25 * dc * dc
    for m in range(N_MOD):
        var[m] = min(s[S_P + m] + max(s[S_Q + m], c[P_Q_FLOOR]) * grow, cap)


@njit(cache=True, error_model="numpy", inline="always")
def _normalise(s, floor):
    """Weights summing to 1, none below ``floor`` (a model can always come back)."""
    t = 0.0
    for m in range(N_MOD):
        t += s[S_WT + m]
    if not t > 0.0:
        for m in range(N_MOD):
            s[S_WT + m] = 1.0 / N_MOD
        return
    t2 = 0.0
    for m in range(N_MOD):
        s[S_WT + m] = max(s[S_WT + m] / t, floor)
        t2 += s[S_WT + m]
    for m in range(N_MOD):
        s[S_WT + m] /= t2


@njit(cache=True, error_model="numpy", inline="always")
def _prior_weights(c, s):
    """The estimator's weight: E and R share all but the floor of the others."""
    for m in range(N_MOD):
        s[S_WT + m] = _prior(m, c)


@njit(cache=True, error_model="numpy", inline="always")
def _prior(m, c):
    """Model ``m``'s prior weight."""
    f = c[P_WFLOOR]
    if m == M_E or m == M_R:
        return 0.5 * (1.0 - (N_MOD - 2) * f)
    return f


@njit(cache=True, error_model="numpy", inline="always")
def _mixture(lo_b, hi_b, floor, s, pred, var):
    """The point (the models, each projected into the band, weighed by their weight above
    the floor: the floor lets a model come back, it adds nothing) and its variance."""
    y = 0.0
    wsum = 0.0
    for m in range(N_MOD):
        w = max(s[S_WT + m] - floor, 0.0)
        y += w * min(max(pred[m], lo_b), hi_b)
        wsum += w
    if not wsum > 0.0:
        return min(max(pred[M_R], lo_b), hi_b), var[M_R]
    y /= wsum
    v = 0.0
    for m in range(N_MOD):
        d = min(max(pred[m], lo_b), hi_b) - y
        v += max(s[S_WT + m] - floor, 0.0) * (var[m] + d * d)
    return y, v / wsum


@njit(cache=True, error_model="numpy", inline="always")
def _anchor(clp, tau_hat, c, s):
    """Re-anchor every model's clock and references at the current sample."""
    s[S_C0] = clp
    s[S_H0] = tau_hat
    s[S_T_EVT] = 0.0
    s[S_FADE_F] = 1.0


@njit(cache=True, error_model="numpy")
def _event(y_evt, var_evt, lo_b, hi_b, clp, tau_hat, c, s, pred, var):
    """An event: the torque is about ``y_evt`` (variance ``var_evt``).

    Relaxes the weights toward the estimator's for the time since the last event, weighs
    each model by its Student-t likelihood of the event, learns its random-walk rate, fuses
    it with the event by its Kalman gain, calibrates the held interval on the point's miss and
    re-anchors. Returns the fused point (the weighted models, projected).
    """
    _predict(clp, tau_hat, c, s, pred, var)
    y_pt, v_pt = _mixture(lo_b, hi_b, c[P_WFLOOR], s, pred, var)
    # calibration: the point's miss against its predicted variance (a free label)
    s[S_CAL_SUM] += min((y_evt - y_pt) ** 2 / (v_pt + var_evt), 50.0)
    s[S_CAL_N] += 1.0
    # time-based switching back toward the estimator
    p = 1.0 - math.exp(-s[S_T_SW] / c[P_SWITCH]) if c[P_SWITCH] > 0.0 else 1.0
    if p > 0.0:
        for m in range(N_MOD):
            s[S_WT + m] = (1.0 - p) * s[S_WT + m] + p * _prior(m, c)
    nu = c[P_NU]
    t = s[S_T_EVT]
    dc = clp - s[S_C0]
    grow = t + 0.25 * dc * dc
    for m in range(N_MOD):
        e = y_evt - pred[m]
        sv = var[m] + var_evt
        s[S_WT + m] *= (1.0 + e * e / (nu * sv)) ** (-0.5 * (nu + 1.0)) / math.sqrt(sv) \
            + 1e-300
        # the innovation's excess over what the model predicted, per unit of growth
        if grow > 1e-3:
            qs = max(e * e - var_evt - s[S_P + m], 0.0) / grow
            s[S_QN + m] += 1.0
            s[S_Q + m] += (min(qs, 100.0 * c[P_Q0] + 100.0) - s[S_Q + m]) / (
                c[P_N0] + s[S_QN + m])
        g = var[m] / sv
        s[S_Y + m] = pred[m] + g * e
        s[S_P + m] = var[m] * (1.0 - g)
    _normalise(s, c[P_WFLOOR])
    s[S_N_EVT] += 1.0
    s[S_T_SW] = 0.0
    s[S_CAL_F] = 1.0
    _anchor(clp, tau_hat, c, s)
    _predict(clp, tau_hat, c, s, pred, var)
    return _mixture(lo_b, hi_b, c[P_WFLOOR], s, pred, var)[0]


# the scalars the model helpers read and write through ``s`` (the rest of the loop keeps
# them in local variables, stored back once a frame: a compiled loop over an array state
# reloads it after every store, four times slower)
@njit(cache=True, error_model="numpy", inline="always")
def _sync_out(s, t_evt, t_sw, fade_f, cal_f):
    s[S_T_EVT] = t_evt
    s[S_T_SW] = t_sw
    s[S_FADE_F] = fade_f
    s[S_CAL_F] = cal_f


def _run(theta_a, theta_dot_a, tau_robot_a, tau_hat_a, c, s, o_tau, o_lo, o_hi, o_held,
         o_min, o_max, pred, var):
    """The tracker over a frame: per sample ``(tau, lo, hi, held, min, max)`` into the
    ``o_*`` arrays, the state ``s`` updated in place (``pred``, ``var``: scratch space for
    the models).

    Plain floats and arrays only, so :func:`interval_run_band` compiles the very same code that
    :func:`interval_step` runs as Python.
    """
    dt = c[P_DT]
    ts = c[P_TS]
    delta = c[P_DELTA]
    ci, cb, cm, cl = c[P_I], c[P_B], c[P_M], c[P_L]
    hold_a, cf_a, cs_a, clp_a, lp_a, ec_a = (c[P_HOLD_A], c[P_CF_A], c[P_CS_A], c[P_CLP_A],
                                             c[P_LP_A], c[P_EC_A])
    noise_a, res_a = c[P_NOISE_A], c[P_RES_A]
    tc, tv = c[P_TC], c[P_TV]
    fade_k, cal_k, off_k, rel_k2 = c[P_FADE_K], c[P_CAL_K], c[P_OFF_K], c[P_REL_K2]
    inv = ci / dt
    own_k = 2.0 * inv * inv * c[P_LP_GAIN]
    fr2 = (0.5 * (ts - tc)) ** 2 + c[P_SE_C] * c[P_SE_C]
    se_v, z = c[P_SE_V], c[P_Z]
    if s[S_STARTED] == 0.0 and theta_a.size:      # the first sample starts the state
        th0, w0, tr0, h0 = theta_a[0], theta_dot_a[0], tau_robot_a[0], tau_hat_a[0]
        centre0 = _gravity(th0, cm, cl) + cb * w0 - tr0
        s[S_STARTED] = 1.0
        s[S_PREV_W] = w0
        s[S_TR1] = tr0
        s[S_TR2] = tr0
        s[S_W1] = w0
        s[S_W2] = w0
        s[S_VF] = w0
        s[S_VF2] = w0
        s[S_CLP] = centre0
        s[S_CS] = centre0
        s[S_CE] = centre0
        s[S_THF] = th0
        s[S_THS] = th0
        s[S_LP_PHYS] = h0
        s[S_LP_HAT] = h0
        s[S_RESID] = c[P_RES0]
        s[S_LAST] = h0
        s[S_MODE] = MOVING
        for m in range(N_MOD):
            s[S_Q + m] = c[P_Q0]
            s[S_P + m] = c[P_VAR_START]
            s[S_Y + m] = h0
        _prior_weights(c, s)
        _anchor(centre0, h0, c, s)
    prev_w, tr1, tr2, w1, w2, n_tr = (s[S_PREV_W], s[S_TR1], s[S_TR2], s[S_W1], s[S_W2],
                                      s[S_N_TR])
    noise, vnoise, vf, vf2, thf, ths = (s[S_NOISE], s[S_VNOISE], s[S_VF], s[S_VF2],
                                        s[S_THF], s[S_THS])
    clp, cs, ce, cvar, lp_phys, lp_hat = (s[S_CLP], s[S_CS], s[S_CE], s[S_CVAR],
                                          s[S_LP_PHYS], s[S_LP_HAT])
    n_resid, resid, mode, t_hold, t_pend = (s[S_N_RESID], s[S_RESID], s[S_MODE],
                                            s[S_T_HOLD], s[S_T_PEND])
    pend_y, pend_v, pend_d = s[S_PEND_Y], s[S_PEND_V], s[S_PEND_D]
    t_evt, t_sw, fade_f, cal_f = s[S_T_EVT], s[S_T_SW], s[S_FADE_F], s[S_CAL_F]
    t_rel, offset, off_f, rel_f2, rel_v, held_v, last = (
        s[S_T_REL], s[S_OFFSET], s[S_OFF_F], s[S_REL_F2], s[S_REL_V], s[S_HELD_V], s[S_LAST])
    for k in range(theta_a.size):
        theta = theta_a[k]
        theta_dot = theta_dot_a[k]
        tau_robot = tau_robot_a[k]
        tau_hat = tau_hat_a[k]
        tau_g = _gravity(theta, cm, cl)
        centre = tau_g + cb * theta_dot - tau_robot
        # --- torque and velocity noise from second differences: var(d2) = 6 sigma^2
        if n_tr >= 2.0:
            d2 = tau_robot - 2.0 * tr1 + tr2
            noise += noise_a * (d2 * d2 / 6.0 - noise)
            d2 = theta_dot - 2.0 * w1 + w2
            vnoise += noise_a * (d2 * d2 / 6.0 - vnoise)
        else:
            n_tr += 1.0
        tr2 = tr1
        tr1 = tau_robot
        w2 = w1
        w1 = theta_dot
        # --- held test (eq. 3.7's stick velocity on two time scales)
        vf += hold_a * (theta_dot - vf)
        held = ts > 0.0 and abs(theta_dot) <= delta and abs(vf) <= delta
        # I theta_dd of the twice-averaged velocity (velocity noise stays small)
        acc = ci * (vf - vf2) * hold_a / dt
        vf2 += hold_a * (vf - vf2)
        # angle averages for creeps; centre averages (model B, the point, an event)
        thf += cf_a * (theta - thf)
        ths += cs_a * (theta - ths)
        clp += clp_a * (centre - clp)
        cs += lp_a * (centre - cs)
        ce += ec_a * (centre - ce)
        cvar += clp_a * ((centre - cs) ** 2 - cvar)
        # --- inversion of eq. 3.6, the residual variance while moving
        theta_dd = (theta_dot - prev_w) / dt
        prev_w = theta_dot
        fric = _friction(theta_dot, 0.0, ts, tc, tv, delta)
        phys = ci * theta_dd + cb * theta_dot + tau_g + fric - tau_robot
        lp_phys += lp_a * (phys - lp_phys)
        rate = (tau_hat - lp_hat) * lp_a / dt       # d/dt of the low-passed estimate
        lp_hat += lp_a * (tau_hat - lp_hat)
        if held:
            # the inversion says nothing while held (the friction balances): it restarts
            # from the estimate at the release instead of carrying the hold into the residual
            lp_phys = lp_hat
        else:
            r = lp_hat - lp_phys
            n_resid += 1.0
            ar = max(res_a, 1.0 / (n_resid + 0.1 / dt))
            resid += ar * (r * r - resid)
        # the band (H), and the event's measurement of it
        lo_b = min(cs, centre) + acc - ts
        hi_b = max(cs, centre) + acc + ts
        var_evt = c[P_VAR_EVT] + (centre - ce) ** 2 + cvar + acc * acc
        t_evt += dt
        t_sw += dt
        fade_f *= fade_k
        cal_f *= cal_k
        if held:
            _sync_out(s, t_evt, t_sw, fade_f, cal_f)
            if mode == MOVING:
                # a hold begins: the models start where the point was
                y0 = min(max(last, lo_b), hi_b)
                for m in range(N_MOD):
                    s[S_Y + m] = y0
                    s[S_P + m] = c[P_VAR_START]
                # E carries on the estimator with the correction in force (none: the
                # estimator itself, projected)
                s[S_Y + M_E] = last
                ms = c[P_MAX_SLOPE]
                s[S_SLOPE] = min(max(rate, -ms), ms)
                t_hold = 0.0
                _anchor(clp, tau_hat, c, s)
                ths = thf
            else:
                t_hold += dt     # (PENDING back to held: the hold goes on)
            mode = HELD
            if abs(thf - ths) > c[P_CREEP]:
                d = 1.0 if thf > ths else -1.0
                _event(ce + acc + d * ts + tv * theta_dot, var_evt, lo_b, hi_b, clp,
                       tau_hat, c, s, pred, var)
                ths = thf
            _predict(clp, tau_hat, c, s, pred, var)
            y, v = _mixture(lo_b, hi_b, c[P_WFLOOR], s, pred, var)
            y = min(max(y, lo_b), hi_b)
            se_g = c[P_SE_G_REL] * abs(tau_g)
            widen = tv * delta + c[P_ACC_K] * abs(acc) + z * math.sqrt(
                c[P_SE_S] * c[P_SE_S] + se_g * se_g + noise)
            mn = lo_b - widen
            mx = hi_b + widen
            if s[S_CAL_N] > 0.0:
                # what past events proved fades with the time since the last one
                scale = (c[P_N0] + s[S_CAL_SUM]) / (c[P_N0] + s[S_CAL_N])
                scale = 1.0 + (scale - 1.0) * s[S_CAL_F]
                w = c[P_TQ] * math.sqrt(v * scale)
                lo = max(y - w, mn)
                hi = min(y + w, mx)
            else:
                lo = mn
                hi = mx
            # the held point's variance (its interval's, at the normal quantile): what the
            # estimate may be off by when the joint lets go
            held_v = (0.5 * (hi - lo) / z) ** 2
            t_evt, t_sw, fade_f, cal_f = s[S_T_EVT], s[S_T_SW], s[S_FADE_F], s[S_CAL_F]
            t_rel = 0.0
        else:
            if mode == HELD:
                # the joint leaves the hold: a break-away to confirm, if the hold was long
                # enough
                d = 1.0 if theta_dot > 0.0 else -1.0
                pend_y = ce + acc + d * ts + tv * theta_dot
                pend_v = var_evt
                pend_d = d
                t_pend = 0.0
                mode = PENDING if t_hold >= c[P_MIN_REST] else MOVING
                offset = last - tau_hat
                rel_v = held_v
                t_rel = 0.0
                off_f = 1.0
                rel_f2 = 1.0
            elif mode == PENDING:
                t_pend += dt
                t_rel += dt
                off_f *= off_k
                rel_f2 *= rel_k2
                if vf * pend_d > c[P_CONFIRM_F] * delta:
                    _sync_out(s, t_evt, t_sw, fade_f, cal_f)
                    sd3 = 3.0 * math.sqrt(pend_v)
                    lo_e = min(pend_y - sd3, lo_b)
                    hi_e = max(pend_y + sd3, hi_b)
                    yf = _event(pend_y, pend_v, lo_e, hi_e, clp, tau_hat, c, s, pred, var)
                    # the release offset: the fused torque against the estimator's, weighed
                    # as two measurements
                    rv = max(resid, 1e-6)
                    offset = (yf - tau_hat) * rv / (rv + pend_v)
                    # after a measured break-away the release is known to the fused variance
                    _predict(clp, tau_hat, c, s, pred, var)
                    yv = _mixture(lo_b, hi_b, c[P_WFLOOR], s, pred, var)[1]
                    rel_v = min(rel_v, yv + offset * offset)
                    off_f = 1.0
                    rel_f2 = 1.0
                    t_rel = 0.0
                    mode = MOVING
                    t_evt, t_sw, fade_f, cal_f = (s[S_T_EVT], s[S_T_SW], s[S_FADE_F],
                                                  s[S_CAL_F])
                elif t_pend > c[P_CONFIRM]:
                    mode = MOVING
            else:
                t_rel += dt
                off_f *= off_k
                rel_f2 *= rel_k2
            y = tau_hat + offset * off_f
            sv = se_v * theta_dot
            # the estimator's transient after a hold starts at what the held point was
            # uncertain by and decays as the estimator catches up; the inversion's own noise
            # (the velocity's through I / dt, low-passed) is not the estimator's error
            # (the gravity torque's uncertainty too: the residual against the inversion
            # cannot see it, both use the profile's gravity)
            sg = c[P_SE_G_REL] * tau_g
            vm = (max(resid - own_k * vnoise, 0.25 * resid) + fr2 + sv * sv + sg * sg
                  + rel_v * rel_f2)
            w = z * math.sqrt(vm)
            lo = y - w
            hi = y + w
            mn = lo
            mx = hi
        last = y
        o_tau[k] = y
        o_lo[k] = lo
        o_hi[k] = hi
        o_held[k] = 1.0 if held else 0.0
        o_min[k] = mn
        o_max[k] = mx
    s[S_PREV_W], s[S_TR1], s[S_TR2], s[S_W1], s[S_W2], s[S_N_TR] = (prev_w, tr1, tr2, w1, w2,
                                                                     n_tr)
    s[S_NOISE], s[S_VNOISE], s[S_VF], s[S_VF2], s[S_THF], s[S_THS] = (noise, vnoise, vf, vf2,
                                                                       thf, ths)
    s[S_CLP], s[S_CS], s[S_CE], s[S_CVAR], s[S_LP_PHYS], s[S_LP_HAT] = (clp, cs, ce, cvar,
                                                                         lp_phys, lp_hat)
    s[S_N_RESID], s[S_RESID], s[S_MODE], s[S_T_HOLD], s[S_T_PEND] = (n_resid, resid, mode,
                                                                      t_hold, t_pend)
    s[S_PEND_Y], s[S_PEND_V], s[S_PEND_D] = pend_y, pend_v, pend_d
    _sync_out(s, t_evt, t_sw, fade_f, cal_f)
    s[S_T_REL], s[S_OFFSET], s[S_OFF_F], s[S_REL_F2], s[S_REL_V], s[S_HELD_V], s[S_LAST] = (
        t_rel, offset, off_f, rel_f2, rel_v, held_v, last)


_run_c = njit(cache=True, error_model="numpy")(_run)

#: Outputs per sample of :func:`_run`.
N_OUT = 6


@njit(cache=True, error_model="numpy")
def _run_block(theta, theta_dot, tau_robot, tau_hat, c, s, block):
    """:func:`_run` with its outputs in the rows of ``block`` (``N_OUT + 2`` rows: the six
    outputs, then the models' scratch)."""
    n = theta.size
    _run_c(theta, theta_dot, tau_robot, tau_hat, c, s, block[0, :n], block[1, :n],
           block[2, :n], block[3, :n], block[4, :n], block[5, :n], block[N_OUT, :N_MOD],
           block[N_OUT + 1, :N_MOD])


@njit(cache=True, error_model="numpy")
def interval_run_band(theta, theta_dot, tau_robot, tau_hat, c, s, out_tau, out_lo, out_hi,
                      out_held, out_min, out_max):
    """The tracker over a frame (compiled), the six outputs in their own arrays (the live
    frame path writes them straight into its columns); state ``s`` updated in place."""
    _run_c(theta, theta_dot, tau_robot, tau_hat, c, s, out_tau, out_lo, out_hi, out_held,
           out_min, out_max, np.empty(N_MOD), np.empty(N_MOD))


def interval_step(theta_rad: float, theta_dot_rad_s: float, tau_robot_nm: float,
                  tau_hat_nm: float, c: np.ndarray, s: np.ndarray
                  ) -> tuple[float, float, float, bool, float, float]:
    """The readable reference: one sample through :func:`_run` as Python, ``(tau, lo, hi,
    held, min, max)``, state ``s`` in place."""
    o = [np.empty(1) for _ in range(N_OUT)]
    _run(np.array([float(theta_rad)]), np.array([float(theta_dot_rad_s)]),
         np.array([float(tau_robot_nm)]), np.array([float(tau_hat_nm)]), c, s, *o,
         np.empty(N_MOD), np.empty(N_MOD))
    return (float(o[0][0]), float(o[1][0]), float(o[2][0]), bool(o[3][0]), float(o[4][0]),
            float(o[5][0]))


@dataclass
class IntervalOutput:
    """Per sample: the point, its 95 % interval, the held flag and the proven band."""

    tau_ankle_nm: np.ndarray
    tau_ankle_lo_nm: np.ndarray
    tau_ankle_hi_nm: np.ndarray
    held: np.ndarray
    tau_ankle_min_nm: np.ndarray
    tau_ankle_max_nm: np.ndarray


class IntervalTracker:
    """Stateful intervals beside one estimator: ``process`` frames, ``reset``.

    ``IntervalTracker(profile, dt_s, params)``; ``process(theta, theta_dot, tau_robot,
    tau_hat)`` per frame (``tau_hat``: the estimator's ``tau_ankle_nm`` of the same
    samples) returns an :class:`IntervalOutput`; ``params`` overrides
    :data:`INTERVAL_PARAMS`. ``compiled=False`` runs the readable step sample by sample.
    """

    def __init__(self, profile: Profile, dt_s: float = SAMPLE_TIME_S,
                 params: Mapping[str, Any] | None = None, *, compiled: bool = True):
        self.c = interval_constants(profile, dt_s, params)
        self.compiled = bool(compiled)
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample starts a new run."""
        self.s = np.zeros(N_STATE)

    def retune(self, inertia_kg_m2: float, damping_nm_s_per_rad: float) -> None:
        """Use another I and B from the next sample on (``Estimator.retune``), in place."""
        self.c[P_I], self.c[P_B] = inertia_kg_m2, damping_nm_s_per_rad

    @property
    def events(self) -> int:
        """Break-aways and creeps seen so far (each one a measurement of the torque)."""
        return int(self.s[S_N_EVT])

    @property
    def weights(self) -> dict[str, float]:
        """The held models' weights now (E the estimator's course, A constant torque,
        B constant friction, T the rate carried on)."""
        return {name: float(self.s[S_WT + m]) for m, name in enumerate("EABTR")}

    def process(self, theta_rad, theta_dot_rad_s, tau_robot_nm, tau_hat_nm) -> IntervalOutput:
        """One frame; a frame of unequal lengths or holding a non-finite value is refused
        (:class:`~estimation.errors.ParameterError`) and leaves the state unchanged."""
        arrays = [np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
                  for a in (theta_rad, theta_dot_rad_s, tau_robot_nm, tau_hat_nm)]
        n = arrays[0].size
        if any(a.size != n for a in arrays):
            raise ParameterError(f"inputs must have one length, got {[a.size for a in arrays]}")
        if not math.isfinite(float(sum(a.sum() for a in arrays))):
            raise ParameterError("non-finite input to the interval tracker; frame refused")
        return self.process_checked(*arrays)

    def process_checked(self, theta, theta_dot, tau_robot, tau_hat) -> IntervalOutput:
        """:meth:`process` for inputs already checked: equal-length contiguous finite float64
        arrays (what :class:`estimation.base.Estimator` has in hand)."""
        # one block for all six outputs and the models' scratch, one call with few
        # arguments: at 20 samples a frame, allocations and the call's unboxing of each array
        # cost more than the tracker itself
        n = theta.size
        block = np.empty((N_OUT + 2, max(n, N_MOD)))
        if self.compiled:
            _run_block(theta, theta_dot, tau_robot, tau_hat, self.c, self.s, block)
        else:
            _run(theta, theta_dot, tau_robot, tau_hat, self.c, self.s,
                 *(block[i, :n] for i in range(N_OUT)), block[N_OUT, :N_MOD],
                 block[N_OUT + 1, :N_MOD])
        return IntervalOutput(block[0, :n], block[1, :n], block[2, :n], block[3, :n] != 0.0,
                              block[4, :n], block[5, :n])


def intervals_batch(profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm, tau_hat_nm,
                    dt_s: float = SAMPLE_TIME_S, params: Mapping[str, Any] | None = None
                    ) -> IntervalOutput:
    """The tracker over whole arrays (equal to any cut into frames)."""
    return IntervalTracker(profile, dt_s, params).process(theta_rad, theta_dot_rad_s,
                                                          tau_robot_nm, tau_hat_nm)


# --- scoring ---------------------------------------------------------------------------------

def winkler_score(lo, hi, y, alpha: float = 0.05) -> np.ndarray:
    """Interval score ``(hi - lo) + (2/a) max(lo - y, 0) + (2/a) max(y - hi, 0)``."""
    lo, hi, y = (np.asarray(a, dtype=float) for a in (lo, hi, y))
    return (hi - lo) + (2.0 / alpha) * (np.maximum(lo - y, 0.0) + np.maximum(y - hi, 0.0))


def coverage(lo, hi, y) -> float:
    """Share of samples whose truth lies inside ``[lo, hi]`` (NaN for none)."""
    lo, hi, y = (np.asarray(a, dtype=float) for a in (lo, hi, y))
    if y.size == 0:
        return math.nan
    return float(np.mean((y >= lo) & (y <= hi)))
