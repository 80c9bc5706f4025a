"""Stiffness in active phases by frequency separation: a band-pass regression.

In an active phase the online tracker's equation (:mod:`estimation.identify.active`) is::

    z = y - I G theta_dd - B G theta_d - c  =  K_eff(t) G theta + dB G theta_d - tau_vol

The voluntary torque is slow (an activation time constant, a 0.25-Hz target), a
perturbation moves the joint at 2-10 Hz. One causal band-pass ``F`` (Butterworth,
``BAND_HZ``, order ``BAND_ORDER``) is applied alike to ``z``, ``G theta`` and ``G theta_d``
(every held sample, in order), and ``F z`` is regressed on ``[F G theta, F G theta_d]`` by
least squares with exponential forgetting (``FORGETTING_S``)::

    D = lambda D + x x',   d = lambda d + x F z,   e = lambda e + (F z)^2,   n = lambda n + 1
    p = (D / (s2 kappa) + R_0)^-1 (d / (s2 kappa) + R_0 p_0),   s2 = (e - p'd) / n
    Cov(p) = (D / (s2 kappa) + R_0)^-1,        kappa = fs / (2 f_high)

``p = [K_band, dB_band]``, ``R_0`` a weak prior at the passive K (``PRIOR_RELATIVE_SD``).
The slow voluntary torque drops out; what remains is the joint's impedance in the band.

**What it measures.** The subject's delayed feedback ``K_h e(t - T_d) + B_h e'(t - T_d)``
(``e = -theta`` when holding 0 rad), through the activation low-pass ``H``, answers the
perturbation too, so the band's stiffness is ``K_eff`` plus the feedback's real part
(reflex stiffness)::

    K_band = K_eff + sum_w S(w) Re R(w) / sum_w S(w),   R(w) = H(w) (K_h + j w B_h) e^{-j w T_d}

with ``S`` the band-passed angle's spectrum (:func:`reflex_stiffness`). ``Re R`` changes
sign across 2-10 Hz (``T_d`` 80 ms: +7 at 2 Hz, -15 at 5 Hz for the healthy preset).

**Excitation criterion.** The band's K is used only when the band-passed angle's RMS over
the forgetting window is at least ``MIN_BAND_RMS_RAD``, the regression has run for
``BURN_IN_S`` after the filter's own first ``BURN_IN_S`` (its transient, not regressed),
and the standard error is at most ``MAX_RELATIVE_SE`` of K; otherwise the active filter
holds and widens. The thesis's ankle tests 1-4 (no perturbation) stay below the RMS
threshold: at most 0.4 / 1.2 / 3.9 / 2.3 mrad (tests 1 / 2 / 3 / 4, seeds 1-3; the
voluntary torque's onset and motor noise), against 13-24 mrad under the 14 N m
perturbation of :mod:`estimation.reproduce.band`.

**Friction.** During sticks the friction torque is unknown (up to the static level) and it
lands in the band; with the thesis's friction (3.88 N m static) and a perturbation the
robot can add to an effort, it dominates ``F z``: the demonstration
(:mod:`estimation.reproduce.band`) runs at a tenth of it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

#: The pass band, Hz: above the voluntary torque (0.25 Hz target, activation lag), around a
#: 2-10 Hz perturbation.
BAND_HZ = (1.5, 12.0)
#: Butterworth order of the band-pass (per edge).
BAND_ORDER = 4
#: Memory of the band regression, s.
FORGETTING_S = 3.0
#: The band-passed angle's RMS over the memory above which the band's K is used, rad.
MIN_BAND_RMS_RAD = 5e-3
#: Time after the band filter starts during which its output is not used, s (the filter's
#: transient, started from rest at the first sample's values).
BURN_IN_S = 1.0
#: The band's K is used only while its standard error is below this share of it (stick-slip
#: friction the band cannot explain shows as a large residual, hence a large error).
MAX_RELATIVE_SE = 0.15
#: Prior on [K, dB] around the passive K: its standard deviation as a share of the passive K,
#: and the damping change's, N m s/rad.
PRIOR_RELATIVE_SD = 1.0
PRIOR_DAMPING_SD = 5.0


class BandStiffness:
    """``start(K0, sample)``; ``feed(theta_f, theta_d_f, z, samples)`` consecutive samples;
    ``estimate()`` -> ``(K, se_K, dB, rms_rad)``; ``sufficient`` the criterion above."""

    def __init__(self, dt_s: float):
        self.dt_s = float(dt_s)
        self.fs = 1.0 / self.dt_s
        self.sos = signal.butter(BAND_ORDER, BAND_HZ, "bandpass", fs=self.fs, output="sos")
        self.lam = math.exp(-self.dt_s / FORGETTING_S)
        self.kappa = self.fs / (2.0 * BAND_HZ[1])
        self.running = False
        self.start(0.0, 0)
        self.running = False

    def start(self, stiffness_nm_per_rad: float, sample: int) -> None:
        k0 = float(stiffness_nm_per_rad)
        self.p0 = np.array([k0, 0.0])
        self.R0 = np.diag([1.0 / (PRIOR_RELATIVE_SD * max(abs(k0), 1.0)) ** 2,
                           1.0 / PRIOR_DAMPING_SD ** 2])
        self.zi = np.zeros((self.sos.shape[0], 3, 2))
        self.D = np.zeros((2, 2))
        self.d = np.zeros(2)
        self.e = 0.0
        self.n = 0.0
        self.samples = 0
        self.used = 0
        self._burn = int(round(BURN_IN_S / self.dt_s))
        self._next = int(sample)
        self.running = True
        self._solve()

    def stop(self) -> None:
        self.running = False

    def feed(self, theta_f, theta_d_f, z, samples) -> None:
        """The held samples' ``G theta``, ``G theta_d`` and ``z``, in order; a gap in
        ``samples`` restarts the filter (its state no longer matches)."""
        if not self.running:
            return
        samples = np.asarray(samples, dtype=np.int64)
        if samples.size == 0:
            return
        if samples[0] != self._next or np.any(np.diff(samples) != 1):
            self.start(self.p0[0], int(samples[0]))
            if np.any(np.diff(samples) != 1):      # keep the last consecutive run only
                cut = int(np.flatnonzero(np.diff(samples) != 1)[-1]) + 1
                theta_f, theta_d_f, z = (np.asarray(a)[cut:] for a in (theta_f, theta_d_f, z))
                samples = samples[cut:]
                self._next = int(samples[0])
        x = np.vstack([np.asarray(theta_f, float), np.asarray(theta_d_f, float),
                       np.asarray(z, float)])
        if self.samples == 0:       # at rest at the first values: no step into the filter
            self.zi = signal.sosfilt_zi(self.sos)[:, None, :] * x[None, :, :1]
        f, self.zi = signal.sosfilt(self.sos, x, axis=1, zi=self.zi)
        used = np.arange(self.samples, self.samples + x.shape[1]) >= self._burn
        self.samples += x.shape[1]
        self._next = int(samples[-1]) + 1
        X, y = f[:2, used].T, f[2, used]
        m = y.size
        self.used += m
        decay = self.lam ** np.arange(m - 1, -1, -1)         # lambda^(m-1-i)
        lam_m = self.lam ** m
        self.D = lam_m * self.D + (X * decay[:, None]).T @ X
        self.d = lam_m * self.d + X.T @ (decay * y)
        self.e = lam_m * self.e + float(decay @ (y * y))
        self.n = lam_m * self.n + float(decay.sum())
        self._solve()

    def _solve(self) -> None:
        if self.n > 0 and np.linalg.det(self.D) > 0:
            p_ls = np.linalg.solve(self.D, self.d)
            s2 = max((self.e - float(p_ls @ self.d)) / self.n, 1e-12)
        else:
            s2 = 1.0
        s2k = s2 * self.kappa
        self.R = self.D / s2k + self.R0
        self.p = np.linalg.solve(self.R, self.d / s2k + self.R0 @ self.p0)

    @property
    def rms_rad(self) -> float:
        """RMS of the band-passed angle over the memory."""
        return math.sqrt(self.D[0, 0] / self.n) if self.n > 0 else 0.0

    @property
    def sufficient(self) -> bool:
        if not (self.running and self.used * self.dt_s >= BURN_IN_S
                and self.rms_rad >= MIN_BAND_RMS_RAD):
            return False
        k, se, _, _ = self.estimate()
        return k > 0 and se <= MAX_RELATIVE_SE * k

    def estimate(self) -> tuple[float, float, float, float]:
        """``(K, se_K, dB, rms_rad)``."""
        cov = np.linalg.inv(self.R)
        return (float(self.p[0]), math.sqrt(max(cov[0, 0], 0.0)), float(self.p[1]),
                self.rms_rad)


def reflex_stiffness(theta_band, dt_s: float, *, feedback_stiffness_nm_per_rad: float,
                     feedback_damping_nm_s_per_rad: float, delay_s: float,
                     activation_tau_s: float) -> float:
    """The delayed feedback's real part, weighted by the band-passed angle's spectrum:
    ``sum S Re R / sum S`` of the module docstring (the simulator's discrete activation
    ``a += alpha (u - a)`` and its delay in whole samples)."""
    x = np.asarray(theta_band, dtype=float)
    fs = 1.0 / dt_s
    f, S = signal.welch(x, fs=fs, nperseg=min(4096, x.size))
    w = 2.0 * np.pi * f
    zinv = np.exp(-1j * w * dt_s)
    alpha = 1.0 - math.exp(-dt_s / activation_tau_s)
    H = alpha / (1.0 - (1.0 - alpha) * zinv)
    nd = int(round(delay_s / dt_s))
    R = H * (feedback_stiffness_nm_per_rad + 1j * w * feedback_damping_nm_s_per_rad) \
        * zinv ** nd
    return float(np.sum(S * R.real) / np.sum(S))
