"""``talus identify`` end to end: files written, --json keys, refusals (exit 2)."""

from __future__ import annotations

import json

import pytest

from estimation.profile import Profile
from server.cli.main import main


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


def test_identify_friction_impedance_gravity_combine(tmp_path, recordings_dir, capsys):
    ramp = recordings_dir / "friction-ramp-10nm-per-s.csv.gz"
    run = recordings_dir / "ankle-identification-kv5.csv.gz"
    robot, subject, prof = tmp_path / "robot.json", tmp_path / "subject.json", tmp_path / "p.json"

    assert main(["identify", "friction", str(ramp), "--inertia", "0.0281", "-o", str(robot),
                 "--plot", str(tmp_path / "fr.png"), "--json", "--quiet"]) == 0
    out = _json(capsys)
    assert set(out["values"]["friction"]) == {"static_nm", "coulomb_nm",
                                              "viscous_nm_s_per_rad", "stick_velocity_rad_s"}
    assert set(out["uncertainties"]["friction"]) == {"static_nm", "coulomb_nm",
                                                     "viscous_nm_s_per_rad"}
    assert out["values"]["friction"]["coulomb_nm"] == pytest.approx(3.76, rel=0.05)
    assert out["thesis_eq_3_10_as_printed"]["coulomb_nm"] == pytest.approx(4.2, abs=0.05)
    assert out["thesis_arithmetic"]["coulomb_nm"] == pytest.approx(3.764, abs=1e-3)
    assert (tmp_path / "fr.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rp = Profile.from_json(robot.read_text())
    assert rp.provenance["identified"]["friction"]["source"]["sha256"]

    assert main(["identify", "impedance", str(run), "--kv", "5", "--bv", "0", "-o",
                 str(subject), "--plot", str(tmp_path / "bode.png"), "--bode-json",
                 str(tmp_path / "bode.json"), "--json", "--quiet"]) == 0
    out = _json(capsys)
    keys = {"inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad"}
    assert set(out["values"]) == keys and set(out["uncertainties"]) == keys
    assert out["values"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.05)
    assert (tmp_path / "bode.png").stat().st_size > 10_000
    bode = json.loads((tmp_path / "bode.json").read_text())
    assert {"frequency_hz", "magnitude_db", "phase_deg", "coherence",
            "model_magnitude_db"} <= set(bode)

    assert main(["identify", "gravity", "--body-mass-kg", "68", "--foot-length-m", "0.253",
                 "--profile", str(subject), "-o", str(subject), "--json", "--quiet"]) == 0
    out = _json(capsys)
    assert out["values"]["gravity"]["mass_kg"] == pytest.approx(1.258, abs=5e-4)
    assert out["parts"]["m_foot_kg"] == pytest.approx(0.986, abs=5e-4)

    assert main(["identify", "combine", "--robot", str(robot), "--subject", str(subject),
                 "-o", str(prof), "--json", "--quiet"]) == 0
    out = _json(capsys)
    p = Profile.from_json(prof.read_text())
    assert p.friction == rp.friction and p.gravity.mass_kg == pytest.approx(1.258, abs=5e-4)
    assert p.inertia_kg_m2 == pytest.approx(0.04, rel=0.05)
    assert set(p.provenance["identified"]) == {"friction", "impedance", "gravity"}
    assert out["values"]["friction"]["coulomb_nm"] == p.friction.coulomb_nm


def test_identify_refusals_exit_2(tmp_path, recordings_dir, capsys):
    ramp = recordings_dir / "friction-ramp-10nm-per-s.csv.gz"
    out = tmp_path / "x.json"
    assert main(["identify", "impedance", str(ramp), "--kv", "5", "-o", str(out),
                 "--quiet"]) == 2
    assert "too short" in capsys.readouterr().err
    assert not out.exists()
    run = recordings_dir / "mockup-test2-light-friction.csv.gz"
    assert main(["identify", "friction", str(run), "--quiet"]) == 2
    assert "not a torque ramp" in capsys.readouterr().err
    assert main(["identify", "gravity", "--body-mass-kg", "68", "--foot-length-m", "0.253",
                 "-o", str(out)]) == 2
    assert "inertia" in capsys.readouterr().err
