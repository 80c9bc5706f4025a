"""A small ankle/Anklebot plant for the estimator tests (not the product's simulator).

Integrates eq. 3.6 with the model of :mod:`estimation.model` finely (``substeps``
semi-implicit Euler steps per sample, the robot's torque held over a sample) so
that an estimator given the same profile faces a plant its model matches::

    I theta_dd = tau_robot + tau_ankle - B theta_dot - tau_G(theta) - tau_fric

``friction="model"``: ``tau_fric`` is eq. 3.7 (errata handled) with the net torque on
the joint as the applied torque, the estimators' own model. ``friction="stick-slip"``:
a physical Coulomb + viscous joint without a stick band: moving, ``tau_c sgn(v) +
tau_v v``; a velocity that crosses zero stops at zero, and a joint at rest stays
there until the net torque exceeds ``tau_s``. The robot runs impedance control
(eq. 3.5) on the measured signals.
``tau_ankle = tau_known(t) - k_spring * theta``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from estimation import model

_gravity = njit(cache=True)(model.gravity_torque)
_friction = njit(cache=True)(model.friction_torque)


@njit(cache=True)
def _simulate(c, kv, bv, theta_ref, tau_known_fine, noise, substeps, dt, stick_slip):
    n = kv.size
    inertia, damping, mass, com, fs, fc, fv, delta, k_spring = c
    h = dt / substeps
    th = 0.0
    thd = 0.0
    out = np.empty((n, 5))   # theta_meas, theta_dot_meas, tau_robot_meas, tau_ankle, theta
    for k in range(n):
        th_m = th + noise[k, 0]
        thd_m = thd + noise[k, 1]
        tau_r = kv[k] * (theta_ref[k] - th_m) - bv[k] * thd_m
        out[k, 0] = th_m
        out[k, 1] = thd_m
        out[k, 2] = tau_r + noise[k, 2]
        out[k, 3] = tau_known_fine[k * substeps] - k_spring * th
        out[k, 4] = th
        for j in range(substeps):
            tau_a = tau_known_fine[k * substeps + j] - k_spring * th
            rest = tau_a - _gravity(th, mass, com) - damping * thd
            net = tau_r + rest
            if not stick_slip:
                f = _friction(thd, net, fs, fc, fv, delta)
                thd = thd + h * (net - f) / inertia
            elif thd == 0.0:
                if abs(net) > fs:
                    thd = h * (net - math.copysign(fc, net)) / inertia
            else:
                new = thd + h * (net - math.copysign(fc, thd) - fv * thd) / inertia
                thd = 0.0 if new * thd < 0.0 else new
            th = th + h * thd
    return out


def simulate(profile, duration_s: float, *, kv=30.0, bv=5.0, ref_amplitude_rad=0.174,
             ref_hz=0.25, tau_known=None, k_spring=0.0, noise_std=(0.0, 0.0, 0.0),
             dt_s=5e-4, substeps=20, seed=0, friction="model") -> dict[str, np.ndarray]:
    """Simulate; ``kv``/``bv`` scalars or per-sample arrays, ``tau_known(t)`` vectorized.

    Returns ``t_s, theta_rad, theta_dot_rad_s, tau_robot_nm`` (measured, noisy) and
    ``tau_ankle_nm`` (true, at the sample instants), ``theta_true_rad``.
    """
    n = int(round(duration_s / dt_s))
    t = np.arange(n) * dt_s
    kv = np.broadcast_to(np.asarray(kv, dtype=float), (n,)).copy()
    bv = np.broadcast_to(np.asarray(bv, dtype=float), (n,)).copy()
    ref = ref_amplitude_rad * np.sin(2 * math.pi * ref_hz * t)
    t_fine = np.arange(n * substeps) * (dt_s / substeps)
    known = (np.zeros_like(t_fine) if tau_known is None
             else np.asarray(tau_known(t_fine), dtype=float))
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n, 3)) * np.asarray(noise_std, dtype=float)
    g, f = profile.gravity, profile.friction
    c = np.array([profile.inertia_kg_m2, profile.damping_nm_s_per_rad, g.mass_kg,
                  g.com_distance_m, f.static_nm, f.coulomb_nm, f.viscous_nm_s_per_rad,
                  f.stick_velocity_rad_s, k_spring])
    if friction not in ("model", "stick-slip"):
        raise ValueError(f"friction must be 'model' or 'stick-slip', got {friction!r}")
    out = _simulate(c, kv, bv, ref, known, noise, substeps, dt_s, friction == "stick-slip")
    return {"t_s": t, "theta_rad": out[:, 0], "theta_dot_rad_s": out[:, 1],
            "tau_robot_nm": out[:, 2], "tau_ankle_nm": out[:, 3], "theta_true_rad": out[:, 4]}
