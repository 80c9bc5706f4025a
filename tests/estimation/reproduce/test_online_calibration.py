"""The calibration section's NIS/NEES and recalibration tables (online_calibration)."""

from __future__ import annotations

import math

from estimation.reproduce.online_calibration import (
    conformal_rows,
    consistency_rows,
    long_runs,
    section,
)


def test_rows_and_section():
    cons = consistency_rows(0, protocols=["mockup-test1"], scales=[1.0])
    assert [r["estimator"] for r in cons] == ["kalman", "kalman-momentum"]
    for r in cons:
        assert r["nis"]["dof"] == {"kalman": 2, "kalman-momentum": 1}[r["estimator"]]
        assert 0.0 <= r["nis"]["share_in_band"] <= 1.0 and r["nees"]["dof"] == 1
    conf = conformal_rows(0, protocols=["ankle-test3"], scales=[0.1])
    # recalibrated against the simulated load cell: near 95 % while moving, a better score
    assert abs(conf[0]["conformal"]["coverage_moving"] - 0.95) < 0.03
    assert conf[0]["conformal"]["mean_score"] < conf[0]["now"]["mean_score"]
    long = long_runs(0, cases=[("ankle-test3", 0.1)], passes=2, factors=[0.3])
    assert long[0]["base_coverage_moving"] < 0.5
    assert abs(long[0]["mean_err_moving"] - 0.05) <= long[0]["bound"]
    assert math.isfinite(long[0]["score"])
    md = "\n".join(section({"consistency": cons, "conformal": conf, "long_runs": long}))
    assert "### Consistency of the Kalman filters (NIS, NEES)" in md
    assert "| mockup-test1 | ×1 | kalman |" in md
    assert "| ankle-test3 | ×0.1 | ×0.3 |" in md
    assert section(None) == []
