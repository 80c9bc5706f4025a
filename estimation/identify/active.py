"""Stiffness through active phases: an augmented Kalman filter on the online tracker's rows.

In an active phase the equation of :mod:`estimation.identify.online` gains the subject's
voluntary torque and its effort-driven stiffening (:mod:`estimation.sim.subject`)::

    z = y - I G theta_dd - B G theta_d - c  =  K(t) G theta + u(t),     u = -tau_vol - dB G theta_d

with ``I, B, c`` held at the passive fit. The state ``x = [K, u]`` is a random walk
(``K`` drifts at ``STIFFNESS_RATE`` of the passive K per sqrt(s), ``u`` at
``VOLUNTARY_RATE_NM`` per sqrt(s): the voluntary torque is modelled as *slowly varying*,
which is the only thing that can separate it from ``K theta``)::

    P = P + Q dt                                   (predict; also across samples without rows)
    S = h P h' + r,  G = P h' / S,  x = x + G (z - h x),  P = P - G h P      (update)

``h = [G theta, 1]``; one row per ``kappa`` (the filter's correlation length), ``r`` the
passive fit's residual variance. **Identifiability.** When the voluntary torque moves in
the same band as the angle (the thesis's 0.25-Hz tasks) the data cannot tell ``K theta``
from ``u``; the filter then sees innovations far larger than ``S`` predicts. A running
mean of the normalised innovation ``e^2 / S`` is kept; once it exceeds ``NIS_GATE`` the
phase is *latched*: ``K`` goes back to the passive fit's value and stays held for the
rest of the phase while ``P_KK`` keeps growing, so the band widens instead of the filter
inventing a stiffness (a gate that reopens lets the grown ``P_KK`` throw K anywhere:
+226 N m/rad on ``ankle-test3``). Until ``BURN_IN_ROWS`` rows have passed the test the
estimate shows the passive K. Without rows (the subject holds the joint still, active-1) ``K`` is
held and its band widens the same way.

**Band excitation.** When a perturbation moves the joint in a band above the voluntary
torque's (:mod:`estimation.identify.band`: a causal 1.5-12 Hz band-pass regression of ``z``
on the angle and velocity), the phase's K is the band regression's while the band-passed
angle's RMS passes that module's criterion; when it falls below, the last band K is held
and its band widens at ``STIFFNESS_RATE``. Without band excitation (the ankle tests 1-4)
nothing changes: the filter above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimation.identify.band import BandStiffness

#: Random-walk rate of K in active phases, as a share of the passive K per sqrt(s).
STIFFNESS_RATE = 0.05
#: Random-walk rate of the voluntary torque u, N m per sqrt(s) ("slowly varying").
VOLUNTARY_RATE_NM = 0.2
#: Prior standard deviation of u at the start of an active phase, N m.
VOLUNTARY_PRIOR_SD_NM = 5.0
#: Memory of the normalised-innovation mean, rows (~0.3 s at one row per 6 ms).
NIS_MEMORY_ROWS = 50
#: Rows at an active phase's start before its K is shown (the test needs them).
BURN_IN_ROWS = 100
#: Mean normalised innovation above which the rows contradict a slow voluntary torque.
NIS_GATE = 4.0
#: The row variance r when no passive fit gave one, N m^2 (K is then held: without the
#: passive rows' scatter the innovation test has no scale).
DEFAULT_ROW_VARIANCE_NM2 = 0.05


def akf_predict(P: np.ndarray, q: np.ndarray, dt_s: float) -> np.ndarray:
    """``P = P + Q dt`` (random walk)."""
    return P + np.diag(q) * dt_s


def akf_update(x: np.ndarray, P: np.ndarray, h: np.ndarray, z: float, r: float,
               hold_first: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """One scalar update; ``hold_first``: only ``x[1:]`` is updated (K held). Returns
    ``(x, P, e^2/S)``."""
    S = float(h @ P @ h) + r                         # S = h P h' + r
    e = float(z - h @ x)
    if hold_first:
        h = np.r_[0.0, h[1:]]
        S_u = float(h @ P @ h) + r
        G = P @ h / S_u
        G[0] = 0.0
    else:
        G = P @ h / S                                # G = P h' / S
    x = x + G * e                                    # x = x + G e
    P = P - np.outer(G, h @ P)                       # P = P - G h P
    P = 0.5 * (P + P.T)
    return x, P, e * e / S


@dataclass(frozen=True)
class ActiveStiffness:
    """The filter's K after a frame, its standard error and what it saw."""

    stiffness_nm_per_rad: float
    stiffness_se_nm_per_rad: float
    voluntary_nm: float
    rows_used: int
    rows_held: int
    latched: bool
    #: ``"band"``: the band regression's K; ``"band-held"``: its last K, held; ``"filter"``.
    method: str = "filter"


