"""Recordings with lost rows and jittered timestamps (sessions.recording_csv.sample_grid,
fill_gaps and ``talus estimate``): a logger that drops a sample or a real-time loop's jitter
is no reason to refuse a recording; a rate that is really wrong still is, in plain words."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.errors import RecordingError
from estimation.sim import run_protocol
from server.cli.main import main
from sessions.recording_csv import fill_gaps, read_recording, sample_grid, write_csv_atomic

COLS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "tau_ext_nm")


@pytest.fixture(scope="module")
def run():
    return run_protocol("ankle-test3", seed=6)


def _write(path, c, keep=None, t=None):
    cols = {k: np.asarray(c[k], dtype=float) for k in COLS}
    if t is not None:
        cols["t_s"] = t
    cols["phase"] = np.asarray(c["phase"])
    if keep is not None:
        cols = {k: v[keep] for k, v in cols.items()}
    write_csv_atomic(path, cols)


def _estimate(tmp_path, name, rec, prof, capsys, *extra):
    out = tmp_path / f"{name}.out.csv"
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(out), "--json",
                 *extra]) == 0
    summary = json.loads(capsys.readouterr().out)
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return {h: data[:, i] for i, h in enumerate(header)}, summary


def test_lost_rows_are_estimated_row_for_row(run, tmp_path, capsys):
    """0.1 % of the rows lost, one at a time: one output row per input row, the rows after
    a loss marked, and the estimate as good as on the whole recording."""
    c = run.columns
    n = c["t_s"].size
    rng = np.random.default_rng(2)
    lost = np.sort(rng.choice(np.arange(10, n - 10), n // 1000, replace=False))
    keep = np.setdiff1d(np.arange(n), lost)
    prof = tmp_path / "p.json"
    prof.write_text(run.profile.to_json())
    whole, lossy = tmp_path / "whole.csv", tmp_path / "lossy.csv"
    _write(whole, c)
    _write(lossy, c, keep)
    a, _ = _estimate(tmp_path, "whole", whole, prof, capsys)
    b, summary = _estimate(tmp_path, "lossy", lossy, prof, capsys)
    assert b["t_s"].size == keep.size
    np.testing.assert_allclose(b["t_s"], c["t_s"][keep], atol=1e-9)
    marked = np.flatnonzero(b["lost_before"] > 0)
    np.testing.assert_array_equal(marked, np.searchsorted(keep, lost + 1))
    assert summary["timing"]["lost_rows"] == lost.size
    assert summary["timing"]["gaps"] == lost.size
    y = c["tau_ext_nm"][keep]
    rmse_whole = np.sqrt(np.mean((a["tau_ankle_nm"][keep] - y) ** 2))
    rmse_lossy = np.sqrt(np.mean((b["tau_ankle_nm"] - y) ** 2))
    assert rmse_lossy <= 1.02 * rmse_whole
    assert "lost_before" not in a


def test_jitter_of_a_real_time_loop_is_accepted(run, tmp_path, capsys):
    """Timestamps with 10 us of jitter (standard deviation): accepted, the jitter measured;
    the estimate equals the one with exact timestamps (the samples are the same)."""
    c = run.columns
    rng = np.random.default_rng(3)
    t = c["t_s"] + rng.normal(0.0, 10e-6, c["t_s"].size)
    prof = tmp_path / "p.json"
    prof.write_text(run.profile.to_json())
    exact, jittered = tmp_path / "exact.csv", tmp_path / "jit.csv"
    _write(exact, c)
    _write(jittered, c, t=t)
    a, _ = _estimate(tmp_path, "exact", exact, prof, capsys)
    b, summary = _estimate(tmp_path, "jit", jittered, prof, capsys)
    np.testing.assert_allclose(b["tau_ankle_nm"], a["tau_ankle_nm"], atol=1e-9)
    assert 30.0 < summary["timing"]["max_jitter_us"] < 125.0
    assert summary["timing"]["jitter_tolerance_us"] == pytest.approx(125.0, rel=1e-3)


def test_a_wrong_rate_or_wild_timestamps_are_refused_in_plain_words(run, tmp_path, capsys):
    c = run.columns
    prof = tmp_path / "p.json"
    prof.write_text(run.profile.to_json())
    slow = tmp_path / "slow.csv"
    _write(slow, c, t=c["t_s"] * 2000.0 / 1980.0)
    out = tmp_path / "o.csv"
    assert main(["estimate", str(slow), "--profile", str(prof), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "sample rate is 1980 Hz, expected 2000 Hz" in err
    assert "np.float64" not in err
    wild = tmp_path / "wild.csv"
    t = c["t_s"].copy()
    t[500] += 200e-6
    _write(wild, c, t=t)
    assert main(["estimate", str(wild), "--profile", str(prof), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "row 502" in err and "200 us from its sample slot (tolerance 125 us" in err
    assert main(["estimate", str(wild), "--profile", str(prof), "-o", str(out),
                 "--jitter-us", "250"]) == 0


def test_a_long_gap_is_refused_and_the_strict_reader_still_names_a_gap(tmp_path):
    t = np.r_[np.arange(100) * 5e-4, 1.0 + np.arange(100) * 5e-4]
    cols = {"t_s": t, "theta_rad": np.zeros(200), "theta_dot_rad_s": np.zeros(200),
            "tau_robot_nm": np.zeros(200)}
    path = tmp_path / "gap.csv"
    write_csv_atomic(path, cols)
    rec = read_recording(path, uniform=False)
    grid = sample_grid(rec.t_s, 2000.0)
    assert grid.gaps == [(100, 1900)]
    with pytest.raises(RecordingError, match=r"1900 rows \(0.95 s\) are missing before 1 s"):
        fill_gaps(rec, grid)
    with pytest.raises(RecordingError, match="differs from the nominal 0.0005 s"):
        read_recording(path)


def test_two_rows_in_one_sample_period_are_refused():
    t = np.r_[0.0, 5e-4, 6e-4, 1.5e-3, 2e-3, 2.5e-3]
    with pytest.raises(RecordingError, match="two rows in one sample period"):
        sample_grid(t, 2000.0, jitter_s=2e-4)
