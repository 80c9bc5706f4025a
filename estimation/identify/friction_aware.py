"""Impedance identification with the robot's known friction taken out.

The plain fit (:mod:`estimation.identify.impedance`) reads ``Z_CL`` as if the joint had no
friction. On the Anklebot (``tau_s`` 3.88, ``tau_c`` 3.76 N m) Coulomb friction acts like a
damper of about ``4 tau_c / (pi w A)``, as large as the ankle's own B at the thesis's
amplitudes, and a joint that sticks does not follow the perturbation at all. Here the
equation of motion is fitted in the time domain, with the profile's friction (eq. 3.7)
subtracted where the joint moves::

    I theta_dd + B theta_d + K theta + c = tau_robot - tau_G(theta)
                                           - tau_c sgn(theta_d) - tau_v theta_d

``tau_robot`` is the measured total actuator torque (control law and perturbation), so the
controller's gains do not enter; ``c`` takes a constant offset (gravity about the
operating point when the profile has none, a torque-sensor bias).

Derivatives: the angle, the torque and the friction torque all go through the same
zero-phase low-pass ``G`` (2nd-order Butterworth run forward and back, ``FIT_FILTER_HZ``);
``G theta_d`` and ``G theta_dd`` are central differences of ``G theta``. A linear filter
applied to both sides keeps the equation exact, and the measured velocity channel (with
its filter's lag) is never used.

Friction's sign: the perturbation's band (100 Hz) makes the velocity cross zero hundreds
of times a second, and a stuck joint's friction is any torque up to ``tau_s``. The sign
comes from the angle's derivative through a wide zero-phase low-pass
(``MOTION_FILTER_HZ``); a sample moves when its speed exceeds the stick velocity
``delta`` (at least ``MIN_MOTION_VELOCITY_RAD_S``). Rows of the fit are the samples
whose filter window (``GUARD_S`` either side) holds no stick and no change of sign:
there the friction is known exactly, ``tau_c sgn(theta_d) + tau_v theta_d``. What is
left is ordinary least squares on ``[G theta_dd, G theta_d, G theta, 1, d/dt G tau]``,
corrected for the angle noise in the regressors.

The actuator holds each torque sample until the next, so the torque about sample ``k``
is ``(tau_{k-1} + tau_k) / 2`` (:func:`held_torque`; without it I is 1.3 % high and B
1 % low on the case study). Any other timing offset ``dT`` between the torque and the
angle channels (a recorder's convention, a sensor's latency) is fitted: ``tau(t - dT) ~
tau - dT tau'`` adds the column ``d/dt G tau``. B is very sensitive to it where the
inertia dominates (``dB ~ I w^2 dT``: +10 % for 0.5 ms on the independent reference
recording), and it is identifiable there (the phase of ``I s^2``).

Standard errors: the larger of the OLS covariance (inflated by the filter's correlation,
``fs / (2 f_G)``) and a delete-one-block jackknife over ``JACKKNIFE_BLOCKS`` contiguous
parts of the run, and in quadrature a model error: half the spread of the same rows
fitted through filters of ``FILTER_SPREAD_HZ`` (a model that fits moves little with the
band; on the independent reference recording I moves 3 % between 40 and 120 Hz).

Methods (``method=``):

- ``"time-domain"``: the fit above, the profile's friction fixed;
- ``"joint"``: the same rows with the Coulomb level fitted as well (viscous friction
  cannot be told from B and stays the profile's);
- ``"auto"`` (default): ``time-domain`` unless the joint fit's Coulomb level disagrees
  with the profile's by more than ``COULOMB_CHECK_SIGMAS`` standard errors and
  ``COULOMB_CHECK_RELATIVE`` of it, then ``joint``. B is sensitive to the Coulomb level:
  ``dB ~ dtau_c E|theta_d| / E[theta_d^2]``, a 5 % error in ``tau_c`` moves B by ~17 %
  on the thesis's robot at 15 N m;
- ``"frequency"``: the plain Welch H1 fit of :mod:`~estimation.identify.impedance`
  (eq. 3.14) on the friction-compensated torque ``tau_robot - tau_fric - c`` to the angle,
  where a stuck sample's friction is the torque that holds it (from a first
  time-domain fit). It then fits the open-loop ``Z = I s^2 + B s + K``.

A run in which the joint moves less than ``MIN_MOVING_SHARE`` of the time, or leaves
fewer than ``MIN_ROWS_S`` seconds of rows, is refused with the perturbation that would
move it half the time (:mod:`estimation.identify.excitation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

from estimation.errors import IdentificationError
from estimation.identify.excitation import (
    ExcitationAdvice,
    motion_velocity,
    sufficient_perturbation,
)
from estimation.identify.friction_design import (  # noqa: F401 - importable from here
    EDGE_S,
    FIT_FILTER_HZ,
    GUARD_S,
    MIN_MOTION_VELOCITY_RAD_S,
    MOTION_FILTER_HZ,
    NOISE_SIGMAS,
    Design,
    angle_noise_rad,
    design,
    held_torque,
    jackknife_se,
    motion_threshold,
    ols,
    regressor_noise_cov,
)
from estimation.identify.impedance import ImpedanceValues
from estimation.model import gravity_torque_nm
from estimation.profile import FrictionParams, GravityParams

#: The fit is repeated through these filters for the model-error part of the errors.
FILTER_SPREAD_HZ = (40.0, 120.0)
MIN_MOVING_SHARE = 0.30
MIN_ROWS_S = 0.5
JACKKNIFE_BLOCKS = 10
#: A fitted parameter whose standard error exceeds this share of its value is refused.
MAX_RELATIVE_SE = 0.25
METHODS = ("auto", "time-domain", "joint", "frequency")
#: ``auto`` keeps the profile's Coulomb level unless the joint fit's differs by more than
#: this many standard errors and this share of it.
COULOMB_CHECK_SIGMAS = 3.0
COULOMB_CHECK_RELATIVE = 0.03
PARAMS = ("inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad")


@dataclass(frozen=True)
class FrictionAwareFit(ImpedanceValues):
    """``I, B, K`` with the profile's friction taken out, and how the fit went."""

    inertia_kg_m2: float
    damping_nm_s_per_rad: float
    stiffness_nm_per_rad: float
    inertia_se_kg_m2: float
    damping_se_nm_s_per_rad: float
    stiffness_se_nm_per_rad: float
    method: str
    offset_nm: float
    coulomb_nm: float            # the Coulomb level used (fitted with method "joint")
    friction: FrictionParams
    moving_share: float
    rows_share: float
    r2: float
    mean_coherence: float        # compensated torque -> angle, 0 to 6 Hz
    kv_nm_per_rad: float
    bv_nm_s_per_rad: float
    plain: dict[str, float] | None = None
    plain_error: str | None = None
    jackknife_se: dict[str, float] = field(default_factory=dict)
    ols_se: dict[str, float] = field(default_factory=dict)
    #: The joint fit's Coulomb level against the profile's (``auto`` uses the fitted one
    #: when they disagree).
    coulomb_check: dict[str, Any] | None = None
    #: The plain fit (:class:`~estimation.identify.impedance.ImpedanceFit`) beside it.
    plain_fit: Any = field(default=None, repr=False, compare=False)
    #: The fitted torque/angle timing offset (positive: the torque lags), s.
    torque_delay_s: float = 0.0
    torque_delay_se_s: float = 0.0

    @property
    def method_description(self) -> str:
        if self.method == "auto":
            used = (self.coulomb_check or {}).get("used", "profile")
            return ("friction-aware time-domain least squares on the moving samples "
                    f"(profile friction, eq. 3.7, taken out; Coulomb level: {used})")
        return {"time-domain": "friction-aware time-domain least squares on the moving "
                               "samples (profile friction, eq. 3.7, taken out)",
                "joint": "friction-aware time-domain least squares, Coulomb level fitted",
                "frequency": "friction-aware Welch H1 of the friction-compensated torque"
                }[self.method]

    def bode_data(self) -> dict[str, Any] | None:
        """The plain fit's Bode data with this fit's model and the friction bias added."""
        if self.plain_fit is None:
            return None
        data = self.plain_fit.bode_data()
        model = self.model(np.asarray(data["frequency_hz"]))
        data["friction_aware_model_magnitude_db"] = (20.0 * np.log10(np.abs(model))).tolist()
        data["friction_aware_model_phase_deg"] = np.degrees(np.angle(model)).tolist()
        data["friction_bias"] = self.friction_bias()
        return data

    def friction_bias(self) -> dict[str, float] | None:
        """How much the plain fit would have been off, relative: ``plain / aware - 1``."""
        if self.plain is None:
            return None
        return {k: self.plain[k] / v - 1.0 for k, v in self.values().items() if v != 0}

    def model(self, frequency_hz: np.ndarray) -> np.ndarray:
        """The closed-loop ``Z_CL(j 2 pi f)`` of eq. 3.14 with these values, complex."""
        s = 1j * 2.0 * np.pi * np.asarray(frequency_hz, dtype=float)
        return (self.inertia_kg_m2 * s**2 + (self.damping_nm_s_per_rad
                                             + self.bv_nm_s_per_rad) * s
                + self.stiffness_nm_per_rad + self.kv_nm_per_rad)

    def summary(self) -> dict[str, Any]:
        """Fit quality and settings for a profile's provenance (JSON-ready)."""
        return {
            "values": self.values(), "uncertainties": self.uncertainties(),
            "method": self.method, "offset_nm": self.offset_nm,
            "coulomb_nm": self.coulomb_nm, "coulomb_check": self.coulomb_check,
            "torque_delay_s": self.torque_delay_s, "torque_delay_se_s": self.torque_delay_se_s,
            "friction": self.friction.to_dict(),
            "moving_share": self.moving_share, "rows_share": self.rows_share,
            "r2": self.r2, "mean_coherence": self.mean_coherence,
            "kv_nm_per_rad": self.kv_nm_per_rad, "bv_nm_s_per_rad": self.bv_nm_s_per_rad,
            "plain": self.plain, "plain_error": self.plain_error,
            "friction_bias": self.friction_bias(),
            "jackknife_se": self.jackknife_se, "ols_se": self.ols_se,
            "settings": {"fit_filter_hz": FIT_FILTER_HZ, "motion_filter_hz": MOTION_FILTER_HZ,
                         "guard_s": GUARD_S},
        }


