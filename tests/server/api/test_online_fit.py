"""Accepting a session's online fit: the worker's per-phase identification
event, made here by the worker's own tracker wrapper on a simulated ankle
(tests/estimation/identify/friction_plants.py), becomes a profile version with provenance
"online, session N, phases ..."; therapist and admin only; audited."""

from __future__ import annotations

import pytest

from estimation.profile import Profile
from estimation.sim.controller import ControllerState
from server.live.frames.online_id import OnlineIdentification
from tests.estimation.identify import friction_plants
from tests.support.store import EXAMPLE_PROFILE

TRUTH = friction_plants.CASE_STUDY


def _base() -> dict:
    # the subject's stale profile on the thesis's robot: K and B off by -30 % and +50 %
    return {**EXAMPLE_PROFILE, "inertia_kg_m2": TRUTH["inertia_kg_m2"],
            "stiffness_nm_per_rad": 0.7 * TRUTH["stiffness_nm_per_rad"],
            "damping_nm_s_per_rad": 1.5 * TRUTH["damping_nm_s_per_rad"],
            "gravity": {"mass_kg": 0.0, "com_distance_m": 0.0}}


@pytest.fixture(scope="module")
def tracked_events():
    """The events the worker stores for 40 s of passive movement (K_v 60, B_v 5)."""
    c = friction_plants.run(duration_s=41.0, seed=21, amplitude_nm=0.0, kv=60.0, bv=5.0,
                            ref_amplitude_rad=0.174)
    events = []
    oid = OnlineIdentification("robot-id", dt_s=0.0005,
                               event=lambda kind, t, p: events.append((kind, t, p)))
    oid.set_session(1, Profile.from_dict(_base()))
    state = ControllerState(seq=0, t_s=0.0, mode="passive", kv_nm_per_rad=60.0,
                            bv_nm_s_per_rad=5.0)
    for i in range(0, len(c["t_s"]), 20):
        oid.on_frame(c["t_s"][i:i + 20], c["theta_rad"][i:i + 20],
                     c["tau_robot_nm"][i:i + 20], state)
    assert events and events[-1][2]["accepted"] is not None
    return events


def _session_with(store, subject, events):
    """A session (ended) on the subject's own robot holding the worker's events."""
    robot = f"robot-{subject['id']}"
    store.add_profile(subject["id"], robot, _base())
    sess = store.start_session(subject["id"], robot, "kalman", {})
    for kind, t, payload in events:
        store.add_event(sess["id"], kind, t, payload)
    store.stop_session(sess["id"])
    return sess


def test_accepted_online_fit_becomes_a_profile_version(client, auth, subject, store,
                                                       tracked_events):
    sess = _session_with(store, subject, tracked_events)
    r = client.post(f"/api/v1/sessions/{sess['id']}/identification/accept",
                    headers=auth["therapist"])
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["version"] == 2 and out["source"] == "identification:online"
    assert out["robot_id"] == sess["robot_id"] and out["recording"]["session_id"] == sess["id"]
    prof = out["profile"]
    for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad"):
        assert prof[name] == pytest.approx(TRUTH[name], rel=0.10), name
    assert prof["friction"] == EXAMPLE_PROFILE["friction"]           # kept from the base
    label = prof["provenance"]["identified"]["impedance"]["method"]
    assert label == f"online, session {sess['id']}, phases 1 passive"
    assert prof["provenance"]["uncertainties"]["stiffness_nm_per_rad"] > 0
    assert out["fit_quality"]["accepted"]["rows_used"] > 0
    entries = store.audit_entries(limit=20, action="accept")
    assert any(e["target"] == f"session:{sess['id']}" for e in entries)


def test_only_therapists_and_admins_accept(client, auth, subject, store, tracked_events):
    sess = _session_with(store, subject, tracked_events)
    for role, code in (("admin", 201), ("therapist", 201)):
        r = client.post(f"/api/v1/sessions/{sess['id']}/identification/accept",
                        headers=auth[role])
        assert r.status_code == code, (role, r.text)
    others = [role for role in auth if role not in ("admin", "therapist")]
    assert others
    for role in others:
        r = client.post(f"/api/v1/sessions/{sess['id']}/identification/accept",
                        headers=auth[role])
        assert r.status_code == 403, (role, r.text)


def test_a_session_without_an_accepted_fit_is_409(client, auth, subject, store,
                                                  tracked_events):
    early = [(k, t, {**p, "accepted": None}) for k, t, p in tracked_events]
    sess = _session_with(store, subject, early)
    r = client.post(f"/api/v1/sessions/{sess['id']}/identification/accept",
                    headers=auth["therapist"])
    # the session's state is in the way, not the request (a 422 would say the request
    # was invalid, which the schema says it is not)
    assert r.status_code == 409 and "no accepted online fit" in r.json()["detail"]
    assert len(store.list_profiles(subject["id"])) == 1
    r = client.post("/api/v1/sessions/999999/identification/accept",
                    headers=auth["therapist"])
    assert r.status_code == 404
