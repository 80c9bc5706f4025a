"""Passive impedance of ankle(+mock-up)+Anklebot from a perturbation run (sec. 3.4.1).

The impedance controller holds the joint at ``theta_ref`` with ``K_v, B_v`` while a
random torque ``tau_rand`` is added to the actuator (fig. 9). The closed loop from the
perturbation to the angle is (eq. 3.13-3.14)::

    Y_CL(s) = theta(s) / tau_rand(s) = 1 / (I s^2 + (B + B_v) s + (K + K_v))
    Z_CL(s) = 1 / Y_CL(s) = I s^2 + (B + B_v) s + (K + K_v)

``Y_CL`` is estimated as MATLAB's ``tfestimate`` does (H1, Welch's averaged periodogram:
``H = P_xy / P_xx``, :func:`scipy.signal.csd` and :func:`scipy.signal.welch`) with the
magnitude-squared coherence ``|P_xy|^2 / (P_xx P_yy)``. At ``s = j w`` the model is
linear in its parameters::

    Re Z_CL(jw) = (K + K_v) - I w^2,      Im Z_CL(jw) = (B + B_v) w

so a weighted least squares over the band where the coherence is good (the thesis:
up to 6 Hz) gives ``I``, ``B + B_v`` and ``K + K_v``; the controller's gains are then
subtracted. The weight of each frequency is the inverse variance of the estimate there:
the normalized random error of an H1 estimate is (Bendat & Piersol, eq. 9.90)::

    eps(f) = sqrt(1 - gamma^2(f)) / (|gamma(f)| sqrt(2 n_d))

for ``n_d`` averaged segments, so ``sigma_Z(f) = |Z(f)| eps(f)`` on each of the real and
imaginary parts. Standard errors are those of the weighted fit, scaled by the reduced
chi-square when it exceeds one, and never below a delete-one-block jackknife over
``JACKKNIFE_BLOCKS`` contiguous parts of the run (which also sees the correlation
between neighbouring frequency bins), plus half a sample of timing ambiguity between
the torque and angle channels (a bound, added): a shift ``dT`` turns ``Z`` into
``Z e^{-j w dT}``, which moves ``I`` by ``(B + B_v) dT`` and ``B`` by ``(K + K_v) dT``.

The thesis also reads a stiffness off the low-frequency level (16.807 N m/rad, so
K = 11.807 after removing K_v) before fitting 29.78; both are returned.

The input torque is the recording's ``tau_perturbation_nm`` column if it has one, else
the robot's total torque minus the control law (eq. 3.5 with the sign of eq. 3.13)::

    tau_rand = tau_robot - (K_v (theta_ref - theta) - B_v theta_d)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

from estimation.errors import IdentificationError
from estimation.model import gravity_torque_slope
from estimation.profile import GravityParams

DEFAULT_MAX_FREQUENCY_HZ = 6.0
#: Welch segments: ``2 T / 9`` for a run of ``T`` s (8 averages), clipped to this range.
#: Longer segments cut the resolution bias of the lowest bins (it grows as df^2).
SEGMENT_RANGE_S = (4.0, 8.0)
DEFAULT_MIN_COHERENCE = 0.5
MIN_MEAN_COHERENCE = 0.5
MIN_AVERAGES = 4
MIN_FIT_BINS = 6
JACKKNIFE_BLOCKS = 6
#: The perturbation must carry this fraction of the robot torque's RMS at least ...
MIN_PERTURBATION_FRACTION = 0.05
#: ... and this much torque (below it, it is the controller acting on angle noise).
MIN_PERTURBATION_NM = 0.05
#: The log-log slope of the input spectrum over the band must be flatter than this.
MIN_INPUT_SPECTRAL_SLOPE = -1.0
#: The input spectrum's peak over its median in the band must stay under this.
MAX_INPUT_PEAK_RATIO = 100.0
#: Frequency response returned for plots up to this frequency.
RESPONSE_MAX_HZ = 50.0


@dataclass(frozen=True)
class FrequencyResponse:
    """A closed-loop impedance estimate ``Z_CL(f)`` (eq. 3.14) with its coherence."""

    frequency_hz: np.ndarray
    z_cl: np.ndarray            # complex, N m/rad
    coherence: np.ndarray
    n_averages: int

    @property
    def magnitude_db(self) -> np.ndarray:
        return 20.0 * np.log10(np.abs(self.z_cl))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.z_cl))


class ImpedanceValues:
    """``values()`` and ``uncertainties()`` of a result that has the subject's
    ``inertia_kg_m2``, ``damping_nm_s_per_rad`` and ``stiffness_nm_per_rad`` and their
    standard errors (``inertia_se_kg_m2``, ...), by the profile's field names."""

    def values(self) -> dict[str, float]:
        return {"inertia_kg_m2": self.inertia_kg_m2,
                "damping_nm_s_per_rad": self.damping_nm_s_per_rad,
                "stiffness_nm_per_rad": self.stiffness_nm_per_rad}

    def uncertainties(self) -> dict[str, float]:
        return {"inertia_kg_m2": self.inertia_se_kg_m2,
                "damping_nm_s_per_rad": self.damping_se_nm_s_per_rad,
                "stiffness_nm_per_rad": self.stiffness_se_nm_per_rad}


