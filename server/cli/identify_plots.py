"""Figures of the identifications (PNG, matplotlib's Agg canvas, no pyplot state).

- :func:`friction_figure`: the ramp run as the thesis's fig. 7: torque and velocity over
  time with the fitted asymptote (naive and inertia-corrected readings), and the
  torque-velocity characteristic of eq. 3.7.
- :func:`bode_figure`: the closed-loop impedance ``Z_CL`` of eq. 3.14 as fig. 10 / 15:
  magnitude (dB of N m/rad), phase (deg) and coherence, with the fitted model dashed
  and the fitted band shaded.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from estimation.identify import FrictionFit, ImpedanceFit


def _save(fig: Figure, path: str | os.PathLike) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(os.fspath(path), dpi=110)


def friction_figure(t_s, theta_dot_rad_s, tau_robot_nm, fit: FrictionFit,
                    path: str | os.PathLike) -> None:
    """Fig. 7 of the thesis for one ramp, with the fit and the inertia correction."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(theta_dot_rad_s, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    fig = Figure(figsize=(11, 7), layout="constrained")
    ax_v, ax_t, ax_c = fig.subplots(3, 1)
    sgn = 1.0 if fit.ramp_slope_nm_per_s >= 0 else -1.0
    a, b = fit.line_slope_rad_per_s2, fit.line_intercept_rad_per_s
    ax_v.plot(t, v, lw=0.8, label="measured velocity")
    line_t = np.array([b / a, t[-1]])
    ax_v.plot(line_t, sgn * (a * line_t - b), "r--", label=f"asymptote {a:.3g} t - {b:.3g}")
    ax_v.axvspan(fit.line_fit_start_s, t[-1], color="r", alpha=0.06, label="fitted window")
    ax_v.axvline(fit.breakaway_time_s, color="k", lw=0.6)
    ax_v.set_ylabel("theta_dot (rad/s)")
    ax_v.legend(loc="upper left", fontsize=8)
    ax_v.set_title(
        f"static {fit.static_nm:.3f} N m, Coulomb {fit.coulomb_nm:.3f} +/- "
        f"{fit.coulomb_se_nm:.2g} N m (eq. 3.10 as printed: {fit.coulomb_naive_nm:.3f}), "
        f"viscous {fit.viscous_nm_s_per_rad:.3f} N m s/rad, I = {fit.inertia_kg_m2:.4g} "
        f"({fit.inertia_source})", fontsize=9)
    ax_t.plot(t, tau, lw=0.8, label="tau_robot")
    ax_t.axhline(sgn * fit.static_nm, color="k", ls=":", lw=0.8, label="static friction")
    ax_t.axvline(fit.breakaway_time_s, color="k", lw=0.6)
    ax_t.set_xlabel("t (s)")
    ax_t.set_ylabel("torque (N m)")
    ax_t.legend(loc="upper left", fontsize=8)
    ax_c.plot(v, tau, ".", ms=1, label="tau_robot vs theta_dot")
    vv = np.linspace(0.0, float(np.nanmax(np.abs(v))), 50) * sgn
    ax_c.plot(vv, sgn * fit.coulomb_nm + fit.viscous_nm_s_per_rad * vv, "r--",
              label="tau_c + tau_v theta_dot")
    ax_c.axvline(sgn * fit.stick_velocity_rad_s, color="k", ls=":", lw=0.8,
                 label=f"stick velocity {fit.stick_velocity_rad_s:.3g} rad/s")
    ax_c.set_xlabel("theta_dot (rad/s)")
    ax_c.set_ylabel("torque (N m)")
    ax_c.legend(loc="upper left", fontsize=8)
    _save(fig, path)


def bode_figure(fit: ImpedanceFit, path: str | os.PathLike, title: str | None = None,
                aware=None) -> None:
    """Fig. 10 / 15: |Z_CL| in dB, phase, coherence, with the fitted second-order model.

    ``aware`` (a :class:`~estimation.identify.friction_aware.FrictionAwareFit`) adds its
    model and says in the title how much friction biased the plain fit.
    """
    r = fit.response
    f = r.frequency_hz
    model = fit.model(f)
    fig = Figure(figsize=(9, 8), layout="constrained")
    ax_m, ax_p, ax_c = fig.subplots(3, 1, sharex=True)
    ax_m.semilogx(f, r.magnitude_db, lw=1, label="estimate (Welch H1)")
    ax_m.semilogx(f, 20 * np.log10(np.abs(model)), "r--", lw=1.2,
                  label="fitted model" if aware is None else "plain fit (no friction)")
    if aware is not None:
        am = aware.model(f)
        ax_m.semilogx(f, 20 * np.log10(np.abs(am)), "k-", lw=1.2,
                      label="friction-aware fit")
        ax_p.semilogx(f, np.degrees(np.angle(am)), "k-", lw=1.2)
        bias = aware.friction_bias() or {}
        title = title or (
            f"friction-aware: I = {aware.inertia_kg_m2:.4g}, B = "
            f"{aware.damping_nm_s_per_rad:.4g}, K = {aware.stiffness_nm_per_rad:.4g} "
            f"(moving {100 * aware.moving_share:.0f} %)\nfriction biased the plain fit "
            f"(measured Z_CL, friction included) by "
            + ", ".join(f"{k.split('_')[0]} {100 * v:+.0f} %" for k, v in bias.items()))
    ax_m.set_ylabel("|Z_CL| (dB N m/rad)")
    ax_m.legend(fontsize=8)
    ax_p.semilogx(f, r.phase_deg, lw=1)
    ax_p.semilogx(f, np.degrees(np.angle(model)), "r--", lw=1.2)
    ax_p.set_ylabel("phase (deg)")
    ax_c.semilogx(f, r.coherence, lw=1)
    ax_c.set_ylim(0, 1.05)
    ax_c.set_ylabel("coherence")
    ax_c.set_xlabel("frequency (Hz)")
    for ax in (ax_m, ax_p, ax_c):
        ax.axvspan(*fit.band_hz, color="g", alpha=0.07)
        ax.grid(True, which="both", lw=0.3)
    ax_m.set_title(title or (
        f"I = {fit.inertia_kg_m2:.4g} +/- {fit.inertia_se_kg_m2:.2g} kg m^2, "
        f"B = {fit.damping_nm_s_per_rad:.4g} +/- {fit.damping_se_nm_s_per_rad:.2g} N m s/rad, "
        f"K = {fit.stiffness_nm_per_rad:.4g} +/- {fit.stiffness_se_nm_per_rad:.2g} N m/rad "
        f"(K_v {fit.kv_nm_per_rad:g}, B_v {fit.bv_nm_s_per_rad:g}; mean coherence "
        f"{fit.mean_coherence:.2f})"), fontsize=9)
    _save(fig, path)
