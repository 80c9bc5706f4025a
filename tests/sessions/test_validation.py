"""``talus validate`` and sessions.validation on recordings from an independent simulator.

The reference recordings (tests/data/reference/recordings, with their true profiles and
noiseless truth) come from a simulator that is not Talus's, with a Stribeck friction no
profile names: the figures below are what the default output must keep on data Talus was
never tuned on.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from estimation.errors import TalusInputError
from estimation.estimators import ESTIMATOR_NAMES
from estimation.reproduce.sweep import reference_section
from estimation.sim import run_protocol
from server.cli.main import main
from sessions.recording_csv import write_csv_atomic
from sessions.validation import read_truth, reference_table, validate

WITH_TRUTH = ("mockup-test2-thesis-friction", "ankle-active1-hold-thesis-friction",
              "ankle-active2-oppose-half-friction", "mockup-test2-light-friction")


@pytest.fixture(scope="module")
def rows(recordings_dir):
    paths = [recordings_dir / f"{n}.csv.gz" for n in WITH_TRUTH]
    out, skipped = validate(paths, ESTIMATOR_NAMES)
    assert not skipped
    return out


def test_the_default_is_never_worse_than_the_estimator_alone(rows):
    """Per phase of every recording and every estimator: RMSE of the default within 1.05 of
    the estimator alone (the held-joint logic moves the point only on evidence)."""
    per_phase = [r for r in rows if r.phase != "all"]
    assert len(per_phase) == 3 * (3 + 2 + 2 + 3)
    worst = max(per_phase, key=lambda r: r.ratio)
    assert worst.ratio <= 1.05, worst


def test_the_default_gains_where_the_joint_is_held_most(rows):
    """Active-2 at half friction (the joint stuck a third of the time): a real gain."""
    r = next(r for r in rows if r.recording.startswith("ankle-active2") and r.phase == "2"
             and r.estimator == "kalman")
    assert r.ratio < 0.8


def test_the_proven_band_holds_the_truth_on_the_stuck_rows(rows):
    stuck = [r for r in rows if r.phase == "all" and math.isfinite(r.proven_coverage_stuck)]
    assert len(stuck) == 2 * 3
    assert min(r.proven_coverage_stuck for r in stuck) >= 0.99


def test_the_interval_covers_at_least_90_percent(rows):
    for r in (r for r in rows if r.phase == "all"):
        assert r.coverage >= 0.90, r
        if math.isfinite(r.coverage_stuck):
            assert r.coverage_stuck >= 0.90, r


def test_cli_writes_table_csv_json_and_plot(recordings_dir, tmp_path, capsys):
    code = main(["validate", str(recordings_dir), "--estimator", "kalman", "-o",
                 str(tmp_path / "v")])
    assert code == 0
    cap = capsys.readouterr()
    assert "skipped ankle-identification-kv5.csv.gz: no load cell and no truth file" in cap.err
    assert "mockup-test2-thesis-friction" in cap.out and "ratio" in cap.out
    data = json.loads((tmp_path / "v" / "validation.json").read_text())
    assert {r["recording"] for r in data["rows"]} == {f"{n}.csv.gz" for n in WITH_TRUTH}
    assert (tmp_path / "v" / "validation.csv").read_text().startswith("recording,estimator")
    assert (tmp_path / "v" / "validation.png").read_bytes()[:4] == b"\x89PNG"


def test_a_load_cell_recording_validates_with_a_given_profile(tmp_path, capsys):
    """A clinic's validation run: the load cell in the recording, the profile given."""
    res = run_protocol("ankle-test3", seed=4)
    c = res.columns
    cols = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm",
                              "tau_ext_nm")}
    cols["phase"] = np.asarray(c["phase"])
    rec = tmp_path / "clinic.csv"
    write_csv_atomic(rec, cols)
    prof = tmp_path / "p.json"
    prof.write_text(res.profile.to_json())
    assert main(["validate", str(rec), "--profile", str(prof), "--json",
                 "--estimator", "momentum"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {r["phase"] for r in out} == {"all", "passive", "active-2"}
    assert all(r["truth"] == "load cell tau_ext_nm" for r in out)
    assert all(r["ratio"] <= 1.05 for r in out)


def test_bad_inputs_are_named(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: no such file or folder" in capsys.readouterr().err
    bad = tmp_path / "r.truth.csv"
    bad.write_text("t_s,tau_ankle_true_nm\n0,1\n0.0005,x\n")
    with pytest.raises(TalusInputError, match="line 3: tau_ankle_true_nm is not a number"):
        read_truth(bad, 2)
    with pytest.raises(TalusInputError, match="1 rows of truth for a recording of 5"):
        (tmp_path / "s.truth.csv").write_text("t_s,tau_ankle_true_nm\n0,1\n")
        read_truth(tmp_path / "s.truth.csv", 5)
    assert main(["validate", str(tmp_path / "r.truth.csv"), "--estimator", "ekf"]) == 2


def test_reference_table_has_every_recording_with_truth(recordings_dir):
    rows = reference_table(("kalman",))
    assert rows is not None
    assert {r["recording"] for r in rows} == {
        "mockup-test2-thesis-friction.csv.gz", "ankle-active1-hold-thesis-friction.csv.gz",
        "ankle-active2-oppose-half-friction.csv.gz", "mockup-test2-light-friction.csv.gz"}
    assert all(r["ratio"] <= 1.05 for r in rows if math.isfinite(r["ratio"]))
    assert "| ankle-active2-oppose-half-friction | kalman | 2 |" in "\n".join(
        reference_section({"reference_recordings": rows}))
