"""The daily robot check: the robot's own friction, both ways, and its gravity torque.

Run before the patient is strapped in (the bare foot-plate, protocol ``robot-check`` of
:mod:`estimation.sim.protocols`), it measures what every subject's profile takes from the
robot and what drifts with temperature, grease and wear:

- **a friction ramp each way** (eq. 3.8, ``tau_robot = m t`` open loop, and its mirror):
  static, Coulomb and viscous friction in dorsiflexion and in plantarflexion, by
  :func:`estimation.identify.friction.identify_friction` with the foot-plate's gravity and
  the robot's damping as known torques (the thesis's ramp ran one way only, so a friction
  stronger one way than the other could not be seen);
- **a gravity sweep**: a slow sine over most of the range. Where the joint slips
  (``|theta_d|`` above twice the stick velocity), ``tau_robot - I theta_dd - B theta_d =
  l M g cos(theta) + tau_c,d + tau_v theta_d`` is fitted by least squares: over a range of
  ``cos theta`` from 0.8 to 1 the gravity torque and a friction stronger one way are told
  apart (a session's few degrees cannot, see :mod:`estimation.profile_check`).

:func:`robot_check` returns a :class:`RobotCheck`: the friction each way with its standard
errors, the gravity torque ``l M g`` with its own, and (given the last check) the
differences. ``friction_dict`` is the profile's ``friction`` object (the two ways' mean,
with the asymmetry kept in ``by_direction``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.errors import IdentificationError
from estimation.identify.friction import identify_friction
from estimation.model import G_M_S2, gravity_torque_nm
from estimation.profile import Profile

#: The phases of the protocol this module reads.
RAMP_PHASES = ("ramp-up", "ramp-down")
SWEEP_PHASE = "sweep"
#: Sweep samples averaged into one (the fit's residuals are correlated over about this).
SWEEP_BLOCK = 40


@dataclass
class DirectionFriction:
    """Friction one way (``+`` dorsiflexion, ``-`` plantarflexion) with standard errors."""

    static_nm: float
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    static_se_nm: float
    coulomb_se_nm: float
    viscous_se_nm_s_per_rad: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class RobotCheck:
    """The robot's friction each way, its gravity torque, and the change from the last."""

    friction: dict[str, DirectionFriction]
    gravity_torque_nm: float
    gravity_torque_se_nm: float
    sweep_coulomb_nm: dict[str, float]
    stick_velocity_rad_s: float
    difference: dict[str, float] = field(default_factory=dict)

    def friction_dict(self) -> dict[str, Any]:
        """The profile's ``friction`` object: the two ways' mean."""
        p, n = self.friction["+"], self.friction["-"]
        return {"static_nm": 0.5 * (p.static_nm + n.static_nm),
                "coulomb_nm": 0.5 * (p.coulomb_nm + n.coulomb_nm),
                "viscous_nm_s_per_rad": 0.5 * (p.viscous_nm_s_per_rad
                                               + n.viscous_nm_s_per_rad),
                "stick_velocity_rad_s": self.stick_velocity_rad_s}

    def uncertainties(self) -> dict[str, float]:
        """Standard errors under the profile's field names (the mean's, and the half
        difference of the two ways where that is larger: an asymmetry the mean hides)."""
        p, n = self.friction["+"], self.friction["-"]
        out = {}
        for key, a, b, sa, sb in (
                ("friction.static_nm", p.static_nm, n.static_nm, p.static_se_nm,
                 n.static_se_nm),
                ("friction.coulomb_nm", p.coulomb_nm, n.coulomb_nm, p.coulomb_se_nm,
                 n.coulomb_se_nm),
                ("friction.viscous_nm_s_per_rad", p.viscous_nm_s_per_rad,
                 n.viscous_nm_s_per_rad, p.viscous_se_nm_s_per_rad,
                 n.viscous_se_nm_s_per_rad)):
            out[key] = max(0.5 * math.hypot(sa, sb), 0.5 * abs(a - b))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"friction": {k: v.to_dict() for k, v in self.friction.items()},
                "friction_mean": self.friction_dict(),
                "uncertainties": self.uncertainties(),
                "gravity_torque_nm": self.gravity_torque_nm,
                "gravity_torque_se_nm": self.gravity_torque_se_nm,
                "sweep_coulomb_nm": self.sweep_coulomb_nm,
                "difference": self.difference}


