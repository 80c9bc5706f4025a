"""95 % intervals for every estimator, the joint held by friction, and the point at rest.

The equation of motion (eq. 3.6, docs/design.md's signs)::

    I theta_dd + B theta_d + tau_G(theta) + tau_fric = tau_robot + tau_ankle

**Held by friction.** While static friction holds the joint (``theta_dd = theta_d = 0``)
the friction balances whatever else acts, up to ``tau_s``, so the data say only::

    tau_ankle in [c - tau_s, c + tau_s],      c = tau_G(theta) + B theta_d - tau_robot   (H)

Any point of that band fits the motion equally well. The interval while held is the band
widened by the profile's uncertainty::

    half = tau_s + tau_v delta + z sqrt(se_s^2 + se_G^2 + sigma_n^2) + k_a |I theta_dd|

with ``se_s`` the standard error of ``tau_s`` and ``se_G`` that of the gravity torque
(from the profile's ``provenance.uncertainties`` when identification gave them, else
:data:`DEFAULT_RELATIVE_SE` of the value), ``sigma_n`` the robot torque's noise, measured
online from second differences (``var(tau_k - 2 tau_{k-1} + tau_{k-2}) = 6 sigma_n^2``
for white noise), ``tau_v delta`` the viscous friction of the slowest motion still classed
as held, and ``I theta_dd`` (from the twice-averaged velocity) the inertial torque of a
joint that slips slowly while it accelerates (the band's centre is shifted by it too).

**Which samples are held.** A sample is held when its measured velocity and a 5 ms average
of it are both within the profile's stick velocity ``delta`` (eq. 3.7's test on two time
scales; a joint without static friction is never held). The test errs toward "held": a
held sample read as moving would get the narrow moving interval. Inside a hold, the
averaged velocity tells rest (below ``rest_fraction * delta``) from a slow slip.

**The point while held.** Inside the band the estimate follows what the joint last told:

- a slow slip has the friction of eq. 3.7's slipping branch in the direction ``d`` of
  motion, ``d (tau_s + tau_c) / 2 + tau_v theta_d`` (the Stribeck range's middle), so
  ``tau = c + I theta_dd + d (tau_s + tau_c) / 2 + tau_v theta_d`` (while the torques
  change slowly: the band's centre must not jitter, as under a random perturbation, by
  more than ``slip_gate``; else the estimator's value);
- at rest, five hypotheses carry the torque on from where the hold (or its last event)
  began, ``y0`` with the band's centre ``c0`` and the estimate ``h0`` then::

      A  y0                        a passive ankle: -K theta is constant while theta is
      B  y0 + (c_lp - c0)          constant friction: the ankle follows the robot's pull
      E  y0 + (tau_hat - h0)       the estimator's own course
      T  y0 + r t                  the torque rate r the joint stopped with, carried on
      R  y0 + beta (c_lp - c0)     the subject's own law: a subject tracking a target tied
                                   to the robot's reference changes its torque beta times
                                   as fast as the robot's (beta 0 passive, about 1 holding
                                   still, about 2 + K/K_v moving against the robot); beta
                                   is what the last transitions measured, ``dy / dc`` from
                                   the hold's anchor, moved toward by ``1 - exp(-dc^2 /
                                   follow_info)`` (a small dc says little), within
                                   ``follow_max``

  their mixture, each projected into the band, weighed by ``w_m``, is the point, itself
  projected into (H);
- every transition out of rest (a break-away, a creep of the averaged angle by more than
  ``creep_angle_rad``, the start of a slow slip) puts the friction at its limit in the
  direction of motion, so the torque is known there: ``y = c + d tau_s`` (the exact
  friction at a transition). Each hypothesis's prediction ``y_m`` (variance ``v_p = v0 +
  q t``) is weighed by the likelihood ``N(y; y_m, v_p + v_e)`` and fused with it by the
  gain ``g = v_p / (v_p + v_e)``; ``v_e`` holds ``event_sd``, the centre's motion and
  jitter and ``I theta_dd``;
- a transition the point missed by more than ``surprise_z`` standard deviations
  (``(y - point)^2 > z^2 (v_p + v_e)``) says the subject changed what it does (a new
  exercise: the hypotheses' record is of the old one); the estimator's course, which
  assumes no behaviour, then takes the weight (all others at the floor) until the next
  transitions tell the hypotheses apart again;
- while the joint stays at rest, a hypothesis that leaves the band (by more than
  ``edge_margin * tau_s``) loses weight by the normal likelihood of its excess, tempered so
  that ``evidence_s`` of samples count as one observation; no weight falls below
  ``weight_floor``, A starts with the most (``1 - 3 prior_weight - prior_estimator_weight``;
  B, T and R start at the floor and carry nothing until a transition speaks for them).

Projection onto a band that holds the truth never moves a point away from it, so at rest
the estimate is never outside (H) and never worse than the hypotheses it mixes, projected.
(``I theta_dd``, itself an estimate, widens that band on its side instead of shifting it.)

**While moving.** The point is the estimator's, plus the correction the break-away handed
it, decaying as the estimator catches up: ``(y_A - tau_hat) e^(-t / offset_s)`` weighed by
the estimator's residual variance against the transition's. The uncertainty comes from a
model of the estimator's error, the same for every estimator: the direct inversion of
eq. 3.6 with eq. 3.7's friction (sign known while moving)::

    tau_phys = I theta_dd + B theta_d + tau_G(theta) + tau_fric(theta_d) - tau_robot

low-passed over ``lp_s`` next to the estimate low-passed alike; the residual variance ``v``
is an exponential mean of their squared difference over ``resid_s`` (updated while
moving). It holds the estimator's lag and model error and the inversion's own noise, so it
errs wide. With the friction's uncertainty while slipping (the Stribeck range ``tau_s -
tau_c``, the standard errors of ``tau_c``, ``tau_v``) and the estimator's transient after
a break-away (its disturbance state was unobservable during the hold; its error starts at
up to the band and decays over ``release_s``)::

    sigma^2 = v + ((tau_s - tau_c)/2)^2 + se_c^2 + (se_v theta_d)^2 + (half e^(-t/release_s))^2
    interval = point +- z sigma

The point always lies inside its interval; ``held`` is True on held samples.

:class:`IntervalTracker` keeps the state between frames; the compiled loop
:func:`interval_run` and the readable :func:`interval_step` run the same function
(:func:`_step`, compiled or not), so a stream cut into frames equals one batch.
The estimators run it on their own output (:mod:`estimation.base`); :func:`split_bands`
gives the passive/active split with its uncertainty.

Long because the docstring above is the whole model and the compiled step (:func:`_step`
and its helpers) reads it line by line over one flat constant and state layout
(:data:`N_CONST`, :data:`S_W`, :data:`S_Y`) that :func:`interval_constants` fills; split,
the layout and the equations would live apart from the code that indexes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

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
    "z": (Z95, "", "normal quantile of the interval (1.96: 95 %)"),
    "hold_filter_s": (0.005, "s", "time constant of the velocity average in the held test"),
    "creep_angle_rad": (3.0e-4, "rad", "angle change inside a hold that counts as a creep"),
    "evidence_s": (0.05, "s", "time over which held samples count as one observation"),
    "weight_floor": (0.02, "", "least weight a hypothesis keeps"),
    "prior_weight": (0.02, "", "initial weight of hypotheses B, T and R (at the floor: "
                     "they carry nothing until a transition speaks for them)"),
    "prior_estimator_weight": (0.3, "", "initial weight of hypothesis E (A, passive, has the "
                               "rest)"),
    "lp_s": (0.01, "s", "low-pass time constant of the inversion and the estimate"),
    "resid_s": (0.5, "s", "averaging time of the residual variance"),
    "release_s": (0.1, "s", "decay time of the estimator's error after a break-away"),
    "noise_s": (1.0, "s", "averaging time of the torque-noise estimate"),
    "centre_s": (0.05, "s", "low-pass of the band's centre that hypothesis B follows"),
    "hold_drift": (1.0, "(N m)^2/s", "growth of the held prediction's variance"),
    "start_sd": (0.3, "N m", "sd of the estimate the joint stopped with"),
    "event_sd": (0.3, "N m", "sd of y = c + d tau_s at a transition, besides the centre's "
                 "motion"),
    "edge_margin": (0.1, "x tau_s", "how far past the band a held prediction may go "
                    "unpenalised"),
    "max_slope_nm_per_s": (50.0, "N m/s", "largest torque rate hypothesis T carries into a "
                           "hold"),
    "rest_fraction": (0.25, "", "the averaged velocity below this share of delta is at rest; "
                      "above it, a held joint slips slowly"),
    "slip_gate": (0.25, "x tau_s", "largest torque change (centre's deviation, I theta_dd) "
                  "for which a slow slip's friction is trusted"),
    "slip_gate_floor": (0.15, "N m", "the slip gate is never tighter than this"),
    "offset_s": (0.1, "s", "decay time of the correction the break-away hands the estimate"),
    "acc_widen": (2.0, "", "band widening per N m of inertial torque I theta_dd while held"),
    "follow_info": (1.5, "(N m)^2", "centre change dc^2 at which one transition moves "
                    "hypothesis R's gain beta 63 % of the way to its dy / dc"),
    "follow_max": (6.0, "", "largest |beta| hypothesis R carries"),
    "surprise_z": (4.0, "", "a transition missed by the point by more than this many sd is a "
                   "change of behaviour: E takes the weight (0: never)"),
}

# constant layout
(P_DT, P_I, P_B, P_M, P_L, P_TS, P_TC, P_TV, P_DELTA, P_SE_S, P_SE_C, P_SE_V, P_SE_G_REL,
 P_Z, P_HOLD_A, P_CREEP, P_KAPPA, P_WFLOOR, P_PRIOR, P_LP_A, P_RES_A, P_RELEASE, P_NOISE_A,
 P_CLP_A, P_Q_HOLD, P_VAR_START, P_VAR_EVT, P_MARGIN, P_MAX_SLOPE, P_ACC_K,
 P_OFFSET_S, P_SURE, P_SLIP_GATE, P_GATE_FLOOR, P_PRIOR_E, P_FOLLOW_INFO, P_FOLLOW_MAX,
 P_SURPRISE) = range(38)
N_CONST = 38

#: Hypotheses on the torque while held: A constant ankle torque (a passive ankle: its
#: ``-K theta`` is constant while theta is), B constant friction (the torque follows the
#: band, as a subject pushing back against the robot), E the estimator's own course, T the
#: torque rate the joint stopped with, carried on, R the band's centre followed with the
#: gain ``beta`` past transitions measured (the subject's own law).
N_HYP = 5
H_A, H_B, H_E, H_T, H_R = range(N_HYP)

# state layout: scalars, then the hypotheses' weights and anchors
# (S_BETA: hypothesis R's gain; S_YREF: the torque at the hold's anchor, for its fit)
(S_STARTED, S_PREV_W, S_LP_PHYS, S_LP_HAT, S_RESID, S_NOISE, S_TR1, S_TR2, S_N_TR, S_VF,
 S_CLP, S_IN_HOLD, S_C0, S_H0, S_TH0, S_T_HOLD, S_VAR0, S_SLOPE, S_T_REL, S_LAST,
 S_OFFSET, S_THF, S_SLIP, S_VF2, S_CS, S_CVAR, S_BETA, S_YREF) = range(28)
S_W = 28
S_Y = S_W + N_HYP
N_STATE = S_Y + N_HYP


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

    def alpha(tau_s: float) -> float:
        return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)

    c[P_HOLD_A] = alpha(p["hold_filter_s"])
    c[P_CREEP] = p["creep_angle_rad"]
    c[P_KAPPA] = min(dt_s / p["evidence_s"], 1.0) if p["evidence_s"] > 0.0 else 1.0
    c[P_WFLOOR] = min(p["weight_floor"], 0.2)
    c[P_PRIOR] = min(p["prior_weight"], 1.0 / N_HYP)
    c[P_PRIOR_E] = min(p["prior_estimator_weight"], 1.0 - (N_HYP - 1) * c[P_PRIOR])
    c[P_LP_A] = alpha(p["lp_s"])
    c[P_RES_A] = alpha(p["resid_s"])
    c[P_RELEASE] = p["release_s"]
    c[P_NOISE_A] = alpha(p["noise_s"])
    c[P_CLP_A] = alpha(p["centre_s"])
    c[P_Q_HOLD] = p["hold_drift"]
    c[P_VAR_START] = p["start_sd"] ** 2
    c[P_VAR_EVT] = p["event_sd"] ** 2
    c[P_MARGIN] = p["edge_margin"]
    c[P_MAX_SLOPE] = p["max_slope_nm_per_s"]
    c[P_ACC_K] = p["acc_widen"]
    c[P_OFFSET_S] = p["offset_s"]
    c[P_SURE] = p["rest_fraction"]
    c[P_SLIP_GATE] = p["slip_gate"]
    c[P_GATE_FLOOR] = p["slip_gate_floor"]
    c[P_FOLLOW_INFO] = p["follow_info"]
    c[P_FOLLOW_MAX] = p["follow_max"]
    c[P_SURPRISE] = p["surprise_z"]
    return c


_gravity = njit(cache=True)(model.gravity_torque)
_friction = njit(cache=True)(model.friction_torque)


@njit(cache=True)
def _predict(clp, tau_hat, c, s, out):
    """The held torque by hypothesis (``out``, length :data:`N_HYP`)::

        A: y_A            B: y_B + (c_lp - c0)          R: y_R + beta (c_lp - c0)
        E: y_E + (tau_hat - h0)                T: y_T + slope t
    """
    out[H_A] = s[S_Y + H_A]
    out[H_B] = s[S_Y + H_B] + (clp - s[S_C0])
    out[H_E] = s[S_Y + H_E] + (tau_hat - s[S_H0])
    out[H_T] = s[S_Y + H_T] + s[S_SLOPE] * s[S_T_HOLD]
    out[H_R] = s[S_Y + H_R] + s[S_BETA] * (clp - s[S_C0])


@njit(cache=True)
def _normalise(s, floor):
    """Weights summing to 1, none below ``floor`` (a hypothesis can always come back)."""
    t = 0.0
    for m in range(N_HYP):
        t += s[S_W + m]
    if not t > 0.0:
        for m in range(N_HYP):
            s[S_W + m] = 1.0 / N_HYP
        return
    t2 = 0.0
    for m in range(N_HYP):
        s[S_W + m] = max(s[S_W + m] / t, floor)
        t2 += s[S_W + m]
    for m in range(N_HYP):
        s[S_W + m] /= t2


@njit(cache=True)
def _anchor(y0, clp, theta, tau_hat, c, s):
    """A hold begins: every hypothesis starts from ``y0``."""
    for m in range(N_HYP):
        s[S_Y + m] = y0
    s[S_C0] = clp
    s[S_H0] = tau_hat
    s[S_TH0] = theta
    s[S_VAR0] = c[P_VAR_START]
    s[S_T_HOLD] = 0.0
    s[S_YREF] = y0


@njit(cache=True)
def _event(y_evt, var_evt, clp, theta, tau_hat, c, s, pred):
    """A transition (break-away or creep): the torque is about ``y = c + d tau_s``.

    Each hypothesis's prediction ``y_m`` (variance ``var_p = var0 + q t``) is weighed by
    the event's likelihood ``N(y_evt; y_m, var_p + var_evt)`` and fused with it by the
    scalar Kalman gain ``g = var_p / (var_p + var_evt)``; the fused values re-anchor the
    hold (T keeps its rate). R's gain moves toward this hold's ``dy / dc``; a miss of the
    point by more than ``surprise_z`` sd hands the weight to E (a change of behaviour).
    """
    var_p = s[S_VAR0] + c[P_Q_HOLD] * s[S_T_HOLD]
    v = var_p + var_evt
    g = var_p / v
    _predict(clp, tau_hat, c, s, pred)
    for m in range(N_HYP):
        s[S_W + m] *= math.exp(-0.5 * (y_evt - pred[m]) ** 2 / v) + 1e-300
        s[S_Y + m] = pred[m] + g * (y_evt - pred[m])
    _normalise(s, c[P_WFLOOR])
    if c[P_SURPRISE] > 0.0 and (y_evt - s[S_LAST]) ** 2 > c[P_SURPRISE] ** 2 * v:
        # a change of behaviour: E takes the weight as far as the estimator is trusted
        # (its residual variance against the prediction's)
        f = min(v / s[S_RESID], 1.0) if s[S_RESID] > 0.0 else 1.0
        for m in range(N_HYP):
            s[S_W + m] *= 1.0 - f
        s[S_W + H_E] += f
        _normalise(s, c[P_WFLOOR])
    # R's gain: toward this hold's dy / dc, as far as dc tells (not where the centre
    # jitters, under a random perturbation, beyond the slip gate: no law to learn there)
    dc = clp - s[S_C0]
    gate = max(c[P_SLIP_GATE] * c[P_TS], c[P_GATE_FLOOR])
    if dc != 0.0 and c[P_FOLLOW_INFO] > 0.0 and s[S_CVAR] <= gate * gate:
        r = min(max((y_evt - s[S_YREF]) / dc, -c[P_FOLLOW_MAX]), c[P_FOLLOW_MAX])
        s[S_BETA] += (1.0 - math.exp(-dc * dc / c[P_FOLLOW_INFO])) * (r - s[S_BETA])
    s[S_YREF] = y_evt
    s[S_C0] = clp
    s[S_H0] = tau_hat
    s[S_TH0] = theta
    s[S_VAR0] = max(var_p * (1.0 - g), c[P_VAR_START])
    s[S_T_HOLD] = 0.0


def _step(theta, theta_dot, tau_robot, tau_hat, c, s, out, pred):
    """One sample: updates the state ``s`` in place, writes ``(tau, lo, hi, held)`` to ``out``
    (``pred`` is scratch space for the hypotheses' predictions).

    Plain floats and arrays only, so :func:`interval_run` compiles the very same code.
    """
    dt = c[P_DT]
    ts = c[P_TS]
    delta = c[P_DELTA]
    tau_g = _gravity(theta, c[P_M], c[P_L])
    centre = tau_g + c[P_B] * theta_dot - tau_robot
    if s[S_STARTED] == 0.0:                       # first sample
        s[S_STARTED] = 1.0
        s[S_PREV_W] = theta_dot
        s[S_TR1] = tau_robot
        s[S_TR2] = tau_robot
        s[S_N_TR] = 0.0
        s[S_VF] = theta_dot
        s[S_CLP] = centre
        s[S_LP_PHYS] = tau_hat
        s[S_LP_HAT] = tau_hat
        s[S_RESID] = ts * ts + 0.25
        s[S_NOISE] = 0.0
        s[S_IN_HOLD] = 0.0
        s[S_SLOPE] = 0.0
        s[S_T_REL] = 0.0
        s[S_LAST] = tau_hat
        s[S_OFFSET] = 0.0
        s[S_THF] = theta
        s[S_VF2] = theta_dot
        s[S_CS] = centre
        s[S_BETA] = 0.0
        s[S_YREF] = tau_hat
        for m in range(N_HYP):
            s[S_W + m] = c[P_PRIOR]
        s[S_W + H_E] = c[P_PRIOR_E]
        s[S_W + H_A] = 1.0 - (N_HYP - 2) * c[P_PRIOR] - c[P_PRIOR_E]
        _normalise(s, c[P_WFLOOR])
    # --- torque noise from second differences: var(d2) = 6 sigma_n^2 (white noise)
    if s[S_N_TR] >= 2.0:
        d2 = tau_robot - 2.0 * s[S_TR1] + s[S_TR2]
        s[S_NOISE] += c[P_NOISE_A] * (d2 * d2 / 6.0 - s[S_NOISE])
    else:
        s[S_N_TR] += 1.0
    s[S_TR2] = s[S_TR1]
    s[S_TR1] = tau_robot
    se_g = c[P_SE_G_REL] * abs(tau_g)
    half = ts + c[P_TV] * delta + c[P_Z] * math.sqrt(
        c[P_SE_S] * c[P_SE_S] + se_g * se_g + s[S_NOISE])
    # --- held test (eq. 3.7's stick velocity on two time scales)
    s[S_VF] += c[P_HOLD_A] * (theta_dot - s[S_VF])
    s[S_THF] += c[P_HOLD_A] * (theta - s[S_THF])       # low-passed angle: creeps, not noise
    thf = s[S_THF]
    s[S_CLP] += c[P_CLP_A] * (centre - s[S_CLP])
    clp = s[S_CLP]
    # (a joint without static friction is never held)
    held = ts > 0.0 and abs(theta_dot) <= delta and abs(s[S_VF]) <= delta
    # I theta_dd of the low-passed velocity: shifts and widens the band of a joint that
    # slips slowly (|theta_d| <= delta) but accelerates
    # (the derivative of the twice-averaged velocity, so that velocity noise stays small)
    acc = c[P_I] * (s[S_VF] - s[S_VF2]) * c[P_HOLD_A] / dt
    s[S_VF2] += c[P_HOLD_A] * (s[S_VF] - s[S_VF2])
    # --- inversion of eq. 3.6, the residual variance, the estimate's rate
    theta_dd = (theta_dot - s[S_PREV_W]) / dt
    s[S_PREV_W] = theta_dot
    fric = _friction(theta_dot, 0.0, ts, c[P_TC], c[P_TV], delta)
    phys = c[P_I] * theta_dd + c[P_B] * theta_dot + tau_g + fric - tau_robot
    a = c[P_LP_A]
    s[S_LP_PHYS] += a * (phys - s[S_LP_PHYS])
    rate = (tau_hat - s[S_LP_HAT]) * a / dt       # d/dt of the low-passed estimate
    s[S_LP_HAT] += a * (tau_hat - s[S_LP_HAT])
    if not held:
        r = s[S_LP_HAT] - s[S_LP_PHYS]
        s[S_RESID] += c[P_RES_A] * (r * r - s[S_RESID])
    # the point uses the centre averaged over lp_s (the robot torque's noise averages
    # out); the interval the instantaneous one
    s[S_CS] += c[P_LP_A] * (centre - s[S_CS])
    cs = s[S_CS]
    # how much the band's centre jitters about its lp_s average (a random perturbation
    # torque), averaged over centre_s: while it does, a transition's torque is not known
    # from the band
    s[S_CVAR] += c[P_CLP_A] * ((centre - cs) ** 2 - s[S_CVAR])
    var_evt = c[P_VAR_EVT] + (centre - clp) ** 2 + s[S_CVAR] + acc * acc
    lo_b = min(cs, centre) + acc - ts
    hi_b = max(cs, centre) + acc + ts
    if held:
        if s[S_IN_HOLD] == 0.0:
            s[S_IN_HOLD] = 1.0
            s[S_SLIP] = 0.0
            _anchor(min(max(s[S_LAST], lo_b), hi_b), clp, thf, tau_hat, c, s)
            ms = c[P_MAX_SLOPE]
            s[S_SLOPE] = min(max(rate, -ms), ms)
        else:
            s[S_T_HOLD] += dt
        if abs(s[S_VF]) > c[P_SURE] * delta:
            # slipping slowly: the friction is that of a slow slip, d (tau_c..tau_s) + tau_v v
            # (while the torques change slowly; else the estimator's value, projected)
            d = 1.0 if s[S_VF] > 0.0 else -1.0
            gate = max(c[P_SLIP_GATE] * ts, c[P_GATE_FLOOR])
            if (centre - cs) ** 2 + s[S_CVAR] + acc * acc <= gate * gate:
                y = cs + acc + d * 0.5 * (ts + c[P_TC]) + c[P_TV] * s[S_VF]
            else:
                y = tau_hat
            y = min(max(y, lo_b), hi_b)
            if s[S_SLIP] == 0.0:
                _event(y, var_evt, clp, thf, tau_hat, c, s, pred)
                s[S_SLIP] = 1.0
            else:
                for m in range(N_HYP):
                    s[S_Y + m] = y
                s[S_YREF] = y
                s[S_C0] = clp
                s[S_H0] = tau_hat
                s[S_TH0] = thf
                s[S_T_HOLD] = 0.0
        else:
            s[S_SLIP] = 0.0
            if abs(thf - s[S_TH0]) > c[P_CREEP]:
                d = 1.0 if thf > s[S_TH0] else -1.0
                _event(cs + acc + d * ts, var_evt, clp, thf, tau_hat, c, s, pred)
            _predict(clp, tau_hat, c, s, pred)
            # the joint stays held: a hypothesis whose torque leaves the band (beyond a
            # margin for the detection's delay) loses weight by the normal likelihood of
            # its excess, tempered so that evidence_s of held samples count as one
            # observation
            k = c[P_KAPPA]
            marg = c[P_MARGIN] * ts
            ve = c[P_VAR_EVT] + c[P_VAR_START]
            for m in range(N_HYP):
                ex = max(lo_b - marg - pred[m], pred[m] - hi_b - marg, 0.0)
                s[S_W + m] *= math.exp(-0.5 * k * ex * ex / ve)
            _normalise(s, c[P_WFLOOR])
            # the point mixes the weights above the floor (the floor only lets a
            # hypothesis come back; a discarded one adds nothing)
            y = 0.0
            wsum = 0.0
            for m in range(N_HYP):
                w = max(s[S_W + m] - c[P_WFLOOR], 0.0)
                y += w * min(max(pred[m], lo_b), hi_b)
                wsum += w
            y = y / wsum if wsum > 0.0 else min(max(pred[H_A], lo_b), hi_b)
            # at rest the estimate does not leave the physically possible band (H) (where
            # the band's centre jitters, under a random perturbation, the averaged one
            # above: the joint may be slipping between the samples read as still)
            gate = max(c[P_SLIP_GATE] * ts, c[P_GATE_FLOOR])
            if (centre - cs) ** 2 + s[S_CVAR] <= gate * gate:
                y = min(max(y, centre + min(acc, 0.0) - ts), centre + max(acc, 0.0) + ts)
        lo = min(centre + acc - half - c[P_ACC_K] * abs(acc), y)
        hi = max(centre + acc + half + c[P_ACC_K] * abs(acc), y)
        s[S_T_REL] = 0.0
    else:
        if s[S_IN_HOLD] != 0.0:
            if s[S_SLIP] == 0.0:
                d = 1.0 if theta_dot > 0.0 else -1.0
                _event(cs + acc + d * ts, var_evt, clp, thf, tau_hat, c, s, pred)
            s[S_IN_HOLD] = 0.0
            s[S_SLIP] = 0.0
            s[S_T_REL] = 0.0
            # the break-away tells the torque; the estimator, blind during the hold, is
            # handed the difference, which decays as it catches up
            # (weighed as two measurements: the estimator's, of the residual variance, and
            # the transition's)
            var_off = c[P_VAR_EVT] + s[S_CVAR] + acc * acc
            s[S_OFFSET] = (s[S_Y + H_A] - tau_hat) * s[S_RESID] / (s[S_RESID] + var_off)
        else:
            s[S_T_REL] += dt
        y = tau_hat
        if c[P_OFFSET_S] > 0.0:
            y += s[S_OFFSET] * math.exp(-s[S_T_REL] / c[P_OFFSET_S])
        fr = 0.5 * (ts - c[P_TC])
        sv = c[P_SE_V] * theta_dot
        decay = half * math.exp(-s[S_T_REL] / c[P_RELEASE]) if c[P_RELEASE] > 0.0 else 0.0
        var = (s[S_RESID] + fr * fr + c[P_SE_C] * c[P_SE_C] + sv * sv + decay * decay)
        w = c[P_Z] * math.sqrt(var)
        lo = y - w
        hi = y + w
    s[S_LAST] = y
    out[0] = y
    out[1] = lo
    out[2] = hi
    out[3] = 1.0 if held else 0.0


_step_c = njit(cache=True)(_step)


@njit(cache=True)
def interval_run(theta, theta_dot, tau_robot, tau_hat, c, s, out_tau, out_lo, out_hi,
                 out_held):
    """The tracker over a frame (compiled); state ``s`` updated in place."""
    buf = np.empty(4)
    pred = np.empty(N_HYP)
    for k in range(theta.size):
        _step_c(theta[k], theta_dot[k], tau_robot[k], tau_hat[k], c, s, buf, pred)
        out_tau[k] = buf[0]
        out_lo[k] = buf[1]
        out_hi[k] = buf[2]
        out_held[k] = buf[3]


def interval_step(theta_rad: float, theta_dot_rad_s: float, tau_robot_nm: float,
                  tau_hat_nm: float, c: np.ndarray, s: np.ndarray
                  ) -> tuple[float, float, float, bool]:
    """The readable reference: one sample, ``(tau, lo, hi, held)``, state ``s`` in place."""
    out = np.empty(4)
    _step(float(theta_rad), float(theta_dot_rad_s), float(tau_robot_nm), float(tau_hat_nm),
          c, s, out, np.empty(N_HYP))
    return float(out[0]), float(out[1]), float(out[2]), bool(out[3])


@dataclass
class IntervalOutput:
    """Per sample: the point estimate, its 95 % interval and the held flag."""

    tau_ankle_nm: np.ndarray
    tau_ankle_lo_nm: np.ndarray
    tau_ankle_hi_nm: np.ndarray
    held: np.ndarray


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
        n = theta.size
        tau, lo, hi, held = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        if self.compiled:
            interval_run(theta, theta_dot, tau_robot, tau_hat, self.c, self.s, tau, lo, hi,
                         held)
        else:
            for k in range(n):
                tau[k], lo[k], hi[k], held[k] = interval_step(
                    theta[k], theta_dot[k], tau_robot[k], tau_hat[k], self.c, self.s)
        return IntervalOutput(tau, lo, hi, held != 0.0)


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
