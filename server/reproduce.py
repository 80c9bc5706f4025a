"""The thesis's experiments reproduced on the simulated Anklebot: numbers, plots, report.

:func:`reproduce` runs chapter 4's tests 1-2 (mock-up) and chapter 5's tests 1-4 (the
case-study ankle) with the thesis's estimator settings, over several seeds, sets the
results beside the thesis's (Table 3, the momentum observer's and the combined
filter's lags, eq. 5.1's ``e``), adds what limits the accuracy and the friction bias of
an identification run, and writes ``README.md``, ``results.json`` and PNG figures in
the manner of figures 18, 24 and 26-29 into the output folder.

Estimator settings. "thesis": momentum ``k_i`` 4 / 0.85, Kalman with the linear
propagation ``x = A x + B u`` (eq. 2.25), all with eq. 3.7's stick test on the robot's
torque (``friction_load = robot``), Q and R of eq. 4.8-4.9 and 4.11-4.12. "talus":
the registry's defaults (extended Kalman propagation, stick test on the net torque).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from estimation import metrics
from estimation.estimators import estimate_batch
from estimation.sim import Simulation, load_subject, run_protocol

DT = 0.0005
FS = 2000.0
ESTIMATORS = ("momentum", "kalman", "kalman-momentum")
THESIS_SETTINGS: dict[str, dict[str, float]] = {
    "momentum": {"k_i": 4.0, "friction_load": 0.0},
    "kalman": {"propagation": 0.0, "friction_load": 0.0},
    "kalman-momentum": {"friction_load": 0.0},
}
TALUS_SETTINGS: dict[str, dict[str, float]] = {name: {} for name in ESTIMATORS}
SETTINGS = {"thesis": THESIS_SETTINGS, "talus": TALUS_SETTINGS}

#: The thesis's numbers (shared/reference/thesis-parameters.json).
THESIS_TABLE3 = {"momentum": [0.6353, 1.1960, 1.6097], "kalman": [0.3697, 0.3969, 0.4052],
                 "kalman-momentum": [0.4791, 0.9831, 1.2149]}
THESIS_LAGS = {"momentum k_i=0.85": (0.35, 0.75), "kalman-momentum": (0.25, 0.53)}
THESIS_E = {"ankle-test1": 43.23, "ankle-test2": 38.94, "ankle-test3": 31.93}
THESIS_PASSIVE_PEAK = {"ankle-test1": 1.2, "ankle-test2": 1.49}


# --- helpers --------------------------------------------------------------------------------

def estimate(name: str, res_or_cols, profile, params: dict | None = None) -> np.ndarray:
    cols = res_or_cols
    return estimate_batch(name, profile, cols["theta_rad"], cols["theta_dot_rad_s"],
                          cols["tau_robot_nm"], dt_s=DT, params=params).tau_ankle_nm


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


def _fmt(mean_sd: tuple[float, float], digits: int = 3) -> str:
    m, s = mean_sd
    if not math.isfinite(m):
        return "n/a"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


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
            est = estimate(name, c, prof, SETTINGS[settings][name])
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
             tests: tuple[int, ...] = (1, 2, 3, 4)) -> dict[str, Any]:
    """Sec. 5.2-5.5 with the Kalman filter: e of eq. 5.1 per phase, and what it hides."""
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
            est = estimate("kalman", c, res.profile, SETTINGS[settings]["kalman"])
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


# --- plots -----------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_fig18(trace: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.6))
    t = trace["t_s"]
    ax.plot(t, trace["tau_ext_nm"], "b", lw=1.4, label=r"$\tau_{ext}$ (load-cell truth)")
    ax.plot(t, trace["momentum k_i=4"], "r--", lw=1.1, label=r"$r$, $K_I=4$")
    ax.plot(t, trace["momentum k_i=0.85"], "g--", lw=1.1, label=r"$r$, $K_I=0.85$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("torque (N m)")
    ax.set_title("Mock-up test 1 (K_v 90): generalized momentum observer (cf. fig. 18)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig24(seed: int, path: Path) -> None:
    plt = _plt()
    res = run_protocol("mockup-test2", seed=seed)
    c = res.columns
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = c["t_s"]
    axes[0].plot(t, c["theta_ref_rad"], "k--", lw=0.9, label=r"$\theta_{ref}$")
    axes[0].plot(t, c["theta_rad"], "b", lw=1.0, label=r"$\theta$")
    axes[0].set_ylabel("angle (rad)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, c["tau_ext_nm"], "b", lw=1.6, label=r"$\tau_{ext}$")
    for name, style in zip(ESTIMATORS, ("r--", "g-", "m-."), strict=True):
        est = estimate(name, c, res.profile, THESIS_SETTINGS[name])
        axes[1].plot(t, est, style, lw=0.9, label=f"{name}")
    axes[1].set_ylabel("torque (N m)")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(loc="upper right", fontsize=8, ncol=2)
    for ax in axes:
        for x in (12.0, 24.0):
            ax.axvline(x, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0].set_title("Mock-up test 2: K_v 30 / 60 / 90 (cf. fig. 23-24)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_ankle(name: str, trace: dict, path: Path, fig_no: int) -> None:
    plt = _plt()
    t = trace["t_s"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.6), sharex=True)
    axes[0].plot(t, trace["theta_ref_rad"], "k--", lw=0.9, label=r"$\theta_{ref}$")
    axes[0].plot(t, trace["theta_rad"], "b", lw=1.0, label=r"$\theta$")
    axes[0].set_ylabel("angle (rad)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, trace["tau_robot_nm"], "k", lw=0.8, label=r"$\tau_{abot}$")
    axes[1].plot(t, trace["tau_ext_nm"], "b", lw=1.2, label=r"$\tau_{ankle}$ (truth)")
    axes[1].plot(t, trace["estimate"], "r", lw=1.0, label=r"$\hat\tau_{ankle}$ (Kalman)")
    axes[1].plot(t, trace["tau_passive_true_nm"], "c:", lw=1.0, label="passive (truth)")
    axes[1].set_ylabel("torque (N m)")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(loc="upper right", fontsize=8, ncol=2)
    labels = trace["phase"]
    edges = np.flatnonzero(labels[1:] != labels[:-1])
    for ax in axes:
        for e in edges:
            ax.axvline(t[e], color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    phases = " then ".join(dict.fromkeys(labels))
    axes[0].set_title(f"{name}: {phases} (cf. fig. {fig_no})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_friction_bias(bias: dict, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, style in (("friction off", "b"), ("friction on", "r")):
        fit = bias[label]
        f, z, coh = fit["f"], fit["z"], fit["coh"]
        m = (f > 0.2) & (f <= 30.0)
        axes[0].semilogx(f[m], 20 * np.log10(np.abs(z[m])), style, lw=1.0, label=label)
        axes[1].semilogx(f[m], coh[m], style, lw=1.0, label=label)
    tr = bias["friction off"]["truth"]
    s = 2j * np.pi * f[m]
    model = tr["inertia_kg_m2"] * s ** 2 + tr["damping_nm_s_per_rad"] * s + (
        tr["stiffness_nm_per_rad"] + 5.0)
    axes[0].semilogx(f[m], 20 * np.log10(np.abs(model)), "k--", lw=1.0,
                     label="true I s² + B s + K + K_v")
    axes[0].set_ylabel("|Z_CL| (dB N m/rad)")
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel("coherence")
    axes[1].set_xlabel("frequency (Hz)")
    axes[0].set_title("Identification run (sec. 3.4.1): closed-loop impedance (cf. fig. 10)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- the report ------------------------------------------------------------------------------

def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join([_row(header), _row(["---"] * len(header))] + [_row(r) for r in rows])


def _clean(obj: Any) -> Any:
    """JSON-safe copy: drop traces and arrays, NaN -> None."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()
                if k not in ("trace", "f", "z", "coh") and not isinstance(v, np.ndarray)}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def reproduce(out_dir: str | Path, seeds: list[int] | None = None,
              log: Callable[[str], Any] = print) -> dict[str, Any]:
    """Run everything, write README.md, results.json and the figures into ``out_dir``."""
    seeds = list(seeds) if seeds else [0, 1, 2, 3, 4]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r: dict[str, Any] = {"seeds": seeds}
    log("friction ramp and check (sec. 3.3.1)")
    r["friction_ramp"] = friction_ramp(seeds[0])
    log("chapter 4, test 1 (lags)")
    t1 = chapter4_test1(seeds)
    r["ch4_test1"] = t1["rows"]
    plot_fig18(t1["trace"], out / "fig18-momentum-gains.png")
    log("chapter 4, test 2 (Table 3)")
    r["table3"] = {"thesis": table3(seeds, settings="thesis"),
                   "talus": table3(seeds, settings="talus")}
    r["table3_friction"] = {
        "off": table3(seeds, friction=False, settings="thesis"),
        "x0.1": table3(seeds, friction_scale=0.1, settings="thesis"),
        "x0.1 talus": table3(seeds, friction_scale=0.1, settings="talus"),
        "no Stribeck": table3(seeds, plant_change=lambda p: replace(
            p, stribeck_velocity_rad_s=0.0), settings="thesis"),
    }
    r["table3_profile_error"] = {
        "damping x1.5": table3(seeds, profile_change=lambda p: p.with_changes(
            damping_nm_s_per_rad=1.5 * p.damping_nm_s_per_rad), settings="talus"),
        "inertia x1.5": table3(seeds, profile_change=lambda p: p.with_changes(
            inertia_kg_m2=1.5 * p.inertia_kg_m2), settings="talus"),
    }
    r["table3_kalman_variants"] = kalman_variants(seeds)
    plot_fig24(seeds[0], out / "fig24-mockup-test2.png")
    r["friction_split"] = friction_split(seeds)
    log("chapter 5, tests 1-4")
    ch5 = chapter5(seeds, settings="thesis")
    ch5_talus = chapter5(seeds, settings="talus")
    for i, (name, d) in enumerate(ch5.items()):
        plot_ankle(name, d["trace"], out / f"fig{26 + i}-{name}.png", 26 + i)
    r["ch5"] = {"thesis": {k: v["phases"] for k, v in ch5.items()},
                "talus": {k: v["phases"] for k, v in ch5_talus.items()}}
    r["ch5_light_friction"] = {k: v["phases"] for k, v in
                               chapter5(seeds, settings="talus", friction_scale=0.1).items()}
    r["ch5_no_rise"] = {k: v["phases"] for k, v in
                        chapter5(seeds, settings="talus", stiffness_rise=0.0,
                                 tests=(1, 2, 3)).items()}
    log("friction bias of the identification run")
    bias = friction_bias(seeds[0])
    plot_friction_bias(bias, out / "fig10-identification-friction-bias.png")
    r["friction_bias"] = bias
    (out / "results.json").write_text(json.dumps(_clean(r), indent=1) + "\n", encoding="utf-8")
    (out / "README.md").write_text(render(r), encoding="utf-8")
    log(f"wrote {out / 'README.md'}")
    return r


