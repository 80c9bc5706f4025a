"""The friction-aware identification beside the plain one, for the report.

The case-study ankle behind friction off / x0.1 / x0.25 / x1, under the thesis's
identification run (±7.7 N m peak) and ``identification-friction`` (±22.5 N m, enough to
move the joint half the time against the full friction). Plain: the closed-loop
frequency response of :func:`estimation.identify.identify_impedance` (eq. 3.14, no
friction); friction-aware: :func:`estimation.identify.friction_aware.
identify_impedance_friction_aware` with the nominal profile's friction (eq. 3.7).
A refusal is kept with its message (it names the perturbation that would do).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from estimation.errors import IdentificationError
from estimation.sim import run_protocol

SCALES = (0.0, 0.1, 0.25, 1.0)
PROTOCOLS = ("identification", "identification-friction")


def _fit_or_refusal(fn, *args, **kwargs) -> dict[str, Any]:
    try:
        fit = fn(*args, **kwargs)
    except IdentificationError as exc:
        return {"refused": str(exc)}
    return {"values": fit.values(), "uncertainties": fit.uncertainties()}


def _refusal(message: str) -> str:
    """A refusal in a table cell: its reason, and the perturbation it names if any."""
    named = re.search(r"of ([0-9.]+ N m peak \([0-9.]+ N m RMS)", message)
    reason = message.split(":")[0].split(";")[0]
    return f"refused ({reason})" + (f"; sufficient: {named.group(1)})" if named else "")


def friction_aware_identification(seed: int = 0, scales: tuple[float, ...] = SCALES
                                  ) -> dict[str, Any]:
    """``{protocol: {scale label: {plain, friction_aware, moving_share, peak_nm}}}``."""
    from estimation.identify import identify_impedance
    from estimation.identify.friction_aware import identify_impedance_friction_aware

    out: dict[str, Any] = {}
    for name in PROTOCOLS:
        rows = {}
        for scale in scales:
            label = "friction off" if scale == 0.0 else f"friction x{scale:g}"
            res = run_protocol(name, seed=seed, friction=scale > 0.0,
                               friction_scale=scale if scale > 0.0 else 1.0)
            c, prof = res.columns, res.profile
            plain = _fit_or_refusal(identify_impedance, c["t_s"], c["theta_rad"],
                                    c["theta_dot_rad_s"], c["tau_robot_nm"],
                                    kv_nm_per_rad=5.0)
            aware = _fit_or_refusal(identify_impedance_friction_aware, c["t_s"],
                                    c["theta_rad"], c["tau_robot_nm"],
                                    friction=prof.friction, kv_nm_per_rad=5.0, plain=False)
            rows[label] = {
                "scale": scale, "plain": plain, "friction_aware": aware,
                "moving_share": float(np.mean(np.abs(c["theta_dot_true_rad_s"]) > 0.05)),
                "peak_nm": float(np.max(np.abs(c["tau_perturbation_nm"]))),
                "truth": {"inertia_kg_m2": prof.inertia_kg_m2,
                          "damping_nm_s_per_rad": prof.damping_nm_s_per_rad,
                          "stiffness_nm_per_rad": prof.stiffness_nm_per_rad}}
        out[name] = rows
    return out


def section(r: dict[str, Any]) -> list[str]:
    """The report's section (Markdown lines); nothing when the results lack it."""
    data = r.get("friction_aware")
    if not data:
        return []
    L = ["## Friction-aware identification\n",
         "The same case-study ankle identified by the plain closed-loop fit (eq. 3.14, as if "
         "there were no friction) and by the friction-aware time-domain fit "
         "(`estimation.identify.friction_aware`: the profile's friction, eq. 3.7, taken out, "
         "only the samples where the joint moves with one sign). Errors against the plant in "
         "%; *moving*: share of samples faster than 0.05 rad/s.\n",
         "| run | peak (N m) | moving | method | I | B | K |",
         "|---|---|---|---|---|---|---|"]
    names = ("inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad")
    for proto, rows in data.items():
        for label, row in rows.items():
            for method in ("plain", "friction_aware"):
                fit = row[method]
                head = (f"{proto}, {label}", f"{row['peak_nm']:.1f}",
                        f"{100 * row['moving_share']:.0f} %",
                        "plain" if method == "plain" else "friction-aware")
                if "refused" in fit:
                    L.append("| " + " | ".join(head) + " | " + _refusal(fit["refused"])
                             + " | | |")
                    continue
                errs = [100 * (fit["values"][n] / row["truth"][n] - 1) for n in names]
                L.append("| " + " | ".join(head) + " | "
                         + " | ".join(f"{e:+.1f}" for e in errs) + " |")
    L.append("\nThe plain fit reads Coulomb friction as damping (several times B at the "
             "thesis's friction) and a stuck joint as a stiffer one; the friction-aware fit "
             "stays within a few % wherever the joint moves about half the time, and refuses "
             "the thesis's ±7.7 N m run behind the full friction, naming the peak that would "
             "move it.\n")
    return L


def bias_section(r: dict[str, Any]) -> list[str]:
    """Sec. 3.4.1, fig. 10: the friction bias of an identification run."""
    L: list[str] = []
    add = L.append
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
    head = ["run", "I (kg m²)", "B (N m s/rad)", "K (N m/rad)", "K from DC (N m/rad)",
            "mean coherence < 6 Hz", "fraction stuck"]
    add("\n".join("| " + " | ".join(cells) + " |"
                  for cells in [head, ["---"] * len(head), *body]))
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
    return L
