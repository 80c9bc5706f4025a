"""The reproduction's numerics: the thesis's experiments run on the simulator.

Chapter 4's tests 1-2 (mock-up: lags, Table 3 and its variants) and chapter 5's tests 1-4
(the case-study ankle: eq. 5.1's ``e`` and what it hides), the friction ramp of sec. 3.3.1
and the friction bias of an identification run (sec. 3.4.1), each over several seeds
(mean and standard deviation). No files and no plots here: :mod:`~estimation.reproduce.figures`
draws, :mod:`~estimation.reproduce.report` writes.

Estimator settings. "thesis": momentum ``k_i`` 4 / 0.85, Kalman with the linear
propagation ``x = A x + B u`` (eq. 2.25), all with eq. 3.7's stick test on the robot's
torque (``friction_load = robot``), Q and R of eq. 4.8-4.9 and 4.11-4.12. "talus":
the registry's defaults (extended Kalman propagation, stick test on the net torque) with
:mod:`estimation.intervals` (the point at rest inside what static friction allows); the
"thesis" settings run the estimators alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy import signal

from estimation import metrics
from estimation.estimators import ESTIMATOR_NAMES, estimate_batch
from estimation.model import SAMPLE_TIME_S
from estimation.sim import Simulation, load_subject, run_protocol

DT = SAMPLE_TIME_S
FS = 1.0 / SAMPLE_TIME_S
ESTIMATORS = ESTIMATOR_NAMES
THESIS_SETTINGS: dict[str, dict[str, float]] = {
    "momentum": {"k_i": 4.0, "friction_load": 0.0},
    "kalman": {"propagation": 0.0, "friction_load": 0.0},
    "kalman-momentum": {"friction_load": 0.0},
}
TALUS_SETTINGS: dict[str, dict[str, float]] = {name: {} for name in ESTIMATORS}
SETTINGS = {"thesis": THESIS_SETTINGS, "talus": TALUS_SETTINGS}


# --- helpers --------------------------------------------------------------------------------

def estimate(name: str, res_or_cols, profile, params: dict | None = None, *,
             intervals: bool = False) -> np.ndarray:
    """The estimate over a run; ``intervals``: with Talus's intervals and point at rest
    (:mod:`estimation.intervals`, the "talus" settings), else the estimator alone (the
    thesis's)."""
    cols = res_or_cols
    return estimate_batch(name, profile, cols["theta_rad"], cols["theta_dot_rad_s"],
                          cols["tau_robot_nm"], dt_s=DT, params=params,
                          intervals=intervals).tau_ankle_nm


def peak_lags(est: np.ndarray, ref: np.ndarray, t: np.ndarray, period_s: float = 4.0,
              skip_s: float = 2.0) -> tuple[float, float]:
    """Mean lag of the estimate's maxima and minima behind the reference's, per cycle."""
    out = []
    for sign in (1.0, -1.0):
        lags = []
        start = skip_s
        while start + period_s <= t[-1] + DT:
            m = (t >= start) & (t < start + period_s)
            i = np.flatnonzero(m)[np.argmax(sign * ref[m])]
            w = (t >= t[i] - 0.25 * period_s) & (t < t[i] + 0.5 * period_s)
            j = np.flatnonzero(w)[np.argmax(sign * est[w])]
            if 0 < j - np.flatnonzero(w)[0] < np.count_nonzero(w) - 1:   # a true peak
                lags.append(t[j] - t[i])
            start += period_s
        out.append(float(np.mean(lags)) if lags else math.nan)
    return out[0], out[1]


def impedance_fit(pert: np.ndarray, theta: np.ndarray, kv: float, bv: float,
                  f_lo: float = 0.5, f_hi: float = 6.0, nperseg: int = 8192) -> dict[str, Any]:
    """Ordinary means: H = Pxy/Pxx (scipy csd/welch), least squares of
    1/H = I s^2 + (B + B_v) s + (K + K_v) over f_lo..f_hi."""
    f, pxy = signal.csd(pert, theta, fs=FS, nperseg=nperseg)
    _, pxx = signal.welch(pert, fs=FS, nperseg=nperseg)
    _, coh = signal.coherence(pert, theta, fs=FS, nperseg=nperseg)
    z = pxx / pxy
    band = (f >= f_lo) & (f <= f_hi)
    w = 2.0 * np.pi * f[band]
    a = np.vstack([np.column_stack([-w ** 2, np.zeros_like(w), np.ones_like(w)]),
                   np.column_stack([np.zeros_like(w), w, np.zeros_like(w)])])
    y = np.concatenate([z[band].real, z[band].imag])
    inertia, b_tot, k_tot = np.linalg.lstsq(a, y, rcond=None)[0]
    low = (f > 0) & (f <= 1.0)
    return {"inertia_kg_m2": float(inertia), "damping_nm_s_per_rad": float(b_tot - bv),
            "stiffness_nm_per_rad": float(k_tot - kv),
            "dc_stiffness_nm_per_rad": float(np.mean(np.abs(z[low]))) - kv,
            "coherence_mean_below_6hz": float(np.mean(coh[(f > 0) & (f <= 6.0)])),
            "f": f, "z": z, "coh": coh}


def _ms(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.nanmean(a)), float(np.nanstd(a))



# --- the experiments -------------------------------------------------------------------------

def chapter4_test1(seeds: list[int]) -> dict[str, Any]:
    """Sec. 4.2: lags and amplitude of each estimate against the load cell, K_v 90."""
    rows: dict[str, dict[str, list[float]]] = {}
    variants = [("momentum k_i=4", "momentum", {"k_i": 4.0, "friction_load": 0.0}),
                ("momentum k_i=0.85", "momentum", {"k_i": 0.85, "friction_load": 0.0}),
                ("kalman", "kalman", THESIS_SETTINGS["kalman"]),
                ("kalman-momentum", "kalman-momentum", THESIS_SETTINGS["kalman-momentum"])]
    keep: dict[str, np.ndarray] = {}
    for seed in seeds:
        res = run_protocol("mockup-test1", seed=seed)
        c = res.columns
        ok = c["t_s"] >= 2.0
        for label, name, params in variants:
            est = estimate(name, c, res.profile, params)
            lag_max, lag_min = peak_lags(est, c["tau_ext_nm"], c["t_s"])
            r = rows.setdefault(label, {"lag_s": [], "lag_max_s": [], "lag_min_s": [],
                                        "amplitude_ratio": [], "rmse_nm": []})
            r["lag_s"].append(metrics.time_lag_s(est[ok], c["tau_ext_nm"][ok], DT))
            r["lag_max_s"].append(lag_max)
            r["lag_min_s"].append(lag_min)
            r["amplitude_ratio"].append(float(np.ptp(est[ok]) / np.ptp(c["tau_ext_nm"][ok])))
            r["rmse_nm"].append(metrics.rmse(est[ok], c["tau_ext_nm"][ok]))
            if seed == seeds[0]:
                keep[label] = est
        if seed == seeds[0]:
            keep["t_s"], keep["tau_ext_nm"] = c["t_s"], c["tau_ext_nm"]
            keep["tau_robot_nm"] = c["tau_robot_nm"]
    return {"rows": {k: {m: _ms(v) for m, v in r.items()} for k, r in rows.items()},
            "trace": keep}


def table3(seeds: list[int], *, friction: bool = True, friction_scale: float = 1.0,
           settings: str = "thesis", plant_change: Callable | None = None,
           profile_change: Callable | None = None) -> dict[str, list[tuple[float, float]]]:
    """Sec. 4.3: RMSE (eq. 4.13) per phase of mock-up test 2, mean and sd over seeds."""
    acc: dict[str, list[list[float]]] = {name: [[], [], []] for name in ESTIMATORS}
    for seed in seeds:
        sim = Simulation("mockup-test2", seed=seed, friction=friction,
                         friction_scale=friction_scale)
        if plant_change is not None:
            sim = Simulation("mockup-test2", seed=seed, plant=plant_change(sim.plant))
        c = sim.run_all()
        prof = sim.profile if profile_change is None else profile_change(sim.profile)
        for name in ESTIMATORS:
            est = estimate(name, c, prof, SETTINGS[settings][name],
                           intervals=settings == "talus")
            for i, label in enumerate("123"):
                m = c["phase"] == label
                acc[name][i].append(metrics.rmse(est[m], c["tau_ext_nm"][m]))
    return {name: [_ms(v) for v in acc[name]] for name in ESTIMATORS}


def kalman_variants(seeds: list[int]) -> dict[str, list[tuple[float, float]]]:
    """Table 3's Kalman row for the 2 x 2 of propagation (linear / extended) and stick test."""
    out: dict[str, list[list[float]]] = {}
    for seed in seeds:
        res = run_protocol("mockup-test2", seed=seed)
        c = res.columns
        for prop, pname in ((0.0, "linear"), (1.0, "extended")):
            for load, lname in ((0.0, "robot"), (1.0, "net")):
                est = estimate("kalman", c, res.profile,
                               {"propagation": prop, "friction_load": load})
                acc = out.setdefault(f"{pname} propagation, stick test on {lname} torque",
                                     [[], [], []])
                for i, label in enumerate("123"):
                    m = c["phase"] == label
                    acc[i].append(metrics.rmse(est[m], c["tau_ext_nm"][m]))
    return {k: [_ms(v) for v in acc] for k, acc in out.items()}


def chapter5(seeds: list[int], settings: str = "thesis", subject=None,
             stiffness_rise: float | None = None, friction_scale: float = 1.0,
             tests: tuple[int, ...] = (1, 2, 3, 4), intervals: bool | None = None
             ) -> dict[str, Any]:
    """Sec. 5.2-5.5 with the Kalman filter: e of eq. 5.1 per phase, and what it hides.

    ``intervals``: with :mod:`estimation.intervals` (default: with the "talus" settings).
    """
    if intervals is None:
        intervals = settings == "talus"
    out: dict[str, Any] = {}
    subj = load_subject(subject)
    if stiffness_rise is not None:
        subj = replace(subj, stiffness_rise=stiffness_rise, damping_rise=stiffness_rise / 2)
    for test in tests:
        name = f"ankle-test{test}"
        per: dict[str, dict[str, list[float]]] = {}
        for seed in seeds:
            res = run_protocol(name, subject=subj, seed=seed, friction_scale=friction_scale)
            c = res.columns
            est = estimate("kalman", c, res.profile, SETTINGS[settings]["kalman"],
                           intervals=intervals)
            k = res.profile.stiffness_nm_per_rad
            for label in dict.fromkeys(c["phase"]):
                m = c["phase"] == label
                rise = (c["tau_active_true_nm"] - c["tau_voluntary_true_nm"])[m]
                d = per.setdefault(label, {k_: [] for k_ in (
                    "e_estimate_pct", "e_truth_pct", "rmse_nm", "peak_estimate_nm",
                    "peak_passive_true_nm", "rms_robot_nm", "rms_ankle_true_nm",
                    "stuck_fraction", "rms_impedance_rise_nm", "active_split_error_nm")})
                d["e_estimate_pct"].append(metrics.rms_error_percent(est[m],
                                                                     c["tau_robot_nm"][m]))
                d["e_truth_pct"].append(metrics.rms_error_percent(c["tau_ext_nm"][m],
                                                                  c["tau_robot_nm"][m]))
                d["rmse_nm"].append(metrics.rmse(est[m], c["tau_ext_nm"][m]))
                d["peak_estimate_nm"].append(float(np.max(np.abs(est[m][2000:]))))
                d["peak_passive_true_nm"].append(float(np.max(np.abs(
                    c["tau_passive_true_nm"][m]))))
                d["rms_robot_nm"].append(metrics.rms(c["tau_robot_nm"][m]))
                d["rms_ankle_true_nm"].append(metrics.rms(c["tau_ext_nm"][m]))
                d["stuck_fraction"].append(float(np.mean(c["theta_dot_true_rad_s"][m] == 0.0)))
                d["rms_impedance_rise_nm"].append(metrics.rms(rise))
                est_active = est[m] + k * c["theta_rad"][m]
                d["active_split_error_nm"].append(metrics.rmse(
                    est_active, c["tau_voluntary_true_nm"][m]))
            if seed == seeds[0]:
                trace = {key: c[key] for key in ("t_s", "theta_rad", "theta_ref_rad",
                                                 "tau_robot_nm", "tau_ext_nm", "phase",
                                                 "tau_passive_true_nm")}
                trace["estimate"] = est
        out[name] = {"phases": {lab: {k_: _ms(v) for k_, v in d.items()}
                                for lab, d in per.items()}, "trace": trace}
    return out


def friction_ramp(seed: int = 0) -> dict[str, Any]:
    """Sec. 3.3.1: the ramp of eq. 3.8 identified (estimation.identify), and fig. 8's range."""
    from estimation.identify.friction import identify_friction

    res = run_protocol("friction-ramp", seed=seed)
    c = res.columns
    fit = identify_friction(c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"],
                            inertia_kg_m2=res.plant.inertia_kg_m2)
    chk = run_protocol("friction-check", seed=seed).columns
    fr = chk["tau_friction_true_nm"][chk["t_s"] >= 1.0]
    return {"static_nm": fit.static_nm, "coulomb_nm": fit.coulomb_nm,
            "viscous_nm_s_per_rad": fit.viscous_nm_s_per_rad,
            "coulomb_eq_3_10_nm": fit.coulomb_naive_nm,
            "line_slope_rad_per_s2": fit.line_slope_rad_per_s2,
            "velocity_line": dict(fit.velocity_line),
            "check_friction_min_nm": float(fr.min()), "check_friction_max_nm": float(fr.max()),
            "check_stuck_fraction": float(np.mean(chk["theta_dot_true_rad_s"] == 0.0))}


def friction_split(seeds: list[int]) -> dict[str, Any]:
    """Kalman error on mock-up test 2 where the joint is slow (|v| <= delta) and elsewhere."""
    slow, fast, frac = [], [], []
    for seed in seeds:
        res = run_protocol("mockup-test2", seed=seed)
        c = res.columns
        est = estimate("kalman", c, res.profile, THESIS_SETTINGS["kalman"])
        err = est - c["tau_ext_nm"]
        s = np.abs(c["theta_dot_true_rad_s"]) <= res.profile.friction.stick_velocity_rad_s
        slow.append(metrics.rms(err[s]))
        fast.append(metrics.rms(err[~s]))
        frac.append(float(np.mean(s)))
    return {"rms_error_slow_nm": _ms(slow), "rms_error_fast_nm": _ms(fast),
            "slow_fraction": _ms(frac)}


def friction_bias(seed: int = 0, scales: tuple[float, ...] = (0.0, 0.1, 0.25, 1.0)
                  ) -> dict[str, Any]:
    """The identification run of sec. 3.4.1 with friction scaled, analysed by ordinary means."""
    out = {}
    for scale in scales:
        label = "friction off" if scale == 0.0 else (
            "friction on" if scale == 1.0 else f"friction x{scale:g}")
        res = run_protocol("identification", seed=seed, friction=scale > 0.0,
                           friction_scale=scale if scale > 0.0 else 1.0)
        c = res.columns
        fit = impedance_fit(c["tau_perturbation_nm"], c["theta_rad"], 5.0, 0.0)
        fit["truth"] = {"inertia_kg_m2": res.profile.inertia_kg_m2,
                        "damping_nm_s_per_rad": res.profile.damping_nm_s_per_rad,
                        "stiffness_nm_per_rad": res.profile.stiffness_nm_per_rad}
        fit["stuck_fraction"] = float(np.mean(c["theta_dot_true_rad_s"] == 0.0))
        fit["scale"] = scale
        out[label] = fit
    return out
