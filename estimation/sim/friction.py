"""The plant's friction: stick-slip with a Stribeck effect (what the real actuator does).

The estimators model the Anklebot's friction with eq. 3.7 (static ``tau_s``, Coulomb
``tau_c``, viscous ``tau_v``, stick band ``delta``). Sec. 3.3.1 observes that at low
speed the real friction departs from that model "because a formulation of the
Stribeck effect was not considered". The simulated plant therefore uses a richer law
than the estimators, so that their modelling error is reproduced::

    sticking (theta_d = 0, |F| <= tau_s):  tau_fric = F                (balances the rest)
    slipping:  tau_fric = sgn(v) * (tau_c + (tau_s - tau_c) * exp(-(|v|/v_s)^2)) + tau_v * v

``F`` is the sum of every other torque on the joint with the velocity at zero. A
sticking joint stays exactly at rest (``theta_d = 0``) until ``|F|`` exceeds
``tau_s``; a slipping joint sticks again when its velocity crosses zero while
``|F| <= tau_s`` (the integrator in :mod:`estimation.sim._kernel` handles the
transitions). ``v_s`` is the Stribeck velocity.

Plain-float functions only, so the numba kernel can compile them.
"""

from __future__ import annotations

import math


def stribeck_slip_torque(v_rad_s: float, direction: float, static_nm: float, coulomb_nm: float,
                         viscous_nm_s_per_rad: float, stribeck_velocity_rad_s: float) -> float:
    """Friction of a slipping joint moving (or starting to move) in ``direction`` (+1/-1).

    Without the viscous part, which the integrator treats implicitly.
    """
    drop = 0.0
    if stribeck_velocity_rad_s > 0.0:
        r = v_rad_s / stribeck_velocity_rad_s
        drop = (static_nm - coulomb_nm) * math.exp(-r * r)
    return direction * (coulomb_nm + drop)


def slip_direction(v_rad_s: float, f_other_nm: float) -> float:
    """The sense (+1/-1) a joint slips in: its velocity's, at rest that of the other torques."""
    if v_rad_s > 0.0:
        return 1.0
    if v_rad_s < 0.0:
        return -1.0
    return 1.0 if f_other_nm >= 0.0 else -1.0


def friction_truth(v_rad_s: float, stuck: bool, f_other_nm: float, static_nm: float,
                   coulomb_nm: float, viscous_nm_s_per_rad: float,
                   stribeck_velocity_rad_s: float) -> float:
    """The friction torque at an instant (positive in the sense of eq. 3.6's left side)."""
    if stuck:
        if f_other_nm > static_nm:
            return static_nm
        if f_other_nm < -static_nm:
            return -static_nm
        return f_other_nm
    d = slip_direction(v_rad_s, f_other_nm)
    return (stribeck_slip_torque(v_rad_s, d, static_nm, coulomb_nm, viscous_nm_s_per_rad,
                                 stribeck_velocity_rad_s) + viscous_nm_s_per_rad * v_rad_s)
