"""A closed-loop ankle + Anklebot with Karnopp friction, integrated here (not Talus's simulator).

``I x'' + B x' + K x + tau_fric = u``, ``u = pert + K_v (ref - x_m) - B_v v_m`` saturated at
23 N m and held over the 0.5 ms sample, ``x_m`` the angle plus white noise, ``v_m`` its
backward difference through a first-order 50 Hz low-pass; friction as eq. 3.7 with
no Stribeck term (stuck while ``|u - K x| <= tau_s``). Semi-implicit Euler, ``nsub``
substeps per sample. ``K`` may step by ``k_scale`` at ``k_step_at_s`` (a change of the
ankle's impedance during therapy).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import signal

THESIS_FRICTION = (3.88, 3.76, 0.61)
CASE_STUDY = {"inertia_kg_m2": 0.04, "damping_nm_s_per_rad": 1.992,
              "stiffness_nm_per_rad": 29.78}


@numba.njit(cache=True)
def _run(pert, ref, noise, I, B, K, kv, bv, ts, tc, tv, dt, nsub, k_step, k_scale, tau_max):
    n = pert.size
    th = np.zeros(n)
    v = np.zeros(n)
    tau = np.zeros(n)
    x = 0.0
    w = 0.0
    stuck = True
    h = dt / nsub
    prev = 0.0
    vm = 0.0
    alpha = 1.0 - math.exp(-2.0 * math.pi * 50.0 * dt)
    damp = 1.0 + h * (B + tv) / I
    for k in range(n):
        kk = K * (k_scale if k >= k_step else 1.0)
        xm = x + noise[k]
        if k > 0:
            vm += alpha * ((xm - prev) / dt - vm)
        prev = xm
        u = pert[k] + kv * (ref[k] - xm) - bv * vm
        u = min(max(u, -tau_max), tau_max)
        th[k] = x
        v[k] = w
        tau[k] = u
        for _ in range(nsub):
            f = u - kk * x
            if stuck:
                if abs(f) <= ts:
                    continue
                stuck = False
                d = 1.0 if f > 0 else -1.0
                w = (w + h / I * (f - d * tc)) / damp
            else:
                d = 1.0 if w > 0 else -1.0
                wn = (w + h / I * (f - d * tc)) / damp
                if wn * d <= 0.0 and abs(f) <= ts:
                    wn = 0.0
                    stuck = True
                w = wn
            x += h * w
    return th, v, tau


def run(*, inertia=0.04, damping=1.992, stiffness=29.78, kv=5.0, bv=0.0,
        friction=THESIS_FRICTION, scale=1.0, amplitude_nm=20.0, bandwidth_hz=100.0,
        ref_amplitude_rad=0.0, ref_frequency_hz=0.25, duration_s=60.0, fs_hz=2000.0,
        theta_noise=1.5e-4, torque_noise=0.05, k_step_at_s=None, k_scale=1.0, seed=0,
        nsub=10):
    """A run as recording columns plus ``theta_dot_true_rad_s`` and ``tau_perturbation_nm``."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    dt = 1.0 / fs_hz
    t = np.arange(n) * dt
    pert = np.zeros(n)
    if amplitude_nm > 0:
        b, a = signal.butter(4, bandwidth_hz, fs=fs_hz)
        pert = signal.lfilter(b, a, rng.standard_normal(n))
        pert *= amplitude_nm / np.abs(pert).max()
    ref = ref_amplitude_rad * np.sin(2 * np.pi * ref_frequency_hz * t)
    noise = theta_noise * rng.standard_normal(n)
    ts, tc, tv = (scale * f for f in friction)
    k_step = n + 1 if k_step_at_s is None else int(round(k_step_at_s * fs_hz))
    th, v, tau = _run(pert, ref, noise, inertia, damping, stiffness, kv, bv, ts, tc, tv, dt,
                      nsub, k_step, k_scale, 23.0)
    return {"t_s": t, "theta_rad": th + noise,
            "theta_dot_rad_s": v + 0.01 * rng.standard_normal(n),
            "tau_robot_nm": tau + torque_noise * rng.standard_normal(n),
            "theta_ref_rad": ref, "theta_dot_true_rad_s": v, "tau_perturbation_nm": pert}
