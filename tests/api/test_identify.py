"""Profile from an identification recording upload, through estimation.identify."""

from __future__ import annotations

import pytest

from tests.support.store import EXAMPLE_PROFILE


def test_impedance_upload_recovers_the_reference_ankle(client, auth, subject, store,
                                                       recordings_dir):
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)   # base: gravity, friction
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    r = client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify",
                    data={"robot_id": "robot-id", "kind": "impedance", "kv_nm_per_rad": "5"},
                    files={"file": ("kv5.csv.gz", raw, "application/gzip")},
                    headers=auth["therapist"])
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["version"] == 2 and out["source"] == "identification:impedance"
    # the README's truth: I = 0.04, B = 1.992, K = 29.78 (gravity of the base profile aside)
    assert out["profile"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)
    assert out["profile"]["inertia_kg_m2"] == pytest.approx(0.04, rel=0.1)
    assert out["profile"]["friction"] == EXAMPLE_PROFILE["friction"]
    assert out["recording"]["filename"] == "kv5.csv.gz" and len(out["recording"]["sha256"]) == 64
    assert out["fit_quality"]["r2"] > 0.9 and out["fit_quality"]["bode"]["frequency_hz"]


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
