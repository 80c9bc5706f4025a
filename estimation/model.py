"""The ankle/Anklebot model of the thesis, chapter 3, in the sign convention of docs/design.md.

theta > 0 is dorsiflexion and every torque is positive in the same sense::

    I*theta_dd + B*theta_d + tau_G(theta) + tau_fric(theta_d) = tau_robot + tau_ankle     (3.6)

Gravity (eq. 3.15)::

    tau_G(theta) = l * M * g * cos(theta),    d tau_G / d theta = -l * M * g * sin(theta)

Anthropometrics (eq. 3.16, Table 1)::

    m_foot = 0.0145 * m_body,  x_foot = 0.5 * l_foot
    M = m_fp + m_foot,  l = (m_fp * x_fp + m_foot * x_foot) / M

Table 1 prints l = 0.0505 m; eq. 3.16 with its own inputs gives 0.1093 m, which is
what :func:`anthropometric_gravity` returns (docs/errata.md).

Friction (eq. 3.7), with the errata of docs/errata.md handled::

    |theta_d| <= delta and |tau_app| <  tau_s :  tau_fric = tau_app           (sticking: balances)
    |theta_d| <= delta and |tau_app| >= tau_s :  tau_fric = tau_c * sgn(tau_app)  (breakaway)
    otherwise                                 :  tau_fric = tau_c * sgn(theta_d) + tau_v * theta_d

The thesis compares ``theta_d <= delta`` without an absolute value (which would make
every negative velocity "sticking") and returns the constant ``tau_s`` while sticking
(which would push a joint at rest); a sticking joint's friction instead balances the
applied torque up to ``tau_s``. At breakaway inside the stick band the velocity's sign
is noise, so the Coulomb term takes the sign of the applied torque that breaks the
joint loose. ``tau_app`` is the torque the friction resists: for the estimators by
default the net torque on the joint (``tau_robot + tau_ankle_hat - tau_G - B theta_dot``,
``friction_load=net``), or, as in the thesis, the robot's torque ``tau_robot``
(``friction_load=robot``); see :mod:`estimation.kalman`.

Impedance control (eq. 3.5, with the sign that eq. 3.13 implies)::

    tau_robot = K_v * (theta_ref - theta) - B_v * theta_d

The scalar functions below use only ``math`` and floats so that compiled kernels can
wrap them (``numba.njit(gravity_torque)``) and stay one source of truth with the
readable reference code.
"""

from __future__ import annotations

import math

import numpy as np

from estimation.profile import FrictionParams, GravityParams

#: Standard gravity, m/s^2.
G_M_S2 = 9.81

#: Anthropometric ratios of sec. 3.4.2.
FOOT_MASS_FRACTION = 0.0145
FOOT_COM_FRACTION = 0.5
#: The thesis's foot-plate (sec. 3.4.2).
FOOT_PLATE_MASS_KG = 0.272
FOOT_PLATE_COM_M = 0.047

#: Anklebot limits (sec. 3.1).
DORSIFLEXION_LIMIT_RAD = math.radians(25.0)
PLANTARFLEXION_LIMIT_RAD = math.radians(45.0)
MAX_TORQUE_NM = 23.0
#: Thesis sample time (sec. 4.2.2).
SAMPLE_TIME_S = 0.0005


# --- scalar kernels (plain floats; numba-compatible) -------------------------------------

def gravity_torque(theta_rad: float, mass_kg: float, com_distance_m: float) -> float:
    """Eq. 3.15: ``tau_G = l M g cos(theta)``."""
    return com_distance_m * mass_kg * G_M_S2 * math.cos(theta_rad)


def gravity_torque_slope(theta_rad: float, mass_kg: float, com_distance_m: float) -> float:
    """``d tau_G / d theta = -l M g sin(theta)`` (eq. 4.7 uses its negative over I)."""
    return -com_distance_m * mass_kg * G_M_S2 * math.sin(theta_rad)


def friction_torque(theta_dot_rad_s: float, tau_applied_nm: float, static_nm: float,
                    coulomb_nm: float, viscous_nm_s_per_rad: float,
                    stick_velocity_rad_s: float) -> float:
    """Eq. 3.7 with the errata handled (see the module docstring)."""
    if abs(theta_dot_rad_s) <= stick_velocity_rad_s:
        if abs(tau_applied_nm) < static_nm:
            return tau_applied_nm
        if tau_applied_nm > 0.0:
            return coulomb_nm
        return -coulomb_nm
    if theta_dot_rad_s > 0.0:
        return coulomb_nm + viscous_nm_s_per_rad * theta_dot_rad_s
    return -coulomb_nm + viscous_nm_s_per_rad * theta_dot_rad_s


def impedance_torque(theta_ref_rad: float, theta_rad: float, theta_dot_rad_s: float,
                     kv_nm_per_rad: float, bv_nm_s_per_rad: float) -> float:
    """Eq. 3.5 (sign as eq. 3.13 implies): ``K_v (theta_ref - theta) - B_v theta_d``."""
    return kv_nm_per_rad * (theta_ref_rad - theta_rad) - bv_nm_s_per_rad * theta_dot_rad_s


# --- array forms -------------------------------------------------------------------------

