"""Tracked K under a perturbation, at rising effort (frequency separation).

:func:`cocontraction_protocol`: an ankle run of a passive phase and three co-contraction
holds (``active-1``: the subject holds 0 rad while the robot pulls towards a plantarflexed
``offset_rad``, so the subject's steady dorsiflexion effort rises phase by phase), each with
a random perturbation of 10 Hz band (``PERTURBATION_PEAK_NM``). Per phase, with the
estimator's ankle torque split by the fixed and by the tracked K
(:func:`estimation.identify.tracked_split.tracked_stiffness`):

- ``k_eff``: the simulator's ``K (1 + r_K a)``, mean over the phase's last ``SETTLED_S``;
  ``k_reflex``: ``k_eff`` plus the feedback's real part at the band
  (:func:`estimation.identify.band.reflex_stiffness` on the band-passed true angle), what
  the band regression measures; ``k_tracked``: the tracked K's mean over the same samples,
  ``band_share`` the share of the phase where it came from the band regression;
- ``rmse_vol_fixed`` / ``rmse_vol_tracked``: the active torque against the simulator's
  voluntary torque over the phase; ``slow_vol_fixed`` / ``slow_vol_tracked`` the same
  below the band (both low-passed at ``BAND_HZ[0]``, zero phase: the voluntary torque's
  own band); ``truth_vol_fixed`` / ``truth_vol_tracked`` the same with the simulator's
  true ankle torque split instead of the estimator's (the split alone, without the
  estimator's own error under the perturbation).

``python -m estimation.reproduce.band [--seeds 1,2,3] [--subject NAME] [--friction-scale X]``
prints the table (docs/identification.md quotes it).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from scipy import signal

from estimation.estimators import estimate_batch
from estimation.identify.band import BAND_HZ, BAND_ORDER, reflex_stiffness
from estimation.identify.tracked_split import passive_mask, tracked_stiffness
from estimation.model import SAMPLE_TIME_S
from estimation.sim import run_protocol

#: Peak of the random perturbation, N m (4th-order, 10 Hz band).
PERTURBATION_PEAK_NM = 14.0
#: Robot gains and the plantarflexed offsets it pulls to, rad (effort 0, low, high).
HOLD_KV = 60.0
HOLD_BV = 2.0
OFFSETS_RAD = (0.0, -0.1, -0.15)
PHASE_S = 10.0
#: The figures are taken over each phase's last this many seconds (the tracker settled).
SETTLED_S = 6.0
#: The demonstration's subject and friction (a tenth of the thesis's: see
#: :mod:`estimation.identify.band` on friction).
DEMO_SUBJECT = "stroke-weak-plantarflexors"
DEMO_FRICTION_SCALE = 0.1


def cocontraction_protocol() -> dict[str, Any]:
    """The protocol of the module docstring (JSON form, :mod:`estimation.sim.protocols`)."""
    pert = {"kind": "random", "amplitude_nm": PERTURBATION_PEAK_NM, "bandwidth_hz": 10.0}

    def phase(label: str, offset: float, mode: str) -> dict[str, Any]:
        return {"label": label, "duration_s": PHASE_S, "kv": HOLD_KV, "bv": HOLD_BV,
                "mode": mode, "reference": {"kind": "constant", "offset_rad": offset},
                "perturbation": pert}

    return {"name": "ankle-cocontraction", "setup": "ankle",
            "phases": [phase("passive", 0.0, "passive")]
            + [phase(f"effort-{i}", off, "active-1") for i, off in enumerate(OFFSETS_RAD)]}


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def run(seed: int, subject: str = DEMO_SUBJECT, friction_scale: float = DEMO_FRICTION_SCALE,
        estimator: str = "kalman") -> list[dict[str, Any]]:
    """Per-phase figures of the module docstring for one seeded run."""
    res = run_protocol(cocontraction_protocol(), subject=subject, seed=seed,
                       friction=friction_scale > 0, friction_scale=max(friction_scale, 1e-9))
    c, prof, sj = res.columns, res.profile, res.subject
    phase = np.asarray(c["phase"])
    out = estimate_batch(estimator, prof, c["theta_rad"], c["theta_dot_rad_s"],
                         c["tau_robot_nm"], dt_s=SAMPLE_TIME_S, intervals=True)
    tau = out.tau_ankle_nm
    trk = tracked_stiffness(c["theta_rad"], c["tau_robot_nm"], passive_mask(phase, tau.size),
                            prof, track_active=True)
    theta = c["theta_rad"]
    k_fix, k_trk = prof.stiffness_nm_per_rad, trk["stiffness_nm_per_rad"]
    vol = c["tau_voluntary_true_nm"]
    ext = c["tau_ext_nm"]
    sos = signal.butter(BAND_ORDER, BAND_HZ, "bandpass", fs=1.0 / SAMPLE_TIME_S, output="sos")
    th_band = signal.sosfilt(sos, c["theta_true_rad"])
    low = signal.butter(2, BAND_HZ[0], fs=1.0 / SAMPLE_TIME_S, output="sos")
    slow_fix = signal.sosfiltfilt(low, tau + k_fix * theta - vol)
    slow_trk = signal.sosfiltfilt(low, tau + k_trk * theta - vol)
    settled = int(round(SETTLED_S / SAMPLE_TIME_S))
    rows = []
    for label in dict.fromkeys(phase.tolist()):
        m = np.flatnonzero(phase == label)
        last = m[-settled:]
        k_eff = float(c["stiffness_true_nm_per_rad"][last].mean())
        reflex = 0.0 if label == "passive" else reflex_stiffness(
            th_band[last], SAMPLE_TIME_S,
            feedback_stiffness_nm_per_rad=sj.feedback_stiffness_nm_per_rad,
            feedback_damping_nm_s_per_rad=sj.feedback_damping_nm_s_per_rad,
            delay_s=sj.delay_s, activation_tau_s=sj.activation_tau_s)
        rows.append({
            "seed": seed, "phase": label, "k_eff": k_eff, "k_reflex": k_eff + reflex,
            "k_tracked": float(k_trk[last].mean()),
            "k_se": float(trk["stiffness_se_nm_per_rad"][last].mean()),
            "band_share": float(np.mean(trk["method"][m] == "band")),
            "band_rms_mrad": 1e3 * _rms(th_band[last]),
            "rmse_vol_fixed": _rms(tau[m] + k_fix * theta[m] - vol[m]),
            "rmse_vol_tracked": _rms(tau[m] + k_trk[m] * theta[m] - vol[m]),
            "slow_vol_fixed": _rms(slow_fix[m]), "slow_vol_tracked": _rms(slow_trk[m]),
            "truth_vol_fixed": _rms(ext[m] + k_fix * theta[m] - vol[m]),
            "truth_vol_tracked": _rms(ext[m] + k_trk[m] * theta[m] - vol[m]),
        })
    return rows


COLUMNS = ("k_eff", "k_reflex", "k_tracked", "k_se", "band_share", "band_rms_mrad",
           "rmse_vol_fixed", "rmse_vol_tracked", "slow_vol_fixed", "slow_vol_tracked",
           "truth_vol_fixed", "truth_vol_tracked")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m estimation.reproduce.band")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--subject", default=DEMO_SUBJECT)
    ap.add_argument("--friction-scale", type=float, default=DEMO_FRICTION_SCALE)
    ap.add_argument("--estimator", default="kalman")
    a = ap.parse_args(argv)
    print("seed phase     " + " ".join(f"{c[:12]:>12s}" for c in COLUMNS))
    for seed in (int(s) for s in a.seeds.split(",")):
        for row in run(seed, a.subject, a.friction_scale, a.estimator):
            print(f"{row['seed']:4d} {row['phase']:9s} "
                  + " ".join(f"{row[c]:12.3f}" for c in COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
