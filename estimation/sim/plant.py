"""The simulated Anklebot plant: parameters, the two set-ups of the thesis, the nominal profile.

Equation of motion integrated by :mod:`estimation.sim._kernel` (eq. 3.6 / 4.3, docs/design.md
signs, theta > 0 dorsiflexion)::

    I*theta_dd + B*theta_d + tau_G(theta) + tau_fric = tau_robot + tau_ext + tau_stop

- ``tau_robot``: impedance control (eq. 3.5, ``K_v (theta_ref - theta_m) - B_v theta_d_m``
  on the *measured* angle and velocity) plus any open-loop torque (ramp, perturbation),
  saturated at +/-23 N m (sec. 3.1), held over the 0.5 ms control period.
- ``tau_ext``: the mock-up spring read by the load cell (eq. 4.1-4.3), ``-K_s theta``,
  or the subject's ankle torque (:mod:`estimation.sim.subject`).
- ``tau_G = l M g cos(theta)`` (eq. 3.15), ``tau_fric``: :mod:`estimation.sim.friction`.
- ``tau_stop``: one-sided spring-damper hard stops at 25 deg dorsiflexion and 45 deg
  plantarflexion (sec. 3.1).

Set-ups (:func:`mockup_plant`, :func:`actuator_plant`):

- ``mockup``: mock-up + Anklebot of chapter 4 (I 0.0281, B 0.761, foot-plate gravity
  0.272 kg at 0.047 m, thesis friction). The spring stiffness is a parameter, default
  **20 N m/rad**: the thesis's frequency fit gives 1.2 N m/rad (sec. 4.1), but a 1.2 N m/rad
  spring deflected 0.1 rad makes 0.12 N m, far below the several N m of load-cell torque
  in fig. 16 and the RMSE of Table 3; the independent reference recordings use
  20 N m/rad, and so do we (``--spring-stiffness`` changes it).
- ``actuator``: the actuator on its own for the friction ramp of eq. 3.8 (I 0.0281, no
  other damping, no gravity, no spring, no hard stops): the ramp of fig. 7 reaches
  velocities of several rad/s, which the 70 deg range of motion could not hold for long,
  so the thesis's ramp cannot have been run against the stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from estimation import loadcell
from estimation.model import (
    DORSIFLEXION_LIMIT_RAD,
    FOOT_PLATE_COM_M,
    FOOT_PLATE_MASS_KG,
    MAX_TORQUE_NM,
    PLANTARFLEXION_LIMIT_RAD,
)
from estimation.profile import MOCKUP_PROFILE, NO_FRICTION, FrictionParams, GravityParams, Profile

#: Rotary encoder resolution (sec. 3.1): 0.00878 deg.
ENCODER_RESOLUTION_RAD = math.radians(0.00878)
#: Thesis friction (eq. 3.9-3.11), that of the mock-up profile.
THESIS_FRICTION: FrictionParams = MOCKUP_PROFILE.friction
#: Default mock-up spring (see the module docstring).
MOCKUP_SPRING_NM_PER_RAD = 20.0
#: Load cell (eq. 4.1-4.2): F = gain * V + offset, tau = F * d (estimation.loadcell).
LOAD_CELL_GAIN_N_PER_V = loadcell.GAIN_N_PER_V
LOAD_CELL_OFFSET_N = loadcell.OFFSET_N
LOAD_CELL_LEVER_M = loadcell.LEVER_ARM_M


@dataclass(frozen=True)
class PlantParams:
    """Everything the integrator needs besides the subject and the protocol."""

    inertia_kg_m2: float
    damping_nm_s_per_rad: float
    gravity_mass_kg: float
    gravity_com_m: float
    friction: FrictionParams = THESIS_FRICTION
    #: Velocity of the Stribeck drop from static to Coulomb friction (plant only).
    stribeck_velocity_rad_s: float = 0.02
    #: Static and Coulomb friction this share stronger in dorsiflexion and weaker in
    #: plantarflexion (plant only: a wear the thesis's one-way ramp cannot see).
    friction_asymmetry: float = 0.0
    #: Mock-up spring stiffness (0: no spring); for a subject the ankle replaces it.
    spring_stiffness_nm_per_rad: float = 0.0
    max_torque_nm: float = MAX_TORQUE_NM
    hard_stops: bool = True
    dorsiflexion_limit_rad: float = DORSIFLEXION_LIMIT_RAD
    plantarflexion_limit_rad: float = PLANTARFLEXION_LIMIT_RAD
    stop_stiffness_nm_per_rad: float = 5000.0
    stop_damping_nm_s_per_rad: float = 20.0
    encoder_resolution_rad: float = ENCODER_RESOLUTION_RAD
    #: Cut-off of the 2nd-order Butterworth filter on the differentiated angle.
    velocity_cutoff_hz: float = 50.0
    torque_noise_nm: float = 0.05
    load_cell_noise_v: float = 0.002
    #: Integration substeps per 0.5 ms sample (40: 20 kHz).
    substeps: int = 40
    initial_theta_rad: float = 0.0
    initial_theta_dot_rad_s: float = 0.0
    setup: str = "mockup"

    def with_friction(self, enabled: bool = True, scale: float = 1.0) -> PlantParams:
        """Friction off, or scaled (static, Coulomb and viscous alike)."""
        if not enabled:
            return replace(self, friction=NO_FRICTION)
        if scale == 1.0:
            return self
        if not (math.isfinite(scale) and scale >= 0.0):
            raise ValueError(f"friction scale must be >= 0, got {scale!r}")
        f = self.friction
        return replace(self, friction=FrictionParams(
            f.static_nm * scale, f.coulomb_nm * scale, f.viscous_nm_s_per_rad * scale,
            f.stick_velocity_rad_s))

    @property
    def has_friction(self) -> bool:
        f = self.friction
        return f.static_nm > 0.0 or f.coulomb_nm > 0.0 or f.viscous_nm_s_per_rad > 0.0

    def profile(self, stiffness_nm_per_rad: float = 0.0, note: str = "") -> Profile:
        """The estimator profile (docs/design.md) that matches this plant's own parameters."""
        return Profile(
            inertia_kg_m2=self.inertia_kg_m2,
            damping_nm_s_per_rad=self.damping_nm_s_per_rad,
            gravity=GravityParams(self.gravity_mass_kg, self.gravity_com_m),
            friction=self.friction if self.has_friction else NO_FRICTION,
            stiffness_nm_per_rad=stiffness_nm_per_rad,
            provenance={"source": "talus simulate (nominal plant)", "setup": self.setup,
                        **({"note": note} if note else {})},
        )


