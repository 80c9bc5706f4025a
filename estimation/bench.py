"""Speed of the estimators: streaming frames, whole recordings, and filterpy for scale.

Figures only (``talus bench`` prints them); nothing here is a test. Inputs are a
synthetic mock-up Test 2 trajectory (0.25 Hz sine with the sensor noise of the
reference recordings) so the friction and gravity branches are exercised as in use.

- streaming: a new estimator fed frames of ``frame_samples`` samples through
  ``process``, as the worker does (Python call, input checks and output arrays
  included);
- batch: :func:`estimation.estimators.estimate_batch` over ``samples`` samples
  (7.2 M is one hour at 2 kHz);
- filterpy: :class:`filterpy.kalman.KalmanFilter` running the same model (``F`` set
  per sample, ``B u``, ``H``, ``Q``, ``R``) for a few thousand samples; the momentum
  observer has no Kalman form, so its filterpy figure is ``None``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from estimation.estimators import ESTIMATOR_NAMES, estimate_batch, make_estimator
from estimation.model import SAMPLE_TIME_S, gravity_torque
from estimation.profile import MOCKUP_PROFILE, Profile

#: The mock-up/Anklebot model of sec. 4.1 (:data:`estimation.profile.MOCKUP_PROFILE`) with a
#: tenth of the thesis's static and Coulomb friction.
BENCH_PROFILE = Profile(
    inertia_kg_m2=MOCKUP_PROFILE.inertia_kg_m2,
    damping_nm_s_per_rad=MOCKUP_PROFILE.damping_nm_s_per_rad, gravity=MOCKUP_PROFILE.gravity,
    friction=replace(MOCKUP_PROFILE.friction, static_nm=MOCKUP_PROFILE.friction.static_nm / 10,
                     coulomb_nm=MOCKUP_PROFILE.friction.coulomb_nm / 10))
ONE_HOUR_SAMPLES = 7_200_000


def synthetic_inputs(n: int, dt_s: float = SAMPLE_TIME_S, seed: int = 0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``theta, theta_dot, tau_robot`` of a 0.25 Hz movement with sensor noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt_s
    w = 2.0 * math.pi * 0.25
    theta = 0.15 * np.sin(w * t) + 1.5e-4 * rng.standard_normal(n)
    theta_dot = 0.15 * w * np.cos(w * t) + 0.01 * rng.standard_normal(n)
    tau_robot = 3.0 * np.sin(w * t + 0.3) + 0.05 * rng.standard_normal(n)
    return theta, theta_dot, tau_robot


def _best_of(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def time_streaming(name: str, frame_samples: int, inputs, samples: int,
                   profile: Profile = BENCH_PROFILE, repeat: int = 3) -> float:
    """Seconds per sample when fed ``frame_samples``-sample frames."""
    theta, theta_dot, tau_robot = (a[:samples] for a in inputs)
    est = make_estimator(name, profile)
    est.process(theta[:2], theta_dot[:2], tau_robot[:2])   # compile / load the cache
    frames = [(theta[i:i + frame_samples], theta_dot[i:i + frame_samples],
               tau_robot[i:i + frame_samples]) for i in range(0, samples, frame_samples)]

    def go():
        est.reset()
        for f in frames:
            est.process(*f)
    return _best_of(go, repeat) / samples


def time_batch(name: str, inputs, profile: Profile = BENCH_PROFILE, repeat: int = 2) -> float:
    """Seconds per sample of one batch run over all of ``inputs``."""
    estimate_batch(name, profile, *(a[:10] for a in inputs))
    n = inputs[0].size
    return _best_of(lambda: estimate_batch(name, profile, *inputs), repeat) / n


def time_filterpy(name: str, inputs, samples: int = 4000,
                  profile: Profile = BENCH_PROFILE) -> float | None:
    """Seconds per sample of filterpy's KalmanFilter on the same model (None: no KF form)."""
    from filterpy.kalman import KalmanFilter

    from estimation import kalman, kalman_momentum
    from estimation.estimators import resolve_params
    from estimation.momentum import model_torque

    theta, theta_dot, tau_robot = (a[:samples] for a in inputs)
    dt = SAMPLE_TIME_S
    if name == "kalman":
        c = kalman.constants(profile, dt, resolve_params(name, None))
        kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=1)
        kf.Q = np.diag([c.q_theta_dot, c.q_theta, c.q_tau, c.q_int_tau])
        kf.R = np.diag([c.r_theta_dot, c.r_theta])
        kf.H = kalman.H.copy()
        B = kalman.input_matrix(c).reshape(4, 1)

        def go():
            x, P = kalman.initial_state(theta[0], theta_dot[0], c)
            kf.x, kf.P = x.reshape(4, 1), P
            kf.update(np.array([[theta_dot[0]], [theta[0]]]))
            for k in range(1, samples):
                xk = kf.x[:, 0]
                tau_gb = (gravity_torque(xk[1], c.mass_kg, c.com_distance_m)
                          + c.damping_nm_s_per_rad * xk[0])
                u = kalman.input_torque(theta_dot[k], tau_robot[k], -xk[2] - tau_gb, c)
                kf.predict(u=u, B=B, F=kalman.jacobian(xk, c))
                kf.update(np.array([[theta_dot[k]], [theta[k]]]))
    elif name == "kalman-momentum":
        c = kalman_momentum.constants(profile, dt, resolve_params(name, None))
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        F, G = kalman_momentum.transition(c)
        kf.F, kf.B = F, G.reshape(2, 1)
        kf.Q = np.diag([c.q_p, c.q_tau])
        kf.R = np.array([[c.r_p]])
        kf.H = kalman_momentum.H.copy()
        inertia = profile.inertia_kg_m2

        def go():
            kf.x = np.array([[inertia * theta_dot[0]], [0.0]])
            kf.P = np.diag([c.r_p, c.p0_tau])
            kf.update(inertia * theta_dot[0])
            for k in range(1, samples):
                u = model_torque(theta[k], theta_dot[k], tau_robot[k], -kf.x[1, 0], c)
                kf.predict(u=u)
                kf.update(inertia * theta_dot[k])
    else:
        return None
    return _best_of(go, 2) / samples


def _row(name: str, mode: str, s_per_sample: float, fp_us: float | None, **more) -> dict:
    us = s_per_sample * 1e6
    return {"estimator": name, "mode": mode, **more, "us_per_sample": us,
            "samples_per_s": 1.0 / s_per_sample, "filterpy_us_per_sample": fp_us,
            "speedup_vs_filterpy": None if fp_us is None else fp_us / us}


def run(samples: int = ONE_HOUR_SAMPLES, frame_sizes: Sequence[int] = (1, 20, 100),
        estimators: Sequence[str] = ESTIMATOR_NAMES, streaming_samples: int = 200_000,
        filterpy_samples: int = 4000) -> list[dict]:
    """All figures: one row per estimator and mode (and frame size for streaming)."""
    inputs = synthetic_inputs(max(samples, streaming_samples, filterpy_samples))
    rows: list[dict] = []
    for name in estimators:
        fp = time_filterpy(name, inputs, filterpy_samples)
        fp_us = None if fp is None else fp * 1e6

        for fs in frame_sizes:
            m = min(streaming_samples, 20_000 * fs)   # frame size 1 is slow to drive
            rows.append(_row(name, "streaming", time_streaming(name, fs, inputs, m), fp_us,
                             frame_samples=int(fs)))
        batch_inputs = tuple(a[:samples] for a in inputs)
        per = time_batch(name, batch_inputs)
        rows.append(_row(name, "batch", per, fp_us, samples=int(samples),
                         seconds=per * samples))
    return rows