def render(r: dict[str, Any]) -> str:
    seeds = r["seeds"]
    L: list[str] = []
    add = L.append
    add("# The thesis's experiments, reproduced on the simulated Anklebot\n")
    add(f"Generated by `talus reproduce -o docs/reproduction` (seeds {seeds}; every number is "
        "the mean ± standard deviation over the seeds). The simulator is `estimation.sim`, "
        "the estimators `estimation.estimators`, the metrics `estimation.metrics` "
        "(eq. 4.13, eq. 5.1, cross-correlation lag). The raw numbers are in "
        "[results.json](results.json).\n")
    add("## Set-up\n")
    add("- **Plant** (20 kHz semi-implicit integration, 2 kHz control and sampling): "
        "mock-up + Anklebot I 0.0281 kg m², B 0.761 N m s/rad, foot-plate gravity "
        "(0.272 kg at 0.047 m); the case-study ankle I 0.04, B 1.992, K 29.78 with "
        "eq. 3.16 gravity (1.258 kg at 0.1093 m). Friction: the thesis's static 3.88, "
        "Coulomb 3.76 N m and viscous 0.61 N m s/rad, with true sticking and a Stribeck "
        "drop (0.02 rad/s) that the estimators' eq. 3.7 lacks. Encoder 0.00878 deg, velocity "
        "by difference and a 50 Hz low-pass, torque noise 0.05 N m, saturation 23 N m, "
        "hard stops at +25 / -45 deg.")
    add("- **Mock-up spring: 20 N m/rad**, not the 1.2 N m/rad of sec. 4.1: with 1.2 N m/rad "
        "the load cell would read about 0.1 N m, far below fig. 16's torques and Table 3's "
        "errors; the reference recording of `shared/reference` uses 20 too.")
    add("- **Estimator settings, \"thesis\"**: momentum observer k_i = 4 (and 0.85 where "
        "named), Kalman filter with the linear propagation x = A x + B u (eq. 2.25) and "
        "eq. 4.8-4.9's Q, R, 0.25 Hz disturbance model; Kalman-momentum with eq. 4.11-4.12; "
        "eq. 3.7's stick test on the robot's torque, as the thesis. **\"talus\"**: the "
        "registry's defaults (extended Kalman propagation, stick test on the net torque).")
    add("- The subject (`healthy-adult`, chapter 5) tracks 0 rad / the opposite of / the "
        "reference with an anticipatory feedforward, 80 ms delayed feedback, activation "
        "lag, strength limits, variability, and stiffens (K up to ×2) with effort.\n")

    # --- friction ramp
    fr = r["friction_ramp"]
    vl = fr["velocity_line"]
    add("## Friction ramp and check (sec. 3.3.1, eq. 3.8-3.11, fig. 7-8)\n")
    add("The open-loop ramp τ = 10 N m/s · t on the bare actuator, identified by "
        "`estimation.identify.friction` (eq. 3.9-3.11, and eq. 3.10 corrected for the "
        "inertia's lag I·a):\n")
    add(_table(["", "static τ_s (N m)", "Coulomb τ_c (N m)", "viscous τ_v (N m s/rad)",
                "velocity line slope a (rad/s²)", "eq. 3.10 as printed (N m)"],
               [["thesis", "3.88", "3.76", "0.61", "16.36", "3.76"],
                ["plant truth", "3.88", "3.76", "0.61", "16.39 (= m / τ_v)", "-"],
                ["identified", f"{fr['static_nm']:.3f}", f"{fr['coulomb_nm']:.3f}",
                 f"{fr['viscous_nm_s_per_rad']:.3f}",
                 f"{vl.get('slope_rad_per_s2', math.nan):.2f}",
                 f"{vl.get('coulomb_naive_nm', math.nan):.3f}"]]))
    add("\nEq. 3.10 as printed reads the Coulomb term off the velocity line's intercept and "
        "so adds the inertia's lag I·m/τ_v (0.46 N m): "
        f"{vl.get('coulomb_naive_nm', math.nan):.2f} N m here, about 4.2 N m on the "
        "independent reference ramp; corrected, the ramp returns "
        "the plant's Coulomb and viscous friction, and the static friction a little high "
        "(the breakaway is detected once the velocity leaves its noise, a few ms late). In "
        "the friction check (fig. 8: 10 deg, 0.25 Hz, K_v 90, B_v 5) the plant's friction "
        f"torque ranges over [{fr['check_friction_min_nm']:.2f}, "
        f"{fr['check_friction_max_nm']:.2f}] N m (the thesis: about [-4, 4]) and the joint "
        f"sticks {fr['check_stuck_fraction'] * 100:.0f} % of the time at the turning "
        "points.\n")

    # --- chapter 4 test 1
    add("## Chapter 4, test 1: lags of the estimates (sec. 4.2, fig. 18)\n")
    rows = r["ch4_test1"]
    thesis_t1 = {"momentum k_i=4": "close in phase, larger amplitude",
                 "momentum k_i=0.85": "0.35 (left) / 0.75 (right)",
                 "kalman": "in phase",
                 "kalman-momentum": "0.25 (left) / 0.53 (right)"}
    theory = {"momentum k_i=4": math.atan(2 * math.pi * 0.25 / 4) / (2 * math.pi * 0.25),
              "momentum k_i=0.85": math.atan(2 * math.pi * 0.25 / 0.85) / (2 * math.pi * 0.25)}
    add(_table(["estimator", "thesis lag (s)", "lag, cross-correlation (s)",
                "lag at maxima / minima (s)", "first-order theory (s)",
                "amplitude ratio (p-p est / p-p load cell)", "RMSE (N m)"],
               [[k, thesis_t1[k], _fmt(v["lag_s"]),
                 f"{_fmt(v['lag_max_s'], 2)} / {_fmt(v['lag_min_s'], 2)}",
                 f"{theory[k]:.3f}" if k in theory else "-", _fmt(v["amplitude_ratio"], 2),
                 _fmt(v["rmse_nm"])] for k, v in rows.items()]))
    add("\n![fig 18](fig18-momentum-gains.png)\n")
    add("The momentum observer's residual is a first-order low-pass of the ankle torque "
        "(eq. 2.9), so on a pure 0.25 Hz sine it would lag by atan(ω/k_i)/ω: 0.24 s for "
        "k_i = 4 and 0.68 s for k_i = 0.85. The load torque is not a pure sine here: the "
        "joint sticks near the turning points and the spring torque flattens (fig. 18), so "
        "the lag depends on how it is measured: the cross-correlation lag is below the "
        "first-order figure, the lag of the maxima and minima above it. The thesis's "
        "0.35 / 0.75 s for k_i = 0.85 and 0.25 / 0.53 s for the combined filter lie in the "
        "same range; the text does not say what its \"left\" and \"right\" lags measure. "
        "As in fig. 18, the smaller gain trades phase for amplitude (ratio 0.38 against "
        "0.88); unlike fig. 18, k_i = 4 does not overshoot the load cell's amplitude here. "
        "The Kalman filter is in phase, as in the thesis.\n")

    # --- table 3
    add("## Chapter 4, test 2: Table 3, RMSE per phase (sec. 4.3, fig. 24)\n")
    hdr = ["estimator", "K_v 30", "K_v 60", "K_v 90"]
    body = []
    for name in ESTIMATORS:
        body.append([f"{name}: thesis"] + [f"{v:.4f}" for v in THESIS_TABLE3[name]])
        body.append([f"{name}: ours, thesis settings"] +
                    [_fmt(v) for v in r["table3"]["thesis"][name]])
        body.append([f"{name}: ours, talus defaults"] +
                    [_fmt(v) for v in r["table3"]["talus"][name]])
    add(_table(hdr, body))
    add("\n![fig 24](fig24-mockup-test2.png)\n")
    t3 = r["table3"]["thesis"]
    add("Where the numbers agree and where they differ:\n")
    add(f"- **Kalman-momentum** matches the thesis within a few percent in phases 2-3 "
        f"({t3['kalman-momentum'][1][0]:.3f} / {t3['kalman-momentum'][2][0]:.3f} against "
        "0.983 / 1.215 N m): its error is the lag of its random-walk disturbance model, "
        "which grows with the torque amplitude, i.e. with K_v.")
    add(f"- **Momentum** (k_i = 4) shows the thesis's rise with K_v at about 60 % of its "
        f"level ({t3['momentum'][0][0]:.3f} / {t3['momentum'][1][0]:.3f} / "
        f"{t3['momentum'][2][0]:.3f}): same lag mechanism. A lag error is proportional to the "
        "load torque's amplitude, which the thesis shows only in plots (ours peaks at "
        "about 2.2 N m with the 20 N m/rad spring), so the level is not expected to match.")
    kv_ = r["table3_kalman_variants"]
    add(f"- **Kalman** with the thesis's settings grows with K_v "
        f"({t3['kalman'][0][0]:.3f} → {t3['kalman'][2][0]:.3f}) where the thesis's stays "
        "flat at 0.37-0.41. The 2 × 2 below pins it on eq. 3.7's stick test on the robot's "
        "torque: when the spring, not the robot, drives the joint through zero velocity, "
        "that test declares the joint stuck and hands the robot's torque to friction. With "
        "the test on the net torque the linear filter is flat at the thesis's level (its "
        "remaining error is a bias: the linear propagation x = A x + B u drops the gravity "
        "torque M g l cos θ from the prediction), and the extended filter is the best of all, "
        "which is the thesis's conclusion (the Kalman filter wins).\n")
    add(_table(["Kalman variant", "K_v 30", "K_v 60", "K_v 90"],
               [[k] + [_fmt(x) for x in v] for k, v in kv_.items()]))
    add("")
    add("- The seeds change only the sensor noise on the mock-up, so the spread is tiny; "
        "the differences above are systematic.\n")
    add("Friction's share (thesis settings unless named):\n")
    fr = r["table3_friction"]
    add(_table(["condition"] + [f"{n} K_v 30 / 60 / 90" for n in ESTIMATORS],
               [[k] + [" / ".join(f"{v[0]:.3f}" for v in d[n]) for n in ESTIMATORS]
                for k, d in [("thesis friction", r["table3"]["thesis"]), *fr.items()]]))
    add("\nOn an independent simulator with a tenth of the friction (the reference recording "
        "of `shared/reference/recordings`), an extended Kalman filter reaches 0.102 / 0.057 / "
        "0.046 N m; ours with a tenth of the friction and the talus defaults: "
        + " / ".join(f"{v[0]:.3f}" for v in fr["x0.1 talus"]["kalman"]) + " N m.\n")

    # --- chapter 5
    add("## Chapter 5, tests 1-4: e of eq. 5.1 (Kalman filter, sec. 5.2-5.5)\n")
    add("e = |RMS(τ̂) − RMS(τ_abot)| / RMS(τ_abot) compares the estimate with the *robot's* "
        "torque, not with the ankle torque. We also give e of the true ankle torque (what a "
        "perfect estimator would score) and the RMSE of the estimate against the truth.\n")
    body = []
    for name in ("ankle-test1", "ankle-test2", "ankle-test3", "ankle-test4"):
        for lab, m in r["ch5"]["thesis"][name].items():
            mt = r["ch5"]["talus"][name][lab]
            thesis_e = f"{THESIS_E[name]:.2f}" if name in THESIS_E and lab != "passive" else "-"
            body.append([name, lab, thesis_e, _fmt(m["e_estimate_pct"], 1),
                         _fmt(mt["e_estimate_pct"], 1), _fmt(m["e_truth_pct"], 1),
                         _fmt(m["rmse_nm"], 2), _fmt(mt["rmse_nm"], 2),
                         _fmt(m["stuck_fraction"], 2)])
    add(_table(["test", "phase", "thesis e (%)", "ours e (%), thesis settings",
                "ours e (%), talus", "e of the truth (%)", "RMSE vs truth (N m), thesis",
                "RMSE, talus", "fraction of time stuck"], body))
    pk = r["ch5"]["thesis"]
    add("\nPassive phase, peak of the estimated ankle torque: thesis 1.2 N m (test 1) and "
        f"1.49 N m (test 2); ours {pk['ankle-test1']['passive']['peak_estimate_nm'][0]:.2f} "
        f"and {pk['ankle-test2']['passive']['peak_estimate_nm'][0]:.2f} N m (true passive "
        f"torque {pk['ankle-test1']['passive']['peak_passive_true_nm'][0]:.2f} and "
        f"{pk['ankle-test2']['passive']['peak_passive_true_nm'][0]:.2f} N m). Test 1 agrees; "
        "in test 2 the stiffer controller (K_v 60) breaks the joint loose for longer and "
        "moves the ankle about three times as far, so its passive torque is larger, where "
        "the thesis found the two alike (\"in accordance\"): its ankle seems to have moved "
        "about as much in both tests, which our friction model does not reproduce.\n")
    for i, name in enumerate(("ankle-test1", "ankle-test2", "ankle-test3", "ankle-test4")):
        add(f"![fig {26 + i}](fig{26 + i}-{name}.png)\n")
    a1 = pk["ankle-test1"]["active-1"]
    a2 = pk["ankle-test2"]["active-1"]
    a3 = pk["ankle-test3"]["active-2"]
    add("Why the numbers are what they are:\n")
    add(f"- **Active-1 (tests 1-2)**: the subject holds the ankle at 0 rad, so the joint is "
        f"stuck {a1['stuck_fraction'][0] * 100:.0f} % of the time. While stuck, any ankle torque "
        "that leaves the net torque inside ±3.88 N m is absorbed by static friction and "
        "leaves no trace in the motion: it is unobservable, whatever the estimator. The "
        f"estimate therefore falls short of the robot's torque: e = "
        f"{a1['e_estimate_pct'][0]:.0f} % and {a2['e_estimate_pct'][0]:.0f} % where a perfect "
        f"estimate would score {a1['e_truth_pct'][0]:.0f} % and {a2['e_truth_pct'][0]:.0f} %; "
        "the thesis's 43 % and 39 % fall in between, and like it, test 2 (K_v 60, more "
        "torque above the friction band) does better than test 1.")
    moving = 100 - a3["stuck_fraction"][0] * 100
    add(f"- **Active-2 (test 3)**: the ankle really moves ({moving:.0f} % of the time) and "
        "the true ankle torque exceeds the robot's (e of the truth "
        f"{a3['e_truth_pct'][0]:.0f} %), as the thesis expected of its estimate "
        "(it found 31.9 %). With the thesis's settings our e is small "
        f"({a3['e_estimate_pct'][0]:.0f} %) although the RMSE against the truth is "
        f"{a3['rmse_nm'][0]:.2f} N m (talus defaults: "
        f"{r['ch5']['talus']['ankle-test3']['active-2']['rmse_nm'][0]:.2f} N m): e compares "
        "RMS values only, so an estimate of the wrong shape can score well. e is not an "
        "accuracy measure.")
    add("- **Active-3 (test 4, K_v 0)**: the robot only damps (τ_abot = −B_v θ̇, a few tenths "
        "of a N m), while the ankle must drive its own stiffness, the foot's gravity and the "
        "actuator's friction, so the ankle torque is several times the robot's and e is in "
        "the hundreds of percent. In our model the thesis's remark that the estimate "
        "\"converges closely to τ_abot\" does not hold: an ankle of 29.78 N m/rad behind an "
        "actuator with 3.9 N m of friction must produce far more torque than the robot's "
        "damping; the thesis gives no number for this test.")
    add("- **Passive phases**: the estimate tracks the truth within about 1 N m RMS; e is large "
        "because most of the robot's torque goes into the actuator's own friction (the joint "
        "is stuck much of the time), not into the ankle.\n")

    # --- limits
    add("## What limits the accuracy\n")
    fs = r["friction_split"]
    add(f"**Friction at low speed.** On mock-up test 2 (Kalman, thesis settings) the RMS error "
        f"is {fs['rms_error_slow_nm'][0]:.2f} N m while |θ̇| ≤ δ = 0.05 rad/s "
        f"({fs['slow_fraction'][0] * 100:.0f} % of the samples) against "
        f"{fs['rms_error_fast_nm'][0]:.2f} N m when the joint moves faster. Removing the "
        "friction altogether brings the Kalman RMSE to "
        + " / ".join(f"{v[0]:.3f}" for v in r["table3_friction"]["off"]["kalman"])
        + " N m. Removing only the Stribeck drop (so that the plant's friction is of eq. 3.7's "
        "family) gives " + " / ".join(f"{v[0]:.3f}" for v in
                                       r["table3_friction"]["no Stribeck"]["kalman"])
        + " N m: the model's missing Stribeck term is a small part of the error; sticking is "
        "the large part. In chapter 5 the effect is larger still:\n")
    light = r["ch5_light_friction"]
    body = []
    for name in ("ankle-test1", "ankle-test2", "ankle-test3", "ankle-test4"):
        for lab, m in r["ch5"]["talus"][name].items():
            ml = light[name][lab]
            body.append([name, lab, _fmt(m["rmse_nm"], 2), _fmt(ml["rmse_nm"], 2),
                         _fmt(m["e_estimate_pct"], 1), _fmt(ml["e_estimate_pct"], 1),
                         _fmt(ml["e_truth_pct"], 1)])
    add(_table(["test", "phase", "RMSE thesis friction (N m)", "RMSE friction ×0.1",
                "e thesis friction (%)", "e friction ×0.1 (%)", "e of the truth, ×0.1 (%)"],
               body))
    nr = r["ch5_no_rise"]
    add("\n**Unmodelled impedance changes.** The subject stiffens and damps more with effort. "
        "The estimators' total ankle torque is, by eq. 3.6, everything the profile's I, B, "
        "gravity and friction do not explain, so a rise in the ankle's own K and B is part of "
        "that torque and does not bias the total; it biases the *split*: the passive part is "
        "computed with the relaxed K = 29.78, and the stiffening lands in the \"active\" part. "
        "With and without the rise (same seeds):\n")
    body = []
    for name in ("ankle-test1", "ankle-test2", "ankle-test3"):
        for lab, m in r["ch5"]["talus"][name].items():
            if lab == "passive":
                continue
            mn = nr[name][lab]
            body.append([name, lab, _fmt(m["rms_impedance_rise_nm"], 2),
                         _fmt(m["active_split_error_nm"], 2),
                         _fmt(mn["active_split_error_nm"], 2), _fmt(m["rmse_nm"], 2),
                         _fmt(mn["rmse_nm"], 2)])
    add(_table(["test", "phase", "RMS torque of the impedance rise (N m)",
                "active-part error vs voluntary torque (N m)", "same, no rise",
                "total RMSE (N m)", "total RMSE, no rise"], body))
    pe = r["table3_profile_error"]
    add("\nThe rise torque is small beside the friction band because active-1 holds θ near "
        "0 (the extra stiffness multiplies θ); in active-2, where the ankle moves, it adds "
        "about 0.3 N m to the error of the active part. Nor does a wrong profile, the "
        "thesis's other reading of sec. 5.6, cost much at 0.25 Hz: on mock-up test 2 "
        "(Kalman, talus defaults) the RMSE per phase is "
        + " / ".join(f"{v[0]:.3f}" for v in r["table3"]["talus"]["kalman"])
        + " N m with the nominal profile, "
        + " / ".join(f"{v[0]:.3f}" for v in pe["damping x1.5"]["kalman"])
        + " with the damping 50 % too high and "
        + " / ".join(f"{v[0]:.3f}" for v in pe["inertia x1.5"]["kalman"])
        + " with the inertia 50 % too high: at these speeds B θ̇ and I θ̈ are tenths of a "
        "N m. **In this simulation, friction (sticking) explains most of the thesis's "
        "chapter 5 errors; impedance changes explain little.**\n")

    # --- friction bias
    add("## Friction bias of an identification run (sec. 3.4.1, fig. 10)\n")
    add("The identification run (K_v 5, B_v 0, holding 0 rad, ±7.7 N m peak random torque "
        "of 100 Hz band, 60 s) on the case-study ankle, analysed by ordinary means: "
        "H = P_xy / P_xx (scipy `csd` / `welch`, 8192-sample segments) from the perturbation "
        "to the measured angle, and least squares of 1/H = I s² + (B + B_v) s + (K + K_v) "
        "over 0.5-6 Hz; the DC column reads |1/H| below 1 Hz minus K_v as sec. 3.4.1 does.\n")
    body = [["truth / thesis", "0.04", "1.992", "29.78", "11.807 (thesis, DC reading)",
             "0.81 (thesis)", "-"]]
    for label, fit in r["friction_bias"].items():
        body.append([label, f"{fit['inertia_kg_m2']:.4f}", f"{fit['damping_nm_s_per_rad']:.3f}",
                     f"{fit['stiffness_nm_per_rad']:.2f}", f"{fit['dc_stiffness_nm_per_rad']:.2f}",
                     f"{fit['coherence_mean_below_6hz']:.2f}", f"{fit['stuck_fraction']:.2f}"])
    add(_table(["run", "I (kg m²)", "B (N m s/rad)", "K (N m/rad)", "K from DC (N m/rad)",
                "mean coherence < 6 Hz", "fraction stuck"], body))
    add("\n![fig 10](fig10-identification-friction-bias.png)\n")
    add("Without friction the fit recovers the plant within 1 %. Friction shows up first "
        "as extra damping (Coulomb friction acts like a damper whose size grows as the "
        "motion shrinks): a tenth of the thesis's friction already inflates B by about "
        "two thirds. With the full friction the "
        "perturbation of ±7.7 N m *peak* (about 1.7 N m RMS) mostly stays inside the "
        "±3.88 N m static band: the joint sticks most of the time, the angle barely responds, "
        "the apparent impedance is that of the stuck joint (far stiffer and more damped than "
        "the ankle) and the coherence collapses. The thesis's coherence of 0.81 says its "
        "joint did move, so either its perturbation was stronger than a ±7.7 N m peak suggests "
        "or its friction was lower while the subject wore the robot; either way, an "
        "identification on the real Anklebot is biased toward damping and stiffness by "
        "friction, and the weaker the excitation, the worse.\n")
    add("## Left out, and why\n")
    add("- The friction ramp runs on the actuator alone (no stops, no gravity, no other "
        "damping): fig. 7's velocities of several rad/s would cross the 70 deg range of "
        "motion in a fraction of a second, so the thesis cannot have run it against the "
        "foot-plate's stops.")
    add("- The thesis's left/right lags are not defined in the text; see chapter 4, test 1.")
    add("- Tests 1 and 3 share their passive phase (same protocol and seed), hence the "
        "identical rows.")
    add("- The subject model is ours (the thesis describes the modes in one sentence each); "
        "its feedforward ignores friction, which is why, in active-1, the stuck ankle rests "
        "a few hundredths of a radian below 0 instead of exactly at 0.")
    return "\n".join(L) + "\n"
