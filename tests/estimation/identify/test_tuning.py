"""Estimator tuning (sec. 4.2): tuned parameters beat the thesis's on held-out data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.errors import IdentificationError, ParameterError
from estimation.estimators import default_params, estimate_batch
from estimation.metrics import rmse
from estimation.tuning import tune
from server.cli.main import main
from sessions.recording_csv import write_csv_atomic

sim = pytest.importorskip("estimation.sim")


@pytest.fixture(scope="module")
def test1():
    """Simulated mock-up Test 1 (K_v 90, B_v 5, 12 s) with the thesis's full friction."""
    return sim.run_protocol("mockup-test1", seed=4)


@pytest.mark.parametrize("name", ["kalman", "momentum", "kalman-momentum"])
def test_tuned_beats_thesis_tuning_on_held_out_part(test1, name):
    c = test1.columns
    res = tune(name, test1.profile, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"],
               c["tau_ext_nm"], train_fraction=0.5)
    assert res.start_params == {k: default_params(name)[k] for k in res.params}
    assert res.after["train_rmse_nm"] <= res.before["train_rmse_nm"]
    assert res.after["test_rmse_nm"] < res.before["test_rmse_nm"]
    assert res.test_improvement_percent > 10.0
    # the reported figures are what a plain batch run of the estimator alone (without
    # estimation.intervals) with the --param values gives
    est = estimate_batch(name, test1.profile, c["theta_rad"], c["theta_dot_rad_s"],
                         c["tau_robot_nm"], params=res.params, intervals=False).tau_ankle_nm
    n_train = int(round(0.5 * est.size))
    assert rmse(est[n_train:], c["tau_ext_nm"][n_train:]) == pytest.approx(
        res.after["test_rmse_nm"], rel=1e-9)
    assert all("=" in o for o in res.param_overrides)


def test_tune_refuses(test1):
    c = test1.columns
    args = (test1.profile, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    with pytest.raises(IdentificationError, match="load-cell"):
        tune("kalman", *args, None)
    with pytest.raises(IdentificationError, match="too short"):
        tune("kalman", test1.profile, *(np.asarray(c[k])[:3000] for k in
             ("theta_rad", "theta_dot_rad_s", "tau_robot_nm", "tau_ext_nm")))
    with pytest.raises(ParameterError, match="no tuning space"):
        tune("nope", *args, c["tau_ext_nm"])


def test_tune_cli(tmp_path, test1, capsys):
    rec = tmp_path / "test1.csv"
    cols = {k: np.asarray(test1.columns[k]) for k in
            ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
             "tau_ext_nm")}
    write_csv_atomic(rec, cols)
    prof = tmp_path / "p.json"
    prof.write_text(test1.profile.to_json())
    out = tmp_path / "tuned.json"
    assert main(["tune", str(rec), "--profile", str(prof), "--estimator", "momentum",
                 "--train-fraction", "0.5", "--json", "-o", str(out), "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {"params", "param_overrides", "before", "after", "test_improvement_percent",
            "n_evaluations"} <= set(report)
    assert report["after"]["test_rmse_nm"] < report["before"]["test_rmse_nm"]
    assert json.loads(out.read_text())["params"] == report["params"]
    assert main(["tune", str(rec), "--profile", str(prof), "--estimator", "momentum",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("--param k_i=")