@dataclass(frozen=True)
class ImpedanceFit(ImpedanceValues):
    """Identified inertia, damping and stiffness (profile field names) with standard errors."""

    inertia_kg_m2: float
    damping_nm_s_per_rad: float
    stiffness_nm_per_rad: float
    inertia_se_kg_m2: float
    damping_se_nm_s_per_rad: float
    stiffness_se_nm_per_rad: float
    kv_nm_per_rad: float
    bv_nm_s_per_rad: float
    band_hz: tuple[float, float]
    n_fit_bins: int
    mean_coherence: float
    r2: float
    chi2_reduced: float
    stiffness_from_dc_nm_per_rad: float
    dc_impedance_nm_per_rad: float
    input_source: str
    response: FrequencyResponse
    jackknife_se: dict[str, float] = field(default_factory=dict)
    wls_se: dict[str, float] = field(default_factory=dict)
    gravity_stiffness_nm_per_rad: float = 0.0

    def model(self, frequency_hz: np.ndarray) -> np.ndarray:
        """The fitted ``Z_CL(j 2 pi f)`` (eq. 3.14), complex."""
        w = 2.0 * np.pi * np.asarray(frequency_hz, dtype=float)
        s = 1j * w
        return (self.inertia_kg_m2 * s**2
                + (self.damping_nm_s_per_rad + self.bv_nm_s_per_rad) * s
                + self.stiffness_nm_per_rad + self.kv_nm_per_rad
                + self.gravity_stiffness_nm_per_rad)

    def bode_data(self) -> dict[str, Any]:
        """JSON arrays for the dashboard's Bode plot (fig. 10 / 15)."""
        r = self.response
        model = self.model(r.frequency_hz)
        return {
            "frequency_hz": r.frequency_hz.tolist(),
            "magnitude_db": r.magnitude_db.tolist(),
            "phase_deg": r.phase_deg.tolist(),
            "coherence": r.coherence.tolist(),
            "model_magnitude_db": (20.0 * np.log10(np.abs(model))).tolist(),
            "model_phase_deg": np.degrees(np.angle(model)).tolist(),
            "band_hz": list(self.band_hz),
        }

    def summary(self) -> dict[str, Any]:
        """Fit quality and settings for a profile's provenance (JSON-ready)."""
        return {
            "values": self.values(), "uncertainties": self.uncertainties(),
            "kv_nm_per_rad": self.kv_nm_per_rad, "bv_nm_s_per_rad": self.bv_nm_s_per_rad,
            "closed_loop": {"inertia_kg_m2": self.inertia_kg_m2,
                            "damping_nm_s_per_rad": self.damping_nm_s_per_rad
                            + self.bv_nm_s_per_rad,
                            "stiffness_nm_per_rad": self.stiffness_nm_per_rad
                            + self.kv_nm_per_rad + self.gravity_stiffness_nm_per_rad},
            "band_hz": list(self.band_hz), "n_fit_bins": self.n_fit_bins,
            "mean_coherence": self.mean_coherence, "r2": self.r2,
            "chi2_reduced": self.chi2_reduced, "n_averages": self.response.n_averages,
            "frequency_resolution_hz": float(self.response.frequency_hz[1]
                                             - self.response.frequency_hz[0]),
            "stiffness_from_dc_nm_per_rad": self.stiffness_from_dc_nm_per_rad,
            "dc_impedance_nm_per_rad": self.dc_impedance_nm_per_rad,
            "input_source": self.input_source,
            "gravity_stiffness_nm_per_rad": self.gravity_stiffness_nm_per_rad,
            "wls_se": self.wls_se, "jackknife_se": self.jackknife_se,
        }


