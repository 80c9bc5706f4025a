"""Profile from an identification recording upload, through estimation.identify."""

from __future__ import annotations

import re

import pytest

from tests.support.store import EXAMPLE_PROFILE


def _upload(client, auth, subject, raw, *, name="kv5.csv.gz", mime="application/gzip",
            **form):
    return client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify",
                       data={"robot_id": "robot-id", "kind": "impedance", "kv_nm_per_rad": "5",
                             **form},
                       files={"file": (name, raw, mime)}, headers=auth["therapist"])


def test_frictionless_run_against_a_profile_claiming_friction(client, auth, subject, store,
                                                              recordings_dir):
    """The reference ankle has no friction; the base profile claims the thesis's robot's.

    A real mismatch. ``auto`` takes the profile's friction out, finds the recording's
    Coulomb level ~0 (not 3.76 N m), fits it instead and says so in ``warnings``; the
    profile's viscous friction (0.61) cannot be told from B and is still taken out, so
    B is the truth minus 0.61. The plain fit beside it has the whole 1.992."""
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)   # base: gravity, friction
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    r = _upload(client, auth, subject, raw)
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["version"] == 2 and out["source"] == "identification:impedance"
    q = out["fit_quality"]
    assert q["fit"] == "friction-aware" and q["method"] == "auto"
    assert q["coulomb_check"]["agrees"] is False and q["coulomb_check"]["used"] == "fitted"
    assert abs(q["coulomb_nm"]) < 0.1 * EXAMPLE_PROFILE["friction"]["coulomb_nm"]
    assert len(q["warnings"]) == 1 and "disagrees with the base profile" in q["warnings"][0]
    # the README's truth: I = 0.04, B = 1.992, K = 29.78 (gravity of the base profile aside)
    viscous = EXAMPLE_PROFILE["friction"]["viscous_nm_s_per_rad"]
    assert out["profile"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)
    assert out["profile"]["inertia_kg_m2"] == pytest.approx(0.04, rel=0.1)
    assert out["profile"]["damping_nm_s_per_rad"] == pytest.approx(1.992 - viscous, rel=0.1)
    assert q["plain"]["damping_nm_s_per_rad"] == pytest.approx(1.992, rel=0.1)
    assert q["uncertainties"]["stiffness_nm_per_rad"] > 0
    assert out["profile"]["friction"] == EXAMPLE_PROFILE["friction"]
    assert out["recording"]["filename"] == "kv5.csv.gz" and len(out["recording"]["sha256"]) == 64
    assert q["r2"] > 0.9 and q["bode"]["frequency_hz"]
    assert q["bode"]["friction_aware_model_magnitude_db"]


def test_plain_method_is_the_old_fit(client, auth, subject, store, recordings_dir):
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    r = _upload(client, auth, subject, raw, method="plain")
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["fit_quality"]["fit"] == "plain" and out["fit_quality"]["warnings"] == []
    assert out["profile"]["damping_nm_s_per_rad"] == pytest.approx(1.992, rel=0.1)
    assert out["profile"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)


def test_no_base_friction_uses_the_plain_fit(client, auth, subject, recordings_dir):
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    r = _upload(client, auth, subject, raw)              # no base profile at all
    assert r.status_code == 201, r.text
    assert r.json()["fit_quality"]["fit"] == "plain"
    assert r.json()["profile"]["inertia_kg_m2"] == pytest.approx(0.04, rel=0.1)
    r = _upload(client, auth, subject, raw, method="joint")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["method"]


def _friction_run_csv(amplitude_nm: float) -> bytes:
    from sessions.recording_csv import format_bytes
    from tests.estimation.identify.friction_plants import run
    cols = run(amplitude_nm=amplitude_nm, duration_s=30.0, seed=3)
    keep = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad")
    return b"".join(format_bytes({k: cols[k] for k in keep}))


def test_thesis_friction_run_is_recovered_where_the_plain_fit_is_biased(client, auth, subject,
                                                                       store):
    """The case-study ankle behind the thesis's friction (an independent integrator,
    tests/estimation/identify/friction_plants.py), 20 N m peak: the friction-aware fit is
    within 10 %
    of the plant in I, B, K; the plain fit's B is far off (issue 12: +160...+340 %)."""
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)   # the thesis's friction
    r = _upload(client, auth, subject, _friction_run_csv(20.0), name="f.csv", mime="text/csv")
    assert r.status_code == 201, r.text
    out = r.json()
    q = out["fit_quality"]
    assert q["fit"] == "friction-aware" and q["warnings"] == [] and q["moving_share"] >= 0.45
    assert out["profile"]["inertia_kg_m2"] == pytest.approx(0.04, rel=0.1)
    assert out["profile"]["damping_nm_s_per_rad"] == pytest.approx(1.992, rel=0.1)
    assert out["profile"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)
    if q["plain"] is not None:
        assert q["plain"]["damping_nm_s_per_rad"] > 1.5 * 1.992
        assert q["friction_bias"]["damping_nm_s_per_rad"] > 0.5


def test_run_that_barely_moves_is_refused_naming_a_perturbation(client, auth, subject, store):
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)
    r = _upload(client, auth, subject, _friction_run_csv(3.0), name="f.csv", mime="text/csv")
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["file"] and "barely moves" in detail["msg"]
    peak = float(re.search(r"perturbation of ([0-9.]+) N m peak", detail["msg"]).group(1))
    assert 3.0 < peak < 23.0         # more than this run's, within the actuator's limit
    assert len(store.list_profiles(subject["id"])) == 1


def test_a_ramp_is_not_an_impedance_run(client, auth, subject, store, recordings_dir):
    raw = (recordings_dir / "friction-ramp-10nm-per-s.csv.gz").read_bytes()
    r = client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify",
                    data={"robot_id": "robot-id", "kind": "impedance", "kv_nm_per_rad": "5"},
                    files={"file": ("ramp.csv.gz", raw, "application/gzip")},
                    headers=auth["therapist"])
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["file"]
    assert store.list_profiles(subject["id"]) == []


def test_garbage_upload_is_422_naming_file(client, auth, subject):
    r = client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify",
                    data={"robot_id": "robot-id"},
                    files={"file": ("x.csv", b"\x00\x01garbage", "text/csv")},
                    headers=auth["therapist"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["file"]
