"""``talus estimate --conformal / --nis-scale`` and the NIS/NEES summary, end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.loadcell import load_cell_volts
from estimation.sim import run_protocol
from server.cli.main import main
from sessions.recording_csv import format_columns


@pytest.fixture(scope="module")
def sim():
    return run_protocol("ankle-test3", seed=2, friction_scale=0.1)


def _files(tmp_path, sim, truth: str | None):
    c = sim.columns
    cols = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm")}
    if truth == "tau_ext_nm":
        cols["tau_ext_nm"] = c["tau_ext_nm"]
    elif truth == "load_cell_v":
        cols["load_cell_v"] = load_cell_volts(c["tau_ext_nm"])
    rec = tmp_path / "rec.csv"
    rec.write_text("".join(format_columns(cols)))
    prof = tmp_path / "p.json"
    prof.write_text(sim.profile.to_json())
    return rec, prof


def _run(capsys, rec, prof, out, *extra):
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out), "--json",
                 *extra]) == 0
    summary = json.loads(capsys.readouterr().out)
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return summary, {h: data[:, i] for i, h in enumerate(header)}


@pytest.mark.parametrize("truth", ["tau_ext_nm", "load_cell_v"])
def test_conformal_recalibrates_against_the_load_cell(tmp_path, sim, capsys, truth):
    rec, prof = _files(tmp_path, sim, truth)
    base, b = _run(capsys, rec, prof, tmp_path / "base.csv")
    got, a = _run(capsys, rec, prof, tmp_path / "aci.csv", "--conformal")
    # the NIS/NEES of the Kalman filter, with and without the flag
    for s in (base, got):
        assert s["consistency"]["nis"]["dof"] == 2
        assert s["consistency"]["nis"]["verdict"] in {"consistent", "optimistic",
                                                      "pessimistic"}
        assert s["consistency"]["nees"]["dof"] == 1
    assert "conformal" not in base
    conf = got["conformal"]
    assert conf["samples_with_truth"] == sim.columns["t_s"].size
    assert abs(conf["coverage_moving_after"] - 0.95) < 0.03
    assert abs(conf["mean_err_moving"] - 0.05) <= max(conf["bound_moving"], 0.02)
    # the point is unchanged and inside; held rows never narrower than the base
    np.testing.assert_array_equal(a["tau_ankle_nm"], b["tau_ankle_nm"])
    assert (a["tau_ankle_lo_nm"] <= a["tau_ankle_nm"] + 1e-9).all()
    assert (a["tau_ankle_nm"] <= a["tau_ankle_hi_nm"] + 1e-9).all()
    held = a["held"] == 1.0
    assert held.any()
    assert (a["tau_ankle_lo_nm"][held] <= b["tau_ankle_lo_nm"][held] + 1e-9).all()
    assert (a["tau_ankle_hi_nm"][held] >= b["tau_ankle_hi_nm"][held] - 1e-9).all()


def test_conformal_without_a_load_cell_and_nis_scale_without_a_filter_are_refused(
        tmp_path, sim, capsys):
    rec, prof = _files(tmp_path, sim, None)
    out = tmp_path / "o.csv"
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out),
                 "--conformal"]) == 2
    assert "--conformal needs a load-cell torque" in capsys.readouterr().err
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out),
                 "--estimator", "momentum", "--nis-scale"]) == 2
    assert "--nis-scale needs a Kalman filter" in capsys.readouterr().err
    assert not out.exists()
    got, a = _run(capsys, rec, prof, out, "--nis-scale")
    assert "nees" not in got["consistency"]          # no truth, no NEES
    assert (a["tau_ankle_lo_nm"] <= a["tau_ankle_nm"] + 1e-9).all()
