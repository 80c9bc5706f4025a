"""Profile from an identification recording upload, through estimation.identify."""

from __future__ import annotations

import re

import pytest

from tests.support.jobs import follow
from tests.support.store import EXAMPLE_PROFILE


def _post(client, auth, subject, raw, *, name="kv5.csv.gz", mime="application/gzip",
          role="therapist", **form):
    return client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify",
                       data={"robot_id": "robot-id", "kind": "impedance", "kv_nm_per_rad": "5",
                             **form},
                       files={"file": (name, raw, mime)}, headers=auth[role])


def _identify(client, auth, subject, raw, **kw):
    """The finished job of an upload (202, then followed to its end)."""
    return follow(client, _post(client, auth, subject, raw, **kw), auth["therapist"])


def _profile_of(job):
    assert job["state"] == "done", job
    assert job["progress"] == 1.0 and job["error"] is None and job["finished_at"]
    return job["profile"]


def test_frictionless_run_against_a_profile_claiming_friction(client, auth, subject, store,
                                                              recordings_dir):
    """The reference ankle has no friction; the base profile claims the thesis's robot's.

    A real mismatch. ``auto`` takes the profile's friction out, finds the recording's
    Coulomb level ~0 (not 3.76 N m), fits it instead and says so in ``warnings``; the
    profile's viscous friction (0.61) cannot be told from B and is still taken out, so
    B is the truth minus 0.61. The plain fit beside it has the whole 1.992."""
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)   # base: gravity, friction
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    out = _profile_of(_identify(client, auth, subject, raw))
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
    out = _profile_of(_identify(client, auth, subject, raw, method="plain"))
    assert out["fit_quality"]["fit"] == "plain" and out["fit_quality"]["warnings"] == []
    assert out["profile"]["damping_nm_s_per_rad"] == pytest.approx(1.992, rel=0.1)
    assert out["profile"]["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)


def test_no_base_friction_uses_the_plain_fit(client, auth, subject, recordings_dir):
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    out = _profile_of(_identify(client, auth, subject, raw))     # no base profile at all
    assert out["fit_quality"]["fit"] == "plain"
    assert out["profile"]["inertia_kg_m2"] == pytest.approx(0.04, rel=0.1)
    job = _identify(client, auth, subject, raw, method="joint")
    assert job["state"] == "failed" and job["profile"] is None
    assert job["error"].startswith("method: joint takes the base profile's friction out")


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
    of the plant in I, B, K; the plain fit's B is far off (+160...+340 %)."""
    store.add_profile(subject["id"], "robot-id", EXAMPLE_PROFILE)   # the thesis's friction
    out = _profile_of(_identify(client, auth, subject, _friction_run_csv(20.0), name="f.csv",
                                mime="text/csv"))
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
    job = _identify(client, auth, subject, _friction_run_csv(3.0), name="f.csv", mime="text/csv")
    assert job["state"] == "failed" and job["profile"] is None, job
    assert job["error"].startswith("file: ") and "barely moves" in job["error"]
    peak = float(re.search(r"perturbation of ([0-9.]+) N m peak", job["error"]).group(1))
    assert 3.0 < peak < 23.0         # more than this run's, within the actuator's limit
    assert len(store.list_profiles(subject["id"])) == 1


def test_a_ramp_is_not_an_impedance_run(client, auth, subject, store, recordings_dir):
    raw = (recordings_dir / "friction-ramp-10nm-per-s.csv.gz").read_bytes()
    job = _identify(client, auth, subject, raw, name="ramp.csv.gz")
    assert job["state"] == "failed" and job["error"].startswith("file: ")
    assert store.list_profiles(subject["id"]) == []


def test_garbage_upload_fails_the_job_naming_file(client, auth, subject, store):
    job = _identify(client, auth, subject, b"\x00\x01garbage", name="x.csv", mime="text/csv")
    assert job["state"] == "failed" and job["profile"] is None
    assert job["error"].startswith("file: ") and "'t_s' is missing" in job["error"]
    assert "(header: \\x00\\x01garbage)" in job["error"]    # PostgreSQL's text takes no NUL
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256))           # what schemathesis sends
    job = _identify(client, auth, subject, png, name="x.png", mime="image/png")
    assert job["state"] == "failed" and job["error"].startswith("file: ")
    assert store.list_profiles(subject["id"]) == []