#: A ramp is read until the joint has travelled this far (rad): short of the far stop, which
#: would stop it and end the velocity line.
RAMP_TRAVEL_RAD = 0.85


def _ramp(t, theta, w, tau, profile: Profile) -> DirectionFriction:
    far = np.flatnonzero(np.abs(theta - theta[0]) > RAMP_TRAVEL_RAD)
    if far.size:
        t, theta, w, tau = (a[:far[0]] for a in (t, theta, w, tau))
    # the robot's damping B and the viscous friction are one term of the ramp's equation
    # (``(B + tau_v) theta_d``): fitted together, B taken off after, so the transient's
    # time constant the fit waits out is the true ``I / (B + tau_v)``, not ``I / tau_v``
    # (ten times longer on a robot with a tenth of the thesis's friction)
    other = gravity_torque_nm(theta, profile.gravity)
    fit = identify_friction(t, theta, w, tau, inertia_kg_m2=profile.inertia_kg_m2,
                            inertia_source="profile", tau_other_nm=other,
                            stick_velocity_rad_s=profile.friction.stick_velocity_rad_s,
                            breakaway="onset")
    viscous = fit.viscous_nm_s_per_rad - profile.damping_nm_s_per_rad
    if not viscous > 0.0:
        raise IdentificationError(f"the ramp's viscous term {fit.viscous_nm_s_per_rad:.3g} "
                                  f"N m s/rad is not above the robot's damping "
                                  f"{profile.damping_nm_s_per_rad:.3g}: no viscous friction "
                                  "left")
    return DirectionFriction(fit.static_nm, fit.coulomb_nm, viscous,
                             fit.static_se_nm, fit.coulomb_se_nm, fit.viscous_se_nm_s_per_rad)


def _sweep(theta, w, tau, profile: Profile, dt_s: float) -> tuple[float, float, dict]:
    """``l M g`` and its standard error, and the sweep's Coulomb level each way."""
    # the velocity's derivative over 10 ms averages (the inertial torque is small here)
    k = 20
    kern = np.ones(k) / k
    ws = np.convolve(w, kern, mode="same")
    acc = np.gradient(ws, dt_s)
    delta = profile.friction.stick_velocity_rad_s
    m = np.abs(ws) > 2.0 * delta
    m[:k] = m[-k:] = False
    if m.sum() < 10 * SWEEP_BLOCK:
        raise IdentificationError("the gravity sweep never slips: too few moving samples "
                                  f"({int(m.sum())}); is this the robot check's sweep?")
    y = tau - profile.inertia_kg_m2 * acc - profile.damping_nm_s_per_rad * w
    X = np.column_stack([np.cos(theta), (ws > 0).astype(float), (ws < 0).astype(float), w])
    X, y = X[m], y[m]
    # blocks of consecutive samples: their residuals are nearly independent
    nb = X.shape[0] // SWEEP_BLOCK
    Xb = X[:nb * SWEEP_BLOCK].reshape(nb, SWEEP_BLOCK, -1).mean(axis=1)
    yb = y[:nb * SWEEP_BLOCK].reshape(nb, SWEEP_BLOCK).mean(axis=1)
    coef, *_ = np.linalg.lstsq(Xb, yb, rcond=None)
    r = yb - Xb @ coef
    s2 = float(r @ r) / max(nb - Xb.shape[1], 1)
    cov = s2 * np.linalg.inv(Xb.T @ Xb)
    return (float(coef[0]), float(math.sqrt(cov[0, 0])),
            {"+": float(coef[1]), "-": float(-coef[2])})


