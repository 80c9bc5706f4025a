"""Small plants integrated inside the tests, independent of Talus's simulator.

- :func:`ramp`: eq. 3.8 on eq. 3.7's friction, solved in closed form after breakaway.
- :func:`perturbation`: sec. 3.4.1's closed loop, a linear second-order plant under a
  band-limited random torque, integrated with a fixed-step RK4 (not a ZOH filter, so
  the identification is checked against a different discretisation from the bench's).
"""

from __future__ import annotations

import numpy as np
from scipy import signal


def ramp(*, m=10.0, inertia=0.0281, static=3.88, coulomb=3.76, viscous=0.61,
         duration_s=1.6, fs_hz=2000.0, velocity_noise=0.005, offset_nm=0.0, seed=0):
    """``(t, theta, theta_dot, tau_robot)`` of an open-loop ramp ``tau = m t + offset``."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * fs_hz))) / fs_hz
    sgn = np.sign(m)
    mm = abs(m)
    T = inertia / viscous
    t_b = (static - sgn * offset_nm) / mm
    u = np.clip(t - t_b, 0.0, None)
    v_b = (mm * t_b + sgn * offset_nm - coulomb) / viscous - inertia * mm / viscous**2
    v = mm / viscous * u + v_b * (1.0 - np.exp(-u / T))
    theta = 0.5 * mm / viscous * u**2 + v_b * (u - T * (1.0 - np.exp(-u / T)))
    v = sgn * np.where(t > t_b, v, 0.0) + velocity_noise * rng.standard_normal(t.size)
    theta = sgn * np.where(t > t_b, theta, 0.0)
    return t, theta, v, m * t + offset_nm


def perturbation(*, inertia=0.04, damping=1.992, stiffness=29.78, kv=5.0, bv=0.0,
                 amplitude_nm=7.7, bandwidth_hz=100.0, duration_s=60.0, fs_hz=2000.0,
                 theta_noise=1.5e-4, torque_noise=0.0, seed=0):
    """``(t, theta, theta_dot, tau_robot, tau_perturbation)`` of the identification run."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    dt = 1.0 / fs_hz
    b, a = signal.butter(4, bandwidth_hz, fs=fs_hz)
    pert = signal.lfilter(b, a, rng.standard_normal(n))
    pert *= amplitude_nm / np.abs(pert).max()
    # I x'' + B x' + K x = u, u = pert + K_v (0 - theta_measured) - B_v x', RK4 with the
    # torque held over a step (the controller sees the noisy angle, as a robot does)
    noise = theta_noise * rng.standard_normal(n)
    x = np.zeros(n)
    v = np.zeros(n)
    u = np.zeros(n)
    xi = vi = 0.0

    def acc(x_, v_, u_):
        return (u_ - damping * v_ - stiffness * x_) / inertia

    for k in range(n):
        x[k], v[k] = xi, vi
        uk = pert[k] - kv * (xi + noise[k]) - bv * vi
        u[k] = uk
        k1x, k1v = vi, acc(xi, vi, uk)
        k2x, k2v = vi + 0.5 * dt * k1v, acc(xi + 0.5 * dt * k1x, vi + 0.5 * dt * k1v, uk)
        k3x, k3v = vi + 0.5 * dt * k2v, acc(xi + 0.5 * dt * k2x, vi + 0.5 * dt * k2v, uk)
        k4x, k4v = vi + dt * k3v, acc(xi + dt * k3x, vi + dt * k3v, uk)
        xi += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        vi += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    tau_robot = u + torque_noise * rng.standard_normal(n)
    return np.arange(n) * dt, x + noise, v, tau_robot, pert
