"""Benchmark of the identifications: a 60-s run at 2 kHz of each protocol (prints figures).

Run with ``python -m estimation.identify.bench`` or ``talus identify bench``. The runs
are synthesized here in closed form (a linear closed loop filtered exactly, and the
ramp's analytic solution), so the figures time the identification alone.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import signal

from estimation.identify import identify_friction, identify_impedance
from estimation.model import SAMPLE_TIME_S
from estimation.profile import MOCKUP_PROFILE


def impedance_run(duration_s: float = 60.0, fs_hz: float = 1.0 / SAMPLE_TIME_S, *, inertia=0.04,
                  damping=1.992, stiffness=29.78, kv=5.0, bv=0.0, amplitude_nm=7.7,
                  bandwidth_hz=100.0, theta_noise_rad=1.5e-4, seed=0):
    """Sec. 3.4.1's run on a linear plant: ``(t, theta, theta_dot, tau_robot)``."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    dt = 1.0 / fs_hz
    b, a = signal.butter(4, bandwidth_hz, fs=fs_hz)
    pert = signal.lfilter(b, a, rng.standard_normal(n))
    pert *= amplitude_nm / np.max(np.abs(pert))
    den = [inertia, damping + bv, stiffness + kv]
    nd, dd, _ = signal.cont2discrete(([1.0], den), dt, method="zoh")
    theta = signal.lfilter(np.ravel(nd), dd, pert)
    nv, dv, _ = signal.cont2discrete(([1.0, 0.0], den), dt, method="zoh")
    theta_dot = signal.lfilter(np.ravel(nv), dv, pert)
    theta_m = theta + theta_noise_rad * rng.standard_normal(n)
    tau_robot = pert - kv * theta_m - bv * theta_dot
    return np.arange(n) * dt, theta_m, theta_dot, tau_robot


def ramp_run(duration_s: float = 60.0, fs_hz: float = 1.0 / SAMPLE_TIME_S, *, slope_nm_per_s=10.0,
             inertia=MOCKUP_PROFILE.inertia_kg_m2, static=MOCKUP_PROFILE.friction.static_nm,
             coulomb=MOCKUP_PROFILE.friction.coulomb_nm,
             viscous=MOCKUP_PROFILE.friction.viscous_nm_s_per_rad,
             velocity_noise=0.005, seed=0):
    """Eq. 3.8 on eq. 3.7's friction, solved in closed form: ``(t, theta, theta_dot, tau)``."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    m, T = slope_nm_per_s, inertia / viscous
    t_b = static / m
    s = np.clip(t - t_b, 0.0, None)
    # I v' + tau_v v = m t - tau_c, v(t_b) = 0
    v0 = (m * t_b - coulomb) / viscous - inertia * m / viscous**2
    v = v0 + m / viscous * s - v0 * np.exp(-s / T)
    theta = v0 * s + 0.5 * m / viscous * s**2 - v0 * T * (1.0 - np.exp(-s / T))
    v = np.where(t > t_b, v, 0.0)
    theta = np.where(t > t_b, theta, 0.0)
    return t, theta, v + velocity_noise * rng.standard_normal(n), m * t


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    t, th, thd, tau = impedance_run(args.duration_s)
    rt, rth, rthd, rtau = ramp_run(min(args.duration_s, 60.0))
    print(f"identification benchmark: {t.size} samples ({args.duration_s:g} s at 2 kHz), "
          f"best of {args.repeat}")
    rows = [
        ("impedance (Welch + WLS + jackknife)", lambda: identify_impedance(
            t, th, thd, tau, kv_nm_per_rad=5.0)),
        ("impedance (Welch + WLS, no jackknife)", lambda: identify_impedance(
            t, th, thd, tau, kv_nm_per_rad=5.0, jackknife=False)),
        ("friction ramp (asymptote + ODE fit)", lambda: identify_friction(rt, rth, rthd, rtau)),
    ]
    for label, fn in rows:
        best = min(_time(fn) for _ in range(max(args.repeat, 1)))
        print(f"  {label:40s} {best * 1e3:8.1f} ms")
    fit = identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0)
    print(f"  (impedance: I {fit.inertia_kg_m2:.4f}, B {fit.damping_nm_s_per_rad:.3f}, "
          f"K {fit.stiffness_nm_per_rad:.2f}; truth 0.04, 1.992, 29.78)")
    return 0


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    raise SystemExit(main())
