"""An identification run analysed by ordinary means recovers the plant (sec. 3.4.1)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

FS = 2000.0


def _fit_impedance(pert: np.ndarray, theta: np.ndarray, kv: float, bv: float):
    """H = Pxy / Pxx from perturbation to angle; 1/H = I s^2 + (B + Bv) s + (K + Kv)."""
    f, pxy = signal.csd(pert, theta, fs=FS, nperseg=8192)
    _, pxx = signal.welch(pert, fs=FS, nperseg=8192)
    band = (f >= 0.5) & (f <= 6.0)
    z = 1.0 / (pxy[band] / pxx[band])                    # closed-loop impedance
    w = 2.0 * np.pi * f[band]
    # real part: (K + Kv) - I w^2; imaginary part: (B + Bv) w
    a = np.vstack([np.column_stack([-w ** 2, np.zeros_like(w), np.ones_like(w)]),
                   np.column_stack([np.zeros_like(w), w, np.zeros_like(w)])])
    y = np.concatenate([z.real, z.imag])
    inertia, b_total, k_total = np.linalg.lstsq(a, y, rcond=None)[0]
    return inertia, b_total - bv, k_total - kv


@pytest.mark.parametrize("protocol", ["identification", "mockup-identification"])
def test_frictionless_identification_recovers_the_profile(protocol, tmp_path):
    from server.cli.commands._common import read_profile
    from server.cli.main import main
    from sessions.recording_csv import read_recording

    rec_path, prof_path = tmp_path / "id.csv", tmp_path / "id.json"
    assert main(["simulate", "--protocol", protocol, "--no-friction", "--seed", "4",
                 "-o", str(rec_path), "--profile-out", str(prof_path)]) == 0
    rec = read_recording(rec_path)
    prof = read_profile(prof_path)
    inertia, damping, stiffness = _fit_impedance(rec.extra["tau_perturbation_nm"],
                                                 rec.theta_rad, kv=5.0, bv=0.0)
    assert inertia == pytest.approx(prof.inertia_kg_m2, rel=0.05)
    assert damping == pytest.approx(prof.damping_nm_s_per_rad, rel=0.05)
    expected_k = (prof.stiffness_nm_per_rad if protocol == "identification"
                  else 20.0)                                    # the mock-up spring
    assert stiffness == pytest.approx(expected_k, rel=0.05)