class ActiveStiffnessFilter:
    """``start(K, se_K, sample)`` at an active phase's start; ``feed(h, z, samples, r)`` the
    phase's rows (``samples``: their absolute sample numbers); ``estimate(sample)``."""

    def __init__(self, dt_s: float, kappa: float):
        self.dt_s = float(dt_s)
        self.stride = max(int(round(kappa)), 1)
        self.running = False
        self.x = np.zeros(2)
        self._k0 = 0.0
        self.P = np.eye(2)
        self.q = np.zeros(2)
        self._t = 0
        self._skip = 0
        self._nis = 1.0
        self.latched = False
        self.rows_used = 0
        self.rows_held = 0
        self.band = BandStiffness(dt_s)
        self._band_last: tuple[float, float, int] | None = None

    def start(self, stiffness_nm_per_rad: float, stiffness_se_nm_per_rad: float,
              sample: int) -> None:
        k = float(stiffness_nm_per_rad)
        self.x = np.array([k, 0.0])
        self._k0 = k
        self.P = np.diag([float(stiffness_se_nm_per_rad) ** 2, VOLUNTARY_PRIOR_SD_NM ** 2])
        self.q = np.array([(STIFFNESS_RATE * max(abs(k), 1.0)) ** 2, VOLUNTARY_RATE_NM ** 2])
        self._t, self._skip, self._nis = int(sample), 0, 1.0
        self.latched = False
        self.rows_used = self.rows_held = 0
        self.running = True
        self.band.start(k, int(sample))
        self._band_last = None

    def stop(self) -> None:
        self.running = False
        self.band.stop()

    def feed_band(self, theta_f: np.ndarray, theta_d_f: np.ndarray, z: np.ndarray,
                  samples: np.ndarray) -> None:
        """Every held sample's ``G theta``, ``G theta_d`` and ``z``, in order (the band
        regression's stream, :mod:`estimation.identify.band`)."""
        if self.running:
            self.band.feed(theta_f, theta_d_f, z, samples)

    def feed(self, h: np.ndarray, z: np.ndarray, samples: np.ndarray, r: float | None
             ) -> None:
        """The rows ``z = h [K, u]'`` at ``samples`` (one in ``stride`` is used); ``r`` the
        passive rows' variance (None: no passive fit yet, K is held)."""
        if not self.running:
            return
        no_scale = r is None
        r = DEFAULT_ROW_VARIANCE_NM2 if no_scale else max(float(r), 1e-9)
        a = 1.0 / NIS_MEMORY_ROWS
        for hk, zk, sk in zip(h, z, samples, strict=True):
            self._skip -= 1
            if self._skip > 0:
                continue
            self._skip = self.stride
            self.P = akf_predict(self.P, self.q, (int(sk) - self._t) * self.dt_s)
            self._t = int(sk)
            hold = self.latched or no_scale
            self.x, self.P, nis = akf_update(self.x, self.P, np.array([hk, 1.0]), zk, r,
                                             hold_first=hold)
            self._nis += a * (min(nis, 100.0) - self._nis)
            if (not self.latched and self.rows_used >= NIS_MEMORY_ROWS
                    and self._nis > NIS_GATE):
                self.latched = True          # the phase's K: the passive fit's, held
                self.x[0] = self._k0
            self.rows_used += 1
            self.rows_held += int(hold)

    def estimate(self, sample: int) -> ActiveStiffness:
        """K and its standard error at ``sample`` (the band grows since the last row)."""
        if self.band.sufficient:
            k_b, se_b, _, _ = self.band.estimate()
            self._band_last = (k_b, se_b, int(sample))
            return ActiveStiffness(k_b, se_b, float(-self.x[1]), self.rows_used,
                                   self.rows_held, self.latched, "band")
        if self._band_last is not None:       # excitation gone: hold the band's K, widen
            k_b, se_b, s0 = self._band_last
            var = se_b ** 2 + self.q[0] * max(int(sample) - s0, 0) * self.dt_s
            return ActiveStiffness(k_b, math.sqrt(var), float(-self.x[1]), self.rows_used,
                                   self.rows_held, self.latched, "band-held")
        p_kk = self.P[0, 0] + self.q[0] * max(int(sample) - self._t, 0) * self.dt_s
        k = self.x[0] if self.rows_used >= BURN_IN_ROWS else self._k0   # not tested yet
        return ActiveStiffness(float(k), math.sqrt(max(p_kk, 0.0)),
                               float(-self.x[1]), self.rows_used, self.rows_held,
                               self.latched)
