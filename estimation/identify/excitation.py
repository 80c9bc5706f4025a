"""How strong a random perturbation must be to move a joint held by friction (sec. 3.4.1).

A joint with static friction ``tau_s`` stays stuck while the other torques on it stay
inside ``+/-tau_s`` (eq. 3.7); identification needs it to *move*: the friction-aware fit
(:mod:`estimation.identify.friction_aware`) uses only the moving samples, and the plain
frequency response of a joint that sticks sees friction as extra damping
(``4 tau_c / (pi w A)`` for a sine of amplitude ``A``). The closed loop of the
identification protocol is (eq. 3.6 with the controller of eq. 3.5)::

    I theta_dd + (B + B_v) theta_d + (K + K_v) theta + tau_fric = tau_rand

    tau_fric = tau_c sgn(theta_d) + tau_v theta_d           moving
             = F  (the other torques), |F| <= tau_s          stuck

For a random ``tau_rand`` (white noise through a 4th-order Butterworth low-pass of
bandwidth ``f_b``, scaled to a peak ``P``, the thesis's generator) the share of time the
joint moves grows with ``P / tau_s`` and falls with the restoring stiffness ``K + K_v``
(which brings a moving joint back to rest). No closed form covers stick-slip under a
random torque, so :func:`sufficient_perturbation` integrates this loop for the given
profile (Karnopp friction, no Stribeck term, semi-implicit Euler at ``SUBSTEPS`` per
sample) and bisects on ``P`` for the share ``target_share``; the RMS of that torque is
returned with it. A rule of thumb from the same loop on the thesis's Anklebot
(``tau_s`` 3.88 N m, ankle K 29.78, K_v 5): the joint moves half the time for a peak of
about 5 ``tau_s`` (an RMS of about 1.2 ``tau_s``) over a 60-s run.

The share is counted as the samples whose speed exceeds the profile's stick velocity
``delta``, as :func:`moving_share` does on a recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import signal

from estimation.errors import IdentificationError
from estimation.model import MAX_TORQUE_NM
from estimation.profile import FrictionParams

#: The rule is that the joint moves at least half the time; the advice aims at this share
#: so that a run at the advised amplitude clears the half despite run-to-run spread.
TARGET_MOVING_SHARE = 0.55
SUBSTEPS = 8
SIM_DURATION_S = 30.0
SIM_RATE_HZ = 2000.0
#: Amplitudes are bracketed in [tau_s / 4, this many tau_s] before bisection.
MAX_PEAK_OVER_STATIC = 40.0
#: Velocity filter for counting moving samples on a recording (zero-phase), Hz.
MOTION_FILTER_HZ = 150.0


@dataclass(frozen=True)
class ExcitationAdvice:
    """The perturbation that moves the joint ``target_share`` of the time, in N m."""

    peak_nm: float
    rms_nm: float
    target_share: float
    bandwidth_hz: float
    duration_s: float
    kv_nm_per_rad: float
    stiffness_nm_per_rad: float
    static_nm: float
    within_robot_limit: bool

    def sentence(self) -> str:
        """The advice as a sentence for an error message."""
        limit = "" if self.within_robot_limit else (
            f" (beyond the robot's {MAX_TORQUE_NM:g} N m: lower the friction, e.g. warm up "
            f"the actuator, or accept a lower share)")
        return (f"a random perturbation of {self.peak_nm:.1f} N m peak ({self.rms_nm:.1f} N m "
                f"RMS, {self.bandwidth_hz:g} Hz band, {self.duration_s:g} s) moves the joint "
                f"{100 * self.target_share:.0f} % of the time against {self.static_nm:.3g} N m "
                f"of static friction with K_v {self.kv_nm_per_rad:g} and a stiffness of "
                f"{self.stiffness_nm_per_rad:.3g} N m/rad{limit}")

    def to_dict(self) -> dict[str, float | bool]:
        return dict(self.__dict__)


def random_perturbation(n: int, fs_hz: float, peak_nm: float, bandwidth_hz: float = 100.0,
                        order: int = 4, seed: int = 0) -> np.ndarray:
    """White noise through a Butterworth low-pass, scaled to ``peak_nm`` (sec. 3.4.1)."""
    rng = np.random.default_rng(seed)
    b, a = signal.butter(order, min(bandwidth_hz, 0.45 * fs_hz), fs=fs_hz)
    y = signal.lfilter(b, a, rng.standard_normal(n))
    return y * (peak_nm / np.max(np.abs(y)))


@numba.njit(cache=True)
def _share(pert, dt, nsub, inertia, damping, stiffness, kv, bv, ts, tc, tv, delta, tmax):
    """Share of samples with ``|theta_d| > delta`` of the loop in the module docstring."""
    h = dt / nsub
    x = 0.0
    w = 0.0
    stuck = True
    moving = 0
    damp = 1.0 + h * (damping + tv) / inertia
    for k in range(pert.shape[0]):
        # the actuator: perturbation plus eq. 3.5, saturated, held over the sample
        u = min(max(pert[k] - kv * x - bv * w, -tmax), tmax)
        for _ in range(nsub):
            f = u - stiffness * x
            if stuck:
                if abs(f) <= ts:
                    continue
                stuck = False
                d = 1.0 if f > 0.0 else -1.0
                w = (w + h / inertia * (f - d * tc)) / damp
            else:
                d = 1.0 if w > 0.0 else -1.0
                w_new = (w + h / inertia * (f - d * tc)) / damp
                if w_new * d <= 0.0 and abs(f) <= ts:
                    w_new = 0.0
                    stuck = True
                w = w_new
            x += h * w
        if abs(w) > delta:
            moving += 1
    return moving / pert.shape[0]


def simulated_share(peak_nm: float, *, inertia_kg_m2: float, damping_nm_s_per_rad: float,
                    stiffness_nm_per_rad: float, kv_nm_per_rad: float,
                    bv_nm_s_per_rad: float = 0.0, friction: FrictionParams,
                    bandwidth_hz: float = 100.0, duration_s: float = SIM_DURATION_S,
                    seed: int = 0) -> float:
    """Share of time the closed loop of the module docstring moves under a ``peak_nm`` run."""
    n = int(round(duration_s * SIM_RATE_HZ))
    pert = random_perturbation(n, SIM_RATE_HZ, peak_nm, bandwidth_hz, seed=seed)
    return float(_share(pert, 1.0 / SIM_RATE_HZ, SUBSTEPS, inertia_kg_m2,
                        damping_nm_s_per_rad, stiffness_nm_per_rad, kv_nm_per_rad,
                        bv_nm_s_per_rad, friction.static_nm, friction.coulomb_nm,
                        friction.viscous_nm_s_per_rad, friction.stick_velocity_rad_s,
                        MAX_TORQUE_NM))


def sufficient_perturbation(*, friction: FrictionParams, kv_nm_per_rad: float,
                            stiffness_nm_per_rad: float, inertia_kg_m2: float = 0.04,
                            damping_nm_s_per_rad: float = 1.992,
                            bv_nm_s_per_rad: float = 0.0, bandwidth_hz: float = 100.0,
                            duration_s: float = 60.0,
                            target_share: float = TARGET_MOVING_SHARE) -> ExcitationAdvice:
    """The peak (and RMS) random torque that moves the joint ``target_share`` of the time.

    Bisection on the peak of :func:`simulated_share` (two seeds averaged), bracketed in
    ``[tau_s / 4, MAX_PEAK_OVER_STATIC tau_s]``. The RMS is that of the same generator over
    ``duration_s`` (the peak of a longer run is higher for the same RMS).
    """
    for name, value in (("kv_nm_per_rad", kv_nm_per_rad),
                        ("stiffness_nm_per_rad", stiffness_nm_per_rad),
                        ("damping_nm_s_per_rad", damping_nm_s_per_rad),
                        ("bv_nm_s_per_rad", bv_nm_s_per_rad)):
        if not (math.isfinite(value) and value >= 0.0):
            raise IdentificationError(f"{name} must be a finite number >= 0, got {value!r}")
    if not (math.isfinite(inertia_kg_m2) and inertia_kg_m2 > 0):
        raise IdentificationError(f"inertia_kg_m2 must be > 0, got {inertia_kg_m2!r}")
    if not 0.0 < target_share < 1.0:
        raise IdentificationError(f"target_share must be in (0, 1), got {target_share!r}")
    ts = friction.static_nm
    n_rms = int(round(duration_s * SIM_RATE_HZ))
    unit = random_perturbation(n_rms, SIM_RATE_HZ, 1.0, bandwidth_hz, seed=1)
    rms_per_peak = float(np.sqrt(np.mean(unit**2)))
    if ts <= 0.0:
        peak = 0.0
    else:
        def share(p: float) -> float:
            return 0.5 * sum(simulated_share(
                p, inertia_kg_m2=inertia_kg_m2, damping_nm_s_per_rad=damping_nm_s_per_rad,
                stiffness_nm_per_rad=stiffness_nm_per_rad, kv_nm_per_rad=kv_nm_per_rad,
                bv_nm_s_per_rad=bv_nm_s_per_rad, friction=friction,
                bandwidth_hz=bandwidth_hz, seed=s) for s in (11, 12))
        lo, hi = 0.25 * ts, MAX_PEAK_OVER_STATIC * ts
        if share(hi) < target_share:
            peak = hi
        else:
            for _ in range(14):             # log-bisection to ~1 %
                mid = math.sqrt(lo * hi)
                if share(mid) >= target_share:
                    hi = mid
                else:
                    lo = mid
                if hi / lo < 1.02:
                    break
            peak = hi
    return ExcitationAdvice(
        peak_nm=float(peak), rms_nm=float(peak * rms_per_peak), target_share=target_share,
        bandwidth_hz=float(bandwidth_hz), duration_s=float(duration_s),
        kv_nm_per_rad=float(kv_nm_per_rad), stiffness_nm_per_rad=float(stiffness_nm_per_rad),
        static_nm=float(ts), within_robot_limit=bool(peak <= MAX_TORQUE_NM))


def motion_velocity(theta_rad: np.ndarray, fs_hz: float,
                    cutoff_hz: float = MOTION_FILTER_HZ) -> np.ndarray:
    """The angle's derivative through a zero-phase low-pass (no lag, unlike a live filter)."""
    from estimation.identify import _zero_phase
    return np.gradient(_zero_phase.lowpass(theta_rad, cutoff_hz, fs_hz)) * fs_hz


def moving_share(theta_rad: np.ndarray, fs_hz: float, stick_velocity_rad_s: float) -> float:
    """Share of samples whose speed exceeds the stick velocity (the recording's own angle)."""
    v = motion_velocity(theta_rad, fs_hz)
    return float(np.mean(np.abs(v) > stick_velocity_rad_s))