def mockup_plant(spring_stiffness_nm_per_rad: float = MOCKUP_SPRING_NM_PER_RAD) -> PlantParams:
    """Mock-up + Anklebot of chapter 4 (sec. 4.1, fig. 15)."""
    return PlantParams(inertia_kg_m2=MOCKUP_PROFILE.inertia_kg_m2,
                       damping_nm_s_per_rad=MOCKUP_PROFILE.damping_nm_s_per_rad,
                       gravity_mass_kg=FOOT_PLATE_MASS_KG, gravity_com_m=FOOT_PLATE_COM_M,
                       spring_stiffness_nm_per_rad=spring_stiffness_nm_per_rad, setup="mockup")


def actuator_plant() -> PlantParams:
    """The actuator alone, for the friction ramp (see the module docstring)."""
    return PlantParams(inertia_kg_m2=MOCKUP_PROFILE.inertia_kg_m2, damping_nm_s_per_rad=0.0,
                       gravity_mass_kg=0.0,
                       gravity_com_m=0.0, hard_stops=False, setup="actuator")


def load_cell_volts(tau_ext_nm, lever_m: float = LOAD_CELL_LEVER_M):
    """Eq. 4.1-4.2 inverted: the load-cell voltage that reads ``tau_ext``."""
    return loadcell.load_cell_volts(tau_ext_nm, lever_arm_m=lever_m)


def load_cell_torque_nm(volts, lever_m: float = LOAD_CELL_LEVER_M):
    """Eq. 4.2 then 4.1: ``tau_ext = (48.577 V - 97.487) * 0.15``."""
    return loadcell.load_cell_torque_nm(volts, lever_arm_m=lever_m)
