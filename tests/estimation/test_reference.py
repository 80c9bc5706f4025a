"""On the independent reference recording of mock-up Test 2 (tests/conftest.py fixtures)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.metrics import rmse, time_lag_s
from estimation.profile import Profile
from sessions.recording_csv import read_recording

NAME = "mockup-test2-light-friction"


@pytest.fixture(scope="module")
def reference(recordings_dir):
    rec = read_recording(recordings_dir / f"{NAME}.csv.gz")
    profile = Profile.from_json((recordings_dir / f"{NAME}.profile.json").read_text())
    truth = np.loadtxt(recordings_dir / f"{NAME}.truth.csv.gz", delimiter=",", skiprows=1,
                       usecols=1)
    assert truth.size == len(rec)
    return rec, profile, truth


def _per_phase(rec, estimate, reference):
    phase = rec.phase.astype(str)
    return [rmse(estimate[phase == p], reference[phase == p]) for p in ("1", "2", "3")]


def _run(name, rec, profile, params=None):
    return estimate_batch(name, profile, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                          params=params)


def test_kalman_rmse_per_phase(reference):
    """README: an EKF with the thesis's Q and R reaches 0.102 / 0.057 / 0.046 N m."""
    rec, profile, truth = reference
    out = _run("kalman", rec, profile)
    vs_truth = _per_phase(rec, out.tau_ankle_nm, truth)
    vs_load_cell = _per_phase(rec, out.tau_ankle_nm, rec.tau_ext_nm)
    assert max(vs_truth) <= 0.15, vs_truth
    assert max(vs_load_cell) <= 0.15, vs_load_cell
    assert all(e <= r for e, r in zip(vs_truth, (0.102, 0.057, 0.046), strict=True)), vs_truth


def test_momentum_lag_matches_its_lowpass(reference):
    rec, profile, truth = reference
    k_i = 4.0
    out = _run("momentum", rec, profile, {"k_i": k_i})
    w = 2 * math.pi * 0.25
    keep = rec.t_s > 2.0
    lag = time_lag_s(out.tau_ankle_nm[keep], truth[keep], rec.dt_s)
    assert lag == pytest.approx(math.atan(w / k_i) / w, rel=0.1)


def test_lagging_estimators_rank_as_table3(reference):
    rec, profile, truth = reference
    kal = max(_per_phase(rec, _run("kalman", rec, profile).tau_ankle_nm, truth))
    for name in ("momentum", "kalman-momentum"):
        errs = _per_phase(rec, _run(name, rec, profile).tau_ankle_nm, truth)
        assert min(errs) > kal, (name, errs)
        assert errs[0] < errs[1] < errs[2], (name, errs)   # as Table 3: grows with K_v
