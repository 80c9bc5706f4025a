"""Sensor models: encoder quantisation, velocity by differentiation and filtering, noise.

- Angle: the rotary encoder's resolution, 0.00878 deg (sec. 3.1), ``round(theta / q) q``.
- Velocity: backward difference of the quantised angle at 2 kHz, then a 2nd-order
  Butterworth low-pass (default 50 Hz), run inside the kernel; its coefficients come from
  :func:`velocity_filter`.
- Robot torque: the applied (saturated) actuator torque plus white noise.
- Load cell: eq. 4.1-4.2 inverted to a voltage, plus white noise in volts.
"""

from __future__ import annotations

import numpy as np
from scipy import signal


def velocity_filter(cutoff_hz: float, dt_s: float) -> tuple[float, float, float, float, float]:
    """``(b0, b1, b2, a1, a2)`` of the velocity low-pass (a0 = 1); no filter if cutoff <= 0."""
    nyquist = 0.5 / dt_s
    if cutoff_hz <= 0.0 or cutoff_hz >= nyquist:
        return 1.0, 0.0, 0.0, 0.0, 0.0
    b, a = signal.butter(2, cutoff_hz / nyquist)
    return float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2])


def quantize(theta_rad: np.ndarray, resolution_rad: float) -> np.ndarray:
    if resolution_rad <= 0.0:
        return np.asarray(theta_rad, dtype=float)
    return np.floor(np.asarray(theta_rad) / resolution_rad + 0.5) * resolution_rad


def lowpass_noise(rng: np.random.Generator, n: int, cutoff_hz: float, dt_s: float,
                  sd: float) -> np.ndarray:
    """Gaussian noise low-passed (2nd-order Butterworth) and rescaled to standard deviation sd."""
    if n == 0 or sd == 0.0:
        return np.zeros(n)
    x = rng.standard_normal(n)
    b, a = signal.butter(2, min(cutoff_hz * 2.0 * dt_s, 0.99))
    y = signal.lfilter(b, a, x)
    s = float(np.std(y))
    return y * (sd / s) if s > 0 else y