def perturbation_torque(theta_rad, theta_dot_rad_s, tau_robot_nm, kv_nm_per_rad: float,
                        bv_nm_s_per_rad: float, theta_ref_rad=None) -> np.ndarray:
    """``tau_rand = tau_robot - (K_v (theta_ref - theta) - B_v theta_d)`` (eq. 3.5, 3.13)."""
    theta = np.asarray(theta_rad, dtype=float)
    ref = np.zeros_like(theta) if theta_ref_rad is None else np.asarray(theta_ref_rad, float)
    ref = np.where(np.isfinite(ref), ref, 0.0)
    control = kv_nm_per_rad * (ref - theta) - bv_nm_s_per_rad * np.asarray(theta_dot_rad_s)
    return np.asarray(tau_robot_nm, dtype=float) - control


def frequency_response(tau_rand_nm: np.ndarray, theta_rad: np.ndarray, fs_hz: float,
                       nperseg: int) -> FrequencyResponse:
    """H1 estimate of ``Y_CL`` (tfestimate) inverted to ``Z_CL``, and the coherence."""
    x = np.asarray(tau_rand_nm, dtype=float)
    y = np.asarray(theta_rad, dtype=float)
    kw = {"fs": fs_hz, "nperseg": nperseg, "window": "hann", "detrend": "constant"}
    f, pxx = signal.welch(x, **kw)
    _, pyy = signal.welch(y, **kw)
    _, pxy = signal.csd(x, y, **kw)
    keep = (f > 0) & (f <= RESPONSE_MAX_HZ)
    f, pxx, pyy, pxy = f[keep], pxx[keep], pyy[keep], pxy[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = pxy / pxx                                   # tfestimate: Y_CL = P_xy / P_xx
        coh = np.abs(pxy) ** 2 / (pxx * pyy)
        z = 1.0 / h
    noverlap = nperseg // 2
    n_avg = (x.size - noverlap) // (nperseg - noverlap)
    return FrequencyResponse(f, z, np.nan_to_num(coh, nan=0.0), int(n_avg))


def _wls(f: np.ndarray, z: np.ndarray, coh: np.ndarray, n_avg: int):
    """Weighted LS of ``Re Z = K' - I w^2``, ``Im Z = B' w``: params [K', B', I], cov, chi2."""
    w = 2.0 * np.pi * f
    g2 = np.clip(coh, 1e-6, 1.0 - 1e-9)
    eps = np.sqrt((1.0 - g2) / (2.0 * n_avg * g2))
    sigma = np.abs(z) * eps
    zeros = np.zeros_like(w)
    A = np.vstack([np.column_stack([np.ones_like(w), zeros, -w**2]),
                   np.column_stack([zeros, w, zeros])])
    y = np.concatenate([z.real, z.imag])
    s = np.concatenate([sigma, sigma])
    Aw, yw = A / s[:, None], y / s
    coef, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
    r = yw - Aw @ coef
    dof = max(y.size - 3, 1)
    chi2 = float(r @ r) / dof
    cov = np.linalg.inv(Aw.T @ Aw) * max(chi2, 1.0)
    return coef, cov, chi2


def _check_input(tau_rand: np.ndarray, tau_robot: np.ndarray, resp_f: np.ndarray,
                 pxx: np.ndarray, f_max: float) -> None:
    rms_p = float(np.sqrt(np.mean((tau_rand - tau_rand.mean()) ** 2)))
    rms_r = float(np.sqrt(np.mean(tau_robot ** 2)))
    if not rms_p > MIN_PERTURBATION_NM or rms_p < MIN_PERTURBATION_FRACTION * rms_r:
        raise IdentificationError(
            f"no excitation: the perturbation torque has an RMS of {rms_p:.3g} N m "
            f"against {rms_r:.3g} N m of robot torque; impedance identification needs a "
            f"random torque added to the controller (sec. 3.4.1); check --kv/--bv")
    band = (resp_f > 0) & (resp_f <= f_max) & (pxx > 0)
    if band.sum() < 3:
        return
    lf, lp = np.log10(resp_f[band]), np.log10(pxx[band])
    slope = float(np.polyfit(lf, lp, 1)[0])
    peak = float(pxx[band].max() / np.median(pxx[band]))
    if slope < MIN_INPUT_SPECTRAL_SLOPE or peak > MAX_INPUT_PEAK_RATIO:
        raise IdentificationError(
            f"wrong protocol: the input torque is not broadband over 0-{f_max:g} Hz "
            f"(spectral slope {slope:.2f} decades/decade, peak/median {peak:.3g}); "
            f"impedance identification needs a random torque perturbation (sec. 3.4.1), "
            f"not a ramp or a sine")


def identify_impedance(t_s: np.ndarray, theta_rad: np.ndarray, theta_dot_rad_s: np.ndarray,
                       tau_robot_nm: np.ndarray, *, kv_nm_per_rad: float,
                       bv_nm_s_per_rad: float = 0.0, theta_ref_rad: np.ndarray | None = None,
                       tau_perturbation_nm: np.ndarray | None = None,
                       max_frequency_hz: float = DEFAULT_MAX_FREQUENCY_HZ,
                       segment_s: float | None = None,
                       min_coherence: float = DEFAULT_MIN_COHERENCE,
                       jackknife: bool = True,
                       gravity: GravityParams | None = None) -> ImpedanceFit:
    """Fit ``I, B, K`` of eq. 3.14 to a perturbation run; see the module docstring.

    With ``gravity`` (eq. 3.15) the stiffness its torque adds about the mean angle,
    ``d tau_G / d theta = -l M g sin(theta_mean)``, is taken off ``K`` as well.

    Refuses (:class:`~estimation.errors.IdentificationError`) a run that is too short for
    ``MIN_AVERAGES`` Welch segments, carries no perturbation, is not broadband, or whose
    coherence over the band is too low.
    """
    t = np.asarray(t_s, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    tau_robot = np.asarray(tau_robot_nm, dtype=float)
    for name, value in (("kv_nm_per_rad", kv_nm_per_rad), ("bv_nm_s_per_rad", bv_nm_s_per_rad)):
        if not (math.isfinite(value) and value >= 0.0):
            raise IdentificationError(f"{name} must be a finite number >= 0, got {value!r}")
    n = t.size
    if n < 16:
        raise IdentificationError(f"recording too short: {n} samples")
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    if segment_s is None:
        segment_s = float(np.clip(2.0 * n * dt / 9.0, *SEGMENT_RANGE_S))
    if not (max_frequency_hz > 0 and segment_s > 0 and 0 < min_coherence < 1):
        raise IdentificationError("max_frequency_hz and segment_s must be > 0 and "
                                  "min_coherence in (0, 1)")
    nperseg = int(round(segment_s * fs))
    needed = nperseg * (MIN_AVERAGES + 1) // 2
    if n < needed:
        raise IdentificationError(
            f"recording too short for impedance identification: {n * dt:.3g} s; "
            f"{MIN_AVERAGES} averaged {segment_s:g}-s segments need {needed * dt:.3g} s "
            f"(the thesis records 60 s)")
    if tau_perturbation_nm is not None:
        tau_rand = np.asarray(tau_perturbation_nm, dtype=float)
        source = "tau_perturbation_nm"
    else:
        tau_rand = perturbation_torque(theta, theta_dot_rad_s, tau_robot, kv_nm_per_rad,
                                       bv_nm_s_per_rad, theta_ref_rad)
        source = "tau_robot_nm - control (eq. 3.5)"
    if not (np.isfinite(tau_rand).all() and np.isfinite(theta).all()):
        raise IdentificationError("the perturbation torque or the angle has non-finite values")
    fw, pxx = signal.welch(tau_rand, fs=fs, nperseg=nperseg)
    _check_input(tau_rand, tau_robot, fw, pxx, max_frequency_hz)

    resp = frequency_response(tau_rand, theta, fs, nperseg)
    f, z, coh = resp.frequency_hz, resp.z_cl, resp.coherence
    in_band = f <= max_frequency_hz
    if in_band.sum() < MIN_FIT_BINS:
        raise IdentificationError(
            f"only {int(in_band.sum())} frequency bins up to {max_frequency_hz:g} Hz; "
            f"use longer segments (segment_s) or a wider band")
    mean_coh = float(np.mean(coh[in_band]))
    use = in_band & (coh >= min_coherence) & np.isfinite(z)
    if mean_coh < MIN_MEAN_COHERENCE or use.sum() < MIN_FIT_BINS:
        raise IdentificationError(
            f"coherence too low: mean {mean_coh:.2f} up to {max_frequency_hz:g} Hz, "
            f"{int(use.sum())} bins at >= {min_coherence:g} (need a mean >= "
            f"{MIN_MEAN_COHERENCE:g} and {MIN_FIT_BINS} bins); the angle does not follow the "
            f"perturbation: stronger perturbation, a relaxed subject, or check --kv/--bv")
    coef, cov, chi2 = _wls(f[use], z[use], coh[use], resp.n_averages)
    se = np.sqrt(np.diag(cov))
    k_cl, b_cl, inertia = (float(c) for c in coef)
    wls_se = {"inertia_kg_m2": float(se[2]), "damping_nm_s_per_rad": float(se[1]),
              "stiffness_nm_per_rad": float(se[0])}

    jk: dict[str, float] = {}
    if jackknife:
        jk = _jackknife(tau_rand, theta, fs, nperseg, use, f, max_frequency_hz)
    # one sample of timing ambiguity between the torque and the angle channels:
    # Z e^{-j w dT} ~ (K' - I w^2 + B' dT w^2) + j (B' - K' dT) w, so I moves by B' dT
    # and B' by K' dT; half a sample of that is a bound, added to the statistical error
    timing = {"inertia_kg_m2": abs(b_cl) * dt / 2, "damping_nm_s_per_rad": abs(k_cl) * dt / 2,
              "stiffness_nm_per_rad": 0.0}
    final_se = {k: max(wls_se[k], jk.get(k, 0.0)) + timing[k] for k in wls_se}

    model = inertia * (1j * 2 * np.pi * f[use]) ** 2 + b_cl * 1j * 2 * np.pi * f[use] + k_cl
    resid = np.abs(z[use] - model) ** 2
    spread = np.abs(z[use] - z[use].mean()) ** 2
    r2 = float(1.0 - resid.sum() / spread.sum()) if spread.sum() > 0 else math.nan
    k_gravity = 0.0
    if gravity is not None:
        k_gravity = gravity_torque_slope(float(np.mean(theta)), gravity.mass_kg,
                                         gravity.com_distance_m)
    damping, stiffness = b_cl - bv_nm_s_per_rad, k_cl - kv_nm_per_rad - k_gravity
    if inertia <= 0 or damping < 0 or stiffness < 0:
        raise IdentificationError(
            f"the fit is non-physical (inertia {inertia:.3g} kg m^2, damping {damping:.3g} "
            f"N m s/rad, stiffness {stiffness:.3g} N m/rad after removing K_v = "
            f"{kv_nm_per_rad:g}, B_v = {bv_nm_s_per_rad:g}); check --kv/--bv and the protocol")
    dc = float(np.abs(z[0]))
    return ImpedanceFit(
        inertia_kg_m2=inertia, damping_nm_s_per_rad=damping, stiffness_nm_per_rad=stiffness,
        inertia_se_kg_m2=final_se["inertia_kg_m2"],
        damping_se_nm_s_per_rad=final_se["damping_nm_s_per_rad"],
        stiffness_se_nm_per_rad=final_se["stiffness_nm_per_rad"],
        kv_nm_per_rad=float(kv_nm_per_rad), bv_nm_s_per_rad=float(bv_nm_s_per_rad),
        band_hz=(float(f[use][0]), float(f[use][-1])), n_fit_bins=int(use.sum()),
        mean_coherence=mean_coh, r2=r2, chi2_reduced=chi2,
        stiffness_from_dc_nm_per_rad=dc - kv_nm_per_rad, dc_impedance_nm_per_rad=dc,
        input_source=source, response=resp, jackknife_se=jk, wls_se=wls_se,
        gravity_stiffness_nm_per_rad=k_gravity,
    )


def _jackknife(tau_rand, theta, fs, nperseg, use, f, f_max) -> dict[str, float]:
    """Delete-one-block jackknife standard errors of [K', B', I] over contiguous blocks."""
    n = tau_rand.size
    edges = np.linspace(0, n, JACKKNIFE_BLOCKS + 1).astype(int)
    if n - (edges[1] - edges[0]) < nperseg * (MIN_AVERAGES + 1) // 2:
        return {}
    ests = []
    for j in range(JACKKNIFE_BLOCKS):
        # leave block j out; join the rest (one discontinuity, inside one segment at most)
        keep = np.r_[0:edges[j], edges[j + 1]:n]
        r = frequency_response(tau_rand[keep], theta[keep], fs, nperseg)
        ok = use & (r.coherence > 0) & np.isfinite(r.z_cl)
        if ok.sum() < MIN_FIT_BINS:
            return {}
        coef, _, _ = _wls(r.frequency_hz[ok], r.z_cl[ok], r.coherence[ok], r.n_averages)
        ests.append(coef)
    e = np.asarray(ests)
    J = e.shape[0]
    var = (J - 1) / J * ((e - e.mean(axis=0)) ** 2).sum(axis=0)
    se = np.sqrt(var)
    return {"inertia_kg_m2": float(se[2]), "damping_nm_s_per_rad": float(se[1]),
            "stiffness_nm_per_rad": float(se[0])}