def _refuse(reason: str, advice: ExcitationAdvice | None) -> IdentificationError:
    tail = f"; {advice.sentence()}" if advice is not None else ""
    return IdentificationError(f"{reason}{tail}")


def identify_impedance_friction_aware(
        t_s: np.ndarray, theta_rad: np.ndarray, tau_robot_nm: np.ndarray, *,
        friction: FrictionParams, kv_nm_per_rad: float, bv_nm_s_per_rad: float = 0.0,
        gravity: GravityParams | None = None, method: str = "auto",
        theta_dot_rad_s: np.ndarray | None = None, theta_ref_rad: np.ndarray | None = None,
        tau_perturbation_nm: np.ndarray | None = None, plain: bool = True,
        subject_inertia_kg_m2: float | None = None) -> FrictionAwareFit:
    """Fit ``I, B, K`` with ``friction`` (the profile's, eq. 3.7) taken out; see the module.

    ``kv_nm_per_rad``/``bv_nm_s_per_rad`` are only used for the plain fit beside it (which
    also needs ``theta_dot_rad_s``) and for the excitation advice on a refusal.
    ``subject_inertia_kg_m2`` seeds that advice's loop when the fit itself fails.
    Raises :class:`~estimation.errors.IdentificationError` for a run that moves too
    little (with the sufficient perturbation named) or cannot support the fit.
    """
    if method not in METHODS:
        raise IdentificationError(f"method must be one of {', '.join(METHODS)}, "
                                  f"got {method!r}")
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    if not (t.shape == theta.shape == tau.shape and t.ndim == 1):
        raise IdentificationError("t_s, theta_rad and tau_robot_nm must be 1-D arrays of "
                                  "one length")
    if not (np.isfinite(theta).all() and np.isfinite(tau).all()):
        raise IdentificationError("the angle or the robot torque has non-finite values")
    for name, value in (("kv_nm_per_rad", kv_nm_per_rad), ("bv_nm_s_per_rad", bv_nm_s_per_rad)):
        if not (math.isfinite(value) and value >= 0.0):
            raise IdentificationError(f"{name} must be a finite number >= 0, got {value!r}")
    fs = 1.0 / float(np.median(np.diff(t)))
    if t.size < 4 * int(round(EDGE_S * fs)) or t[-1] - t[0] < 5.0:
        raise IdentificationError(f"recording too short: {t[-1] - t[0]:.3g} s (the thesis "
                                  f"records 60 s)")

    plain_vals, plain_err, plain_fit = None, None, None
    if plain and theta_dot_rad_s is not None:
        from estimation.identify.impedance import identify_impedance
        try:
            plain_fit = identify_impedance(
                t, theta, theta_dot_rad_s, tau, kv_nm_per_rad=kv_nm_per_rad,
                bv_nm_s_per_rad=bv_nm_s_per_rad, theta_ref_rad=theta_ref_rad,
                tau_perturbation_nm=tau_perturbation_nm, gravity=gravity, jackknife=False)
            plain_vals = plain_fit.values()
        except IdentificationError as exc:
            plain_err = str(exc)

    def advice(stiffness: float | None = None, inertia: float | None = None,
               damping: float | None = None) -> ExcitationAdvice | None:
        if friction.static_nm <= 0:
            return None
        k = stiffness if stiffness and stiffness > 0 else (
            plain_vals["stiffness_nm_per_rad"] if plain_vals else 29.78)
        i = inertia or subject_inertia_kg_m2 or 0.04
        return sufficient_perturbation(friction=friction, kv_nm_per_rad=kv_nm_per_rad,
                                       bv_nm_s_per_rad=bv_nm_s_per_rad,
                                       stiffness_nm_per_rad=k, inertia_kg_m2=i,
                                       damping_nm_s_per_rad=damping or 1.992,
                                       duration_s=round(float(t[-1] - t[0])))

    d = design(theta, tau, fs, friction, gravity, friction.coulomb_nm)
    moving_share = float(d.moving.mean())
    n_rows = int(d.rows.sum())
    if moving_share < MIN_MOVING_SHARE or n_rows < MIN_ROWS_S * fs:
        speed = motion_threshold(friction, angle_noise_rad(theta), fs)
        raise _refuse(f"the joint barely moves: {100 * moving_share:.0f} % of the samples "
                      f"faster than {speed:.3g} rad/s, {n_rows / fs:.2g} s of "
                      f"usable rows (need {100 * MIN_MOVING_SHARE:.0f} % and "
                      f"{MIN_ROWS_S:g} s): friction ({friction.static_nm:.3g} N m static) "
                      f"holds it", advice())
    X_all, y = d.X[d.rows], d.y[d.rows]
    inflate = fs / (2.0 * FIT_FILTER_HZ)
    noise = angle_noise_rad(theta)
    noise_cov = regressor_noise_cov(noise, fs)

    def solve(cols):
        X = X_all[:, cols]
        nc = noise_cov[np.ix_(cols, cols)]
        coef, cov, r2 = ols(X, y, nc)
        ols_se = np.sqrt(np.clip(np.diag(cov), 0, None) * inflate)
        jk = jackknife_se(X, y, JACKKNIFE_BLOCKS, nc)
        se = np.maximum(ols_se, jk) if jk is not None else ols_se
        return coef, se, ols_se, jk, r2

    # the joint fit: the last column's coefficient is tau_c(profile) - tau_c(data)
    j_coef, j_se, j_ols, j_jk, j_r2 = solve([0, 1, 2, 3, 4, 5])
    fitted_coulomb = friction.coulomb_nm - float(j_coef[4])
    tol = max(COULOMB_CHECK_SIGMAS * float(j_se[4]),
              COULOMB_CHECK_RELATIVE * friction.coulomb_nm)
    agrees = abs(fitted_coulomb - friction.coulomb_nm) <= tol
    coulomb_check = {"profile_nm": friction.coulomb_nm, "fitted_nm": fitted_coulomb,
                     "fitted_se_nm": float(j_se[4]), "tolerance_nm": tol,
                     "agrees": bool(agrees)}
    use_joint = method == "joint" or (method == "auto" and not agrees)
    if use_joint:
        coef, se, ols_se, jk, r2 = j_coef, j_se, j_ols, j_jk, j_r2
        coulomb = fitted_coulomb
    else:
        coef, se, ols_se, jk, r2 = solve([0, 1, 2, 3, 5])
        coulomb = friction.coulomb_nm
    coulomb_check["used"] = "fitted" if use_joint else "profile"
    inertia, b_total, stiffness, offset = (float(c) for c in coef[:4])
    delay_s, delay_se_s = float(coef[-1]), float(se[-1])
    # model error: the same rows fitted through a filter half and one and a half as wide;
    # half their spread (the model's misfit shows as a dependence on the band) is added
    cols_used = [0, 1, 2, 3, 4, 5] if use_joint else [0, 1, 2, 3, 5]
    spread = [coef[:3]]
    for f_g in FILTER_SPREAD_HZ:
        d2 = design(theta, tau, fs, friction, gravity, friction.coulomb_nm, noise_rad=noise,
                    fit_filter_hz=f_g)
        X2 = d2.X[d.rows][:, cols_used]
        nc2 = regressor_noise_cov(noise, fs, f_g)[np.ix_(cols_used, cols_used)]
        c2, _, _ = ols(X2, d2.y[d.rows], nc2)
        spread.append(c2[:3])
    spread = np.asarray(spread)
    model_se = 0.5 * (spread.max(axis=0) - spread.min(axis=0))

    # compensated torque (a stuck sample's friction: the torque that holds it)
    comp = _compensated(theta, tau, d, friction, coulomb, gravity, stiffness, offset, fs)
    if method == "frequency":
        inertia, b_total, stiffness, se_f, coh = _frequency_fit(comp, theta, fs)
        se = np.maximum(se[:3], se_f)
    else:
        coh = _coherence(comp, theta, fs)
    damping = b_total
    se3 = np.hypot(se[:3], model_se)
    if inertia <= 0 or damping < 0 or stiffness < 0:
        raise _refuse(f"the friction-aware fit is non-physical (inertia {inertia:.3g} kg m^2, "
                      f"damping {damping:.3g} N m s/rad, stiffness {stiffness:.3g} N m/rad); "
                      f"check the profile's friction and the protocol", advice())
    rel = se3 / np.array([inertia, max(damping, 1e-9), max(stiffness, 1e-9)])
    if np.any(rel > MAX_RELATIVE_SE):
        worst = PARAMS[int(np.argmax(rel))]
        raise _refuse(f"the friction-aware fit is too uncertain: {worst} has a standard error "
                      f"of {100 * rel.max():.0f} % (at most {100 * MAX_RELATIVE_SE:.0f} %) with "
                      f"the joint moving {100 * moving_share:.0f} % of the time",
                      advice(stiffness, inertia, damping))
    names = PARAMS
    return FrictionAwareFit(
        inertia_kg_m2=inertia, damping_nm_s_per_rad=damping, stiffness_nm_per_rad=stiffness,
        inertia_se_kg_m2=float(se3[0]), damping_se_nm_s_per_rad=float(se3[1]),
        stiffness_se_nm_per_rad=float(se3[2]), method=method, offset_nm=offset,
        coulomb_nm=coulomb, friction=friction, moving_share=moving_share,
        rows_share=n_rows / theta.size, r2=r2, mean_coherence=coh,
        kv_nm_per_rad=float(kv_nm_per_rad), bv_nm_s_per_rad=float(bv_nm_s_per_rad),
        plain=plain_vals, plain_error=plain_err, plain_fit=plain_fit,
        coulomb_check=coulomb_check, torque_delay_s=delay_s, torque_delay_se_s=delay_se_s,
        jackknife_se=({n: float(v) for n, v in zip(names, jk[:3], strict=True)}
                      if jk is not None else {}),
        ols_se={n: float(v) for n, v in zip(names, ols_se[:3], strict=True)},
    )


