"""``talus simulate`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from estimation.profile import Profile
from server.cli.main import main
from sessions.recording_csv import read_recording


def test_simulate_writes_recording_and_profile(tmp_path, capsys):
    rec, prof = tmp_path / "out" / "rec.csv", tmp_path / "out" / "p.json"
    rc = main(["simulate", "--protocol", "ankle-test1", "--subject", "elderly", "--seed", "2",
               "-o", str(rec), "--profile-out", str(prof), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_samples"] == 48000 and summary["subject"] == "elderly"
    r = read_recording(rec)
    assert len(r) == 48000
    assert r.tau_ext_nm is not None and r.theta_ref_rad is not None
    assert list(dict.fromkeys(r.phase)) == ["passive", "active-1"]
    for col in ("tau_passive_true_nm", "tau_active_true_nm", "tau_perturbation_nm"):
        assert col in r.extra
    np.testing.assert_allclose(r.extra["tau_passive_true_nm"] + r.extra["tau_active_true_nm"],
                               r.tau_ext_nm, atol=1e-8)
    p = Profile.from_json(prof.read_text())
    assert p.stiffness_nm_per_rad == 35.0 and p.inertia_kg_m2 == 0.042
    assert p.friction.static_nm == 3.88


def test_simulate_mockup_options(tmp_path):
    rec, prof = tmp_path / "rec.csv", tmp_path / "p.json"
    assert main(["simulate", "--protocol", "mockup-test1", "--friction-scale", "0.1",
                 "--spring-stiffness", "1.2", "-o", str(rec), "--profile-out", str(prof)]) == 0
    r = read_recording(rec)
    np.testing.assert_allclose(r.tau_ext_nm, -1.2 * r.extra["theta_true_rad"], atol=1e-9)
    assert "load_cell_v" in r.extra
    p = Profile.from_json(prof.read_text())
    assert abs(p.friction.static_nm - 0.388) < 1e-12 and p.stiffness_nm_per_rad == 0.0
    assert main(["simulate", "--protocol", "mockup-test1", "--no-friction",
                 "--profile-out", str(prof)]) == 0
    assert Profile.from_json(prof.read_text()).friction.coulomb_nm == 0.0


def test_simulate_list_and_errors(tmp_path, capsys):
    assert main(["simulate", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ("mockup-test2", "ankle-test4", "friction-ramp", "identification",
                 "healthy-adult", "stroke-weak-plantarflexors"):
        assert name in out
    assert main(["simulate", "--protocol", "no-such-test", "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "unknown protocol 'no-such-test'" in err and "mockup-test2" in err
    assert not (tmp_path / "x.csv").exists()
    assert main(["simulate", "--protocol", "ankle-test1", "--subject", "ghost",
                 "-o", str(tmp_path / "x.csv")]) == 2
    assert "unknown subject 'ghost'" in capsys.readouterr().err


def test_simulate_console_script_exit_code(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "server.cli", "simulate", "--protocol", "bad",
                           "-o", str(tmp_path / "x.csv")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "unknown protocol 'bad'" in proc.stderr


def test_unwritable_output_is_one_line_naming_the_path(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for argv in (["simulate", "--protocol", "ankle-test4", "-o", str(blocker / "x.csv")],
                 ["reproduce", "-o", str(blocker / "out")]):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]
        assert err[0].startswith(f"talus {argv[0]}: error: ") and str(blocker) in err[0]
