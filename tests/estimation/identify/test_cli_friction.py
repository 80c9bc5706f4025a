"""``talus identify impedance`` behind friction: the friction-aware fit by
default when the profile holds friction, the plain one by option, refusals that name a
sufficient perturbation; the simulator's ``identification-friction`` protocol."""

from __future__ import annotations

import json
import re

import pytest

from server.cli.main import main

TRUTH = {"inertia_kg_m2": 0.04, "damping_nm_s_per_rad": 1.992, "stiffness_nm_per_rad": 29.78}


@pytest.fixture(scope="module")
def robot(tmp_path_factory, recordings_dir):
    """A robot profile from the reference ramp (the thesis's friction), as on the robot."""
    path = tmp_path_factory.mktemp("robot") / "robot.json"
    assert main(["identify", "friction", str(recordings_dir / "friction-ramp-10nm-per-s.csv.gz"),
                 "--inertia", "0.0281", "-o", str(path), "--quiet"]) == 0
    return path


def _simulate(tmp_path, protocol, seed=3):
    run = tmp_path / f"{protocol}.csv"
    assert main(["simulate", "--protocol", protocol, "--seed", str(seed), "-o", str(run)]) == 0
    return run


def test_friction_aware_by_default_plain_by_option(tmp_path, robot, capsys):
    run = _simulate(tmp_path, "identification-friction")
    capsys.readouterr()
    assert main(["identify", "impedance", str(run), "--kv", "5", "--profile", str(robot),
                 "--json", "--quiet", "--bode-json", str(tmp_path / "bode.json"),
                 "--plot", str(tmp_path / "bode.png"), "-o", str(tmp_path / "s.json")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"].startswith("friction-aware")
    for name, true in TRUTH.items():
        assert out["values"][name] == pytest.approx(true, rel=0.10), name
    assert out["fit"]["moving_share"] >= 0.45
    # the plain fit beside it, and how much friction biased it
    assert out["friction_bias"]["damping_nm_s_per_rad"] > 0.5
    bode = json.loads((tmp_path / "bode.json").read_text())
    assert {"friction_aware_model_magnitude_db", "friction_bias"} <= set(bode)
    assert (tmp_path / "bode.png").stat().st_size > 10_000
    prof = json.loads((tmp_path / "s.json").read_text())
    assert "friction-aware" in prof["provenance"]["identified"]["impedance"]["method"]

    assert main(["identify", "impedance", str(run), "--kv", "5", "--profile", str(robot),
                 "--method", "plain", "--json", "--quiet"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["method"] == "plain"
    assert plain["values"]["damping_nm_s_per_rad"] > 1.5 * TRUTH["damping_nm_s_per_rad"]


def test_thesis_run_refused_with_a_sufficient_perturbation(tmp_path, robot, capsys):
    run = _simulate(tmp_path, "identification")
    capsys.readouterr()
    assert main(["identify", "impedance", str(run), "--kv", "5", "--profile", str(robot),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    peak = float(re.search(r"of ([0-9.]+) N m peak \(([0-9.]+) N m RMS", err).group(1))
    assert 15.0 < peak < 25.0


def test_friction_method_needs_friction(tmp_path, capsys):
    run = _simulate(tmp_path, "identification-friction")
    capsys.readouterr()
    assert main(["identify", "impedance", str(run), "--kv", "5", "--method", "joint",
                 "--quiet"]) == 2
    assert "needs --profile" in capsys.readouterr().err
