"""The reproduction's figures, in the manner of the thesis's figures 10, 18, 24 and 26-29.

Matplotlib (Agg) is imported on the first plot only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimation.reproduce.experiments import ESTIMATORS, THESIS_SETTINGS, estimate
from estimation.sim import run_protocol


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