def robot_check(t_s, theta_rad, theta_dot_rad_s, tau_robot_nm, phase, profile: Profile,
                last: dict[str, Any] | None = None) -> RobotCheck:
    """The robot check of a recording of the ``robot-check`` protocol (``phase`` names the
    ramps and the sweep); ``profile`` gives the robot's inertia, damping and stick velocity
    (and the foot-plate's gravity for the ramps); ``last``, a previous
    :meth:`RobotCheck.to_dict`, gives the differences."""
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    w = np.asarray(theta_dot_rad_s, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    if phase is None:
        raise IdentificationError("the robot check needs the recording's phase column "
                                  f"({', '.join(RAMP_PHASES)}, {SWEEP_PHASE})")
    ph = np.asarray(phase).astype(str)
    friction = {}
    for label, way in zip(RAMP_PHASES, ("+", "-"), strict=True):
        sel = ph == label
        if sel.sum() < 100:
            raise IdentificationError(f"no {label!r} phase in the recording")
        try:
            friction[way] = _ramp(t[sel], theta[sel], w[sel], tau[sel], profile)
        except IdentificationError as exc:
            raise IdentificationError(f"{label}: {exc}") from None
    sel = ph == SWEEP_PHASE
    if sel.sum() < 100:
        raise IdentificationError(f"no {SWEEP_PHASE!r} phase in the recording")
    dt = float(np.median(np.diff(t)))
    mgl, mgl_se, coulomb = _sweep(theta[sel], w[sel], tau[sel], profile, dt)
    out = RobotCheck(friction, mgl, mgl_se, coulomb, profile.friction.stick_velocity_rad_s)
    if last:
        out.difference = differences(out.to_dict(), last)
    return out


def differences(now: dict[str, Any], last: dict[str, Any]) -> dict[str, float]:
    """What changed since the last check: each way's static and Coulomb friction, the
    gravity torque (now minus then)."""
    diff = {}
    for way in ("+", "-"):
        for key in ("static_nm", "coulomb_nm", "viscous_nm_s_per_rad"):
            a = now["friction"][way][key]
            b = last.get("friction", {}).get(way, {}).get(key)
            if isinstance(b, (int, float)):
                diff[f"friction{way}.{key}"] = a - b
    b = last.get("gravity_torque_nm")
    if isinstance(b, (int, float)):
        diff["gravity_torque_nm"] = now["gravity_torque_nm"] - b
    return diff


def gravity_of(profile: Profile) -> float:
    """The profile's gravity torque amplitude ``l M g``."""
    return profile.gravity.com_distance_m * profile.gravity.mass_kg * G_M_S2


#: The robot the check assumes when none is given: the thesis's Anklebot with its foot-plate
#: (no spring, no foot), the robot-check protocol's plant.
def default_robot_profile() -> Profile:
    """The Anklebot and its bare foot-plate (inertia, damping, gravity, stick velocity)."""
    from estimation.profile import MOCKUP_PROFILE
    return MOCKUP_PROFILE.with_changes(stiffness_nm_per_rad=0.0)


#: The simulated robots the check is made for: friction this many times the thesis's (a
#: weaker one never breaks the velocity line out of its transient within the ramp, a stronger
#: one breaks away too late), and at most this much stronger one way.
SIMULATED_FRICTION_SCALE = (0.75, 1.5)
SIMULATED_ASYMMETRY = 0.25


def simulate_robot_check(seed: int = 0, friction_scale: float = 1.0,
                         friction_asymmetry: float = 0.0):
    """The robot-check protocol on the simulated robot (a friction ``friction_scale`` times
    the thesis's, ``friction_asymmetry`` stronger in dorsiflexion): its columns, profile
    and plant (:class:`estimation.sim.simulation.SimResult`)."""
    from dataclasses import replace

    from estimation.sim import run_protocol
    from estimation.sim.protocols import load_protocol
    from estimation.sim.simulation import plant_for
    lo, hi = SIMULATED_FRICTION_SCALE
    if not (math.isfinite(friction_scale) and lo <= friction_scale <= hi):
        raise IdentificationError(f"friction_scale must be in [{lo:g}, {hi:g}] (where the "
                                  f"check's ramps break the joint and read its friction "
                                  f"within 5 %), got {friction_scale!r}")
    if not (math.isfinite(friction_asymmetry)
            and abs(friction_asymmetry) <= SIMULATED_ASYMMETRY):
        raise IdentificationError(f"friction_asymmetry must be within "
                                  f"+/-{SIMULATED_ASYMMETRY:g}, got {friction_asymmetry!r}")
    proto = load_protocol("robot-check")
    plant = replace(plant_for(proto, None, proto.spring_stiffness_nm_per_rad)
                    .with_friction(True, friction_scale), friction_asymmetry=friction_asymmetry)
    return run_protocol(proto, seed=seed, plant=plant)
