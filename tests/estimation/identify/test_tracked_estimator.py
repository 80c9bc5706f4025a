"""The estimator retuned from the online tracker (``--track-estimator``):
the criterion, a wrong profile's damping corrected on the simulator, the CLI's record."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from estimation.estimators import make_estimator
from estimation.identify.online import TrackedImpedance
from estimation.identify.tracked_estimator import (
    RETUNE_MIN_PASSIVE_S,
    retune_values,
    tracked_estimate,
)
from estimation.identify.tracked_split import passive_mask, prior_for
from estimation.sim import run_protocol


def _tracked(b: float, se_b: float, i: float = 0.04, se_i: float = 0.0) -> TrackedImpedance:
    return TrackedImpedance(t_s=10.0, inertia_kg_m2=i, damping_nm_s_per_rad=b,
                            stiffness_nm_per_rad=30.0, offset_nm=0.0, inertia_se_kg_m2=se_i,
                            damping_se_nm_s_per_rad=se_b, stiffness_se_nm_per_rad=0.3,
                            rows_used=4000, samples_seen=20000, moving_share=0.5)


def test_the_criterion():
    now = {"inertia_kg_m2": 0.06, "damping_nm_s_per_rad": 3.0}
    ok = _tracked(2.0, 0.05)
    assert retune_values(ok, RETUNE_MIN_PASSIVE_S, now) == {"damping_nm_s_per_rad": 2.0}
    assert retune_values(ok, 0.5 * RETUNE_MIN_PASSIVE_S, now) is None      # too little seen
    assert retune_values(_tracked(2.0, 0.11), 5.0, now) is None            # se 5.5 %
    assert retune_values(_tracked(2.95, 0.02), 5.0, now) is None           # within 2 %
    assert retune_values(_tracked(2.9, 0.12), 5.0, now) is None            # within 1 se
    # I only where the tracker tracks it (se > 0) and is confident
    assert retune_values(_tracked(3.0, 0.05, 0.04, 0.001), 5.0, now) == {"inertia_kg_m2": 0.04}
    assert retune_values(_tracked(3.0, 0.05, 0.04, 0.0), 5.0, now) is None


@pytest.fixture(scope="module")
def test2():
    res = run_protocol("ankle-test2", seed=1)
    c = res.columns
    return res.profile, c, passive_mask(np.asarray(c["phase"]), len(c["phase"]))


def test_a_wrong_damping_is_corrected_and_the_estimate_improves(test2):
    prof, c, passive = test2
    wrong = dataclasses.replace(prof, inertia_kg_m2=1.5 * prof.inertia_kg_m2,
                                damping_nm_s_per_rad=1.5 * prof.damping_nm_s_per_rad)
    args = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    # the estimator's own value: where the joint is held the default output is that value
    # projected onto the friction band, the same whatever the damping, so the retune shows
    # in the estimator itself
    fixed = make_estimator("kalman", wrong).process(*args).extra["tau_ankle_raw_nm"]
    trk = tracked_estimate(make_estimator("kalman", wrong), *args, passive,
                           prior=prior_for(wrong))
    changes = trk["changes"]
    assert changes and changes[0]["old_damping_nm_s_per_rad"] == wrong.damping_nm_s_per_rad
    assert all(ch["t_s"] < passive.sum() * 5e-4 for ch in changes)   # learnt while passive
    assert abs(changes[-1]["new_damping_nm_s_per_rad"] / prof.damping_nm_s_per_rad - 1) < 0.1
    assert all(ch["new_inertia_kg_m2"] == wrong.inertia_kg_m2 for ch in changes)  # I not tracked
    tau = trk["output"].extra["tau_ankle_raw_nm"]
    # while the joint moves, where the damping's torque B theta_d is
    moving = np.abs(c["theta_dot_rad_s"]) > prof.friction.stick_velocity_rad_s
    after = (np.arange(tau.size) * 5e-4 >= changes[0]["t_s"] + 2.0) & moving
    truth = c["tau_ext_nm"]

    def rmse(x):
        return float(np.sqrt(np.mean((x[after] - truth[after]) ** 2)))
    assert rmse(tau) < 0.97 * rmse(fixed)
    # before the first retune nothing differs
    first = int(round(changes[0]["t_s"] / 5e-4))
    np.testing.assert_array_equal(tau[:first], fixed[:first])


def test_estimate_track_estimator_option(tmp_path, capsys):
    from server.cli.main import main

    rec, prof = tmp_path / "rec.csv", tmp_path / "p.json"
    assert main(["simulate", "--protocol", "ankle-test2", "--seed", "1", "-o", str(rec),
                 "--profile-out", str(prof)]) == 0
    p = json.loads(prof.read_text())
    p["damping_nm_s_per_rad"] *= 1.5
    prof.write_text(json.dumps(p))
    out = tmp_path / "out.csv"
    capsys.readouterr()
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out),
                 "--track-estimator", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    ch = report["estimator_retunes"]
    assert ch and {"t_s", "old_damping_nm_s_per_rad", "new_damping_nm_s_per_rad",
                   "damping_se_nm_s_per_rad", "passive_rows_s"} <= set(ch[0])
    assert abs(ch[-1]["new_damping_nm_s_per_rad"] - 1.992) < 0.2
    capsys.readouterr()
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out), "--json"]) == 0
    assert "estimator_retunes" not in json.loads(capsys.readouterr().out)   # off by default