def _compensated(theta, tau, d: Design, friction, coulomb, gravity, stiffness, offset, fs):
    """``tau_robot - tau_G - tau_fric``; a stuck sample's friction holds it still."""
    v = motion_velocity(theta, fs, MOTION_FILTER_HZ)
    torque = held_torque(tau) - (gravity_torque_nm(theta, gravity) if gravity is not None
                                 else 0.0)
    fric = np.where(d.moving, coulomb * d.sign + friction.viscous_nm_s_per_rad * v,
                    np.clip(torque - stiffness * theta - offset, -friction.static_nm,
                            friction.static_nm))
    return torque - fric


def _welch(x, y, fs):
    nper = int(round(min(8.0, max(4.0, 2.0 * x.size / fs / 9.0)) * fs))
    kw = {"fs": fs, "nperseg": nper, "window": "hann", "detrend": "constant"}
    f, pxx = signal.welch(x, **kw)
    _, pyy = signal.welch(y, **kw)
    _, pxy = signal.csd(x, y, **kw)
    n_avg = max((x.size - nper // 2) // (nper - nper // 2), 1)
    return f, pxx, pyy, pxy, n_avg


def _coherence(comp, theta, fs, f_max=6.0) -> float:
    f, pxx, pyy, pxy, _ = _welch(comp, theta, fs)
    band = (f > 0) & (f <= f_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.abs(pxy[band]) ** 2 / (pxx[band] * pyy[band])
    return float(np.nanmean(coh))


def _frequency_fit(comp, theta, fs, f_max=6.0):
    """Open-loop ``Z = I s^2 + B s + K`` from H1 of compensated torque -> angle (eq. 3.14)."""
    from estimation.identify.impedance import _wls
    f, pxx, pyy, pxy, n_avg = _welch(comp, theta, fs)
    band = (f > 0) & (f <= f_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = pxx[band] / pxy[band]
        coh = np.abs(pxy[band]) ** 2 / (pxx[band] * pyy[band])
    ok = np.isfinite(z) & (coh > 0.2)
    if ok.sum() < 6:
        raise IdentificationError("the friction-compensated torque does not explain the "
                                  "angle (coherence too low) for the frequency fit")
    coef, cov, _ = _wls(f[band][ok], z[ok], coh[ok], n_avg)
    se = np.sqrt(np.diag(cov))
    return (float(coef[2]), float(coef[1]), float(coef[0]),
            np.array([se[2], se[1], se[0]]), float(np.mean(coh)))