def gravity_torque_nm(theta_rad: np.ndarray | float, gravity: GravityParams) -> np.ndarray:
    """Eq. 3.15 over an array of angles."""
    return gravity.com_distance_m * gravity.mass_kg * G_M_S2 * np.cos(theta_rad)


def friction_torque_nm(theta_dot_rad_s: np.ndarray | float, tau_applied_nm: np.ndarray | float,
                       friction: FrictionParams) -> np.ndarray:
    """Eq. 3.7 (errata handled) over arrays; same numbers as :func:`friction_torque`."""
    v = np.asarray(theta_dot_rad_s, dtype=float)
    u = np.broadcast_to(np.asarray(tau_applied_nm, dtype=float), v.shape)
    slow = np.abs(v) <= friction.stick_velocity_rad_s
    stuck = slow & (np.abs(u) < friction.static_nm)
    breakaway = friction.coulomb_nm * np.sign(u)
    moving = friction.coulomb_nm * np.sign(v) + friction.viscous_nm_s_per_rad * v
    return np.where(stuck, u, np.where(slow, breakaway, moving))


def impedance_torque_nm(theta_ref_rad, theta_rad, theta_dot_rad_s, kv_nm_per_rad,
                        bv_nm_s_per_rad) -> np.ndarray:
    """Eq. 3.5 over arrays."""
    return (np.asarray(kv_nm_per_rad) * (np.asarray(theta_ref_rad) - np.asarray(theta_rad))
            - np.asarray(bv_nm_s_per_rad) * np.asarray(theta_dot_rad_s))


def anthropometric_gravity(body_mass_kg: float, foot_length_m: float,
                           plate_mass_kg: float = FOOT_PLATE_MASS_KG,
                           plate_com_m: float = FOOT_PLATE_COM_M) -> dict[str, float]:
    """Eq. 3.16 with Table 1's ratios: foot mass and CoM combined with the foot-plate.

    Returns ``m_foot_kg, x_foot_m, mass_kg (M), com_distance_m (l)``; for 68 kg and
    0.253 m: 0.986 kg, 0.1265 m, 1.258 kg and 0.1093 m (Table 1 misprints l).
    """
    if not (math.isfinite(body_mass_kg) and 0.0 < body_mass_kg <= 400.0):
        raise ValueError(f"body_mass_kg must be in (0, 400], got {body_mass_kg!r}")
    if not (math.isfinite(foot_length_m) and 0.0 < foot_length_m <= 0.5):
        raise ValueError(f"foot_length_m must be in (0, 0.5], got {foot_length_m!r}")
    m_foot = FOOT_MASS_FRACTION * body_mass_kg
    x_foot = FOOT_COM_FRACTION * foot_length_m
    mass = plate_mass_kg + m_foot
    com = (plate_mass_kg * plate_com_m + m_foot * x_foot) / mass
    return {"m_foot_kg": m_foot, "x_foot_m": x_foot, "mass_kg": mass, "com_distance_m": com}


def passive_active_split(tau_ankle_nm: np.ndarray, theta_rad: np.ndarray,
                         stiffness_nm_per_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """docs/design.md: passive = ``-K_ankle * theta`` (damping sits inside B), active = the rest."""
    tau_passive = -stiffness_nm_per_rad * np.asarray(theta_rad, dtype=float)
    return tau_passive, np.asarray(tau_ankle_nm, dtype=float) - tau_passive


def passive_active_bands(tau_ankle_nm, tau_ankle_lo_nm, tau_ankle_hi_nm, theta_rad,
                         stiffness_nm_per_rad: float, stiffness_se_nm_per_rad: float,
                         z: float = 1.959963984540054) -> dict[str, np.ndarray]:
    """The split of :func:`passive_active_split` with 95 % bands::

        passive = -K theta,             half_p = z se_K |theta|
        active  = tau - passive
        active_lo = active - hypot(tau - lo, half_p),  active_hi = active + hypot(hi - tau, half_p)

    ``K`` and ``se_K`` may be per-sample arrays (a tracked stiffness,
    :mod:`estimation.identify.tracked_split`). The passive part carries ``se_K``; the active part
    carries both that and the ankle torque's interval ``[lo, hi]`` (taken as independent,
    so the half-widths add in quadrature). Keys: ``tau_passive_nm``, ``tau_passive_lo_nm``,
    ``tau_passive_hi_nm``, ``tau_active_nm``, ``tau_active_lo_nm``, ``tau_active_hi_nm``.
    """
    tau = np.asarray(tau_ankle_nm, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    passive, active = passive_active_split(tau, theta, stiffness_nm_per_rad)
    half_p = z * np.abs(np.asarray(stiffness_se_nm_per_rad, dtype=float)) * np.abs(theta)
    lo = np.asarray(tau_ankle_lo_nm, dtype=float)
    hi = np.asarray(tau_ankle_hi_nm, dtype=float)
    return {"tau_passive_nm": passive, "tau_passive_lo_nm": passive - half_p,
            "tau_passive_hi_nm": passive + half_p, "tau_active_nm": active,
            "tau_active_lo_nm": active - np.hypot(tau - lo, half_p),
            "tau_active_hi_nm": active + np.hypot(hi - tau, half_p)}
