"""Bad input gets a 422 that names the field, and nothing stored changes."""

from __future__ import annotations

import json

import pytest

from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT


def _fields(r) -> list[str]:
    assert r.status_code == 422, r.text
    return [".".join(str(p) for p in d["loc"]) for d in r.json()["detail"]]


@pytest.mark.parametrize("change,field", [
    ({"body_mass_kg": -70.0}, "body.body_mass_kg"),
    ({"body_mass_kg": 0.0}, "body.body_mass_kg"),
    ({"body_mass_kg": 1000.0}, "body.body_mass_kg"),
    ({"foot_length_m": 3.0}, "body.foot_length_m"),
    ({"foot_length_m": 0.0}, "body.foot_length_m"),
    ({"body_mass_kg": "seventy"}, "body.body_mass_kg"),
    ({"affected_side": "middle"}, "body.affected_side"),
    ({"code": ""}, "body.code"),
    ({"code": "Jane Doe"}, "body.code"),
    ({"nickname": "x"}, "body.nickname"),
    ({"notes": "x" * 5000}, "body.notes"),
])
def test_subject_create_refuses_by_field_and_stores_nothing(client, auth, store, change, field,
                                                            new_code):
    before = len(store.list_subjects())
    r = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("BAD"),
                                              **change}, headers=auth["therapist"])
    assert field in _fields(r)
    assert len(store.list_subjects()) == before


def test_nan_in_json_is_refused(client, auth, store, new_code):
    body = json.dumps({**EXAMPLE_SUBJECT, "code": new_code("NAN")}).replace("70.0", "NaN")
    r = client.post("/api/v1/subjects", content=body,
                    headers={**auth["therapist"], "content-type": "application/json"})
    assert "body.body_mass_kg" in _fields(r)


def test_oversized_body_is_422_naming_body(client, auth, store, settings, new_code):
    before = len(store.list_subjects())
    big = {**EXAMPLE_SUBJECT, "code": new_code("BIG"), "notes": "x" * settings.max_body_bytes}
    r = client.post("/api/v1/subjects", json=big, headers=auth["therapist"])
    assert _fields(r) == ["body"] and "limit" in r.json()["detail"][0]["msg"]
    # without a Content-Length (chunked upload) too
    def chunks():
        data = json.dumps(big).encode()
        for i in range(0, len(data), 4096):
            yield data[i:i + 4096]
    r = client.post("/api/v1/subjects", content=chunks(),
                    headers={**auth["therapist"], "content-type": "application/json"})
    assert _fields(r) == ["body"]
    assert len(store.list_subjects()) == before


def test_patch_refuses_impossible_values_and_keeps_the_subject(client, auth, subject, store):
    url = f"/api/v1/subjects/{subject['id']}"
    for body, field in (({"foot_length_m": 3.0}, "body.foot_length_m"),
                        ({"body_mass_kg": -1}, "body.body_mass_kg"),
                        ({"body_mass_kg": None}, "body.body_mass_kg"),
                        ({"unknown": 1}, "body.unknown")):
        r = client.patch(url, json=body, headers=auth["therapist"])
        assert field in _fields(r)
    assert store.get_subject(subject["id"]) == subject


def test_profile_json_is_validated_by_the_profile_contract(client, auth, subject, store):
    url = f"/api/v1/subjects/{subject['id']}/profiles"
    bad = {**EXAMPLE_PROFILE, "inertia_kg_m2": -0.1}
    r = client.post(url, json={"robot_id": "r1", "profile": bad}, headers=auth["therapist"])
    # the profile contract is in the schema: pydantic names the field
    assert _fields(r) == ["body.profile.inertia_kg_m2"]
    missing = {k: v for k, v in EXAMPLE_PROFILE.items() if k != "friction"}
    r = client.post(url, json={"robot_id": "r1", "profile": missing}, headers=auth["therapist"])
    assert _fields(r) == ["body.profile.friction"]
    r = client.post(url, json={"robot_id": "bad robot!", "profile": EXAMPLE_PROFILE},
                    headers=auth["therapist"])
    assert "body.robot_id" in _fields(r)
    assert store.list_profiles(subject["id"]) == []


def test_session_start_refuses_bad_fields(client, auth, subject, store):
    base = {"robot_id": "robot-bad", "subject_id": subject["id"], "estimator": "kalman"}
    # one body model per estimator: the estimator is the union's tag
    for change, field in (({"estimator": "Kalman Filter"}, "body"),
                          ({"params": {"q_tau": "high"}}, "body.kalman.params.q_tau"),
                          ({"estimator": "magic"}, "body"),
                          ({"params": {"no_such_param": 1.0}}, "body.kalman.params.no_such_param"),
                          ({"subject_id": -1}, "body.kalman.subject_id"),
                          ({"profile_version": 0}, "body.kalman.profile_version"),
                          ({"extra": True}, "body.kalman.extra")):
        r = client.post("/api/v1/sessions", json={**base, **change}, headers=auth["therapist"])
        assert field in _fields(r)
    assert store.live_session_for_robot("robot-bad") is None


def test_phase_and_sample_query_errors(client, auth, subject, store):
    sess = store.start_session(subject["id"], "robot-q", "kalman", {})
    url = f"/api/v1/sessions/{sess['id']}"
    r = client.post(url + "/phases", json={"mode": "passive", "k_v": -5},
                    headers=auth["therapist"])
    assert "body.k_v" in _fields(r)
    r = client.get(url + "/samples", params={"t0": 5, "t1": 1, "format": "json"},
                   headers=auth["clinician"])
    # t1 before t0 is a mistake to report, not an empty interval
    assert r.status_code == 422 and "before t0" in r.text, r.text
    r = client.get(url + "/samples", params={"max_points": 1}, headers=auth["clinician"])
    assert "query.max_points" in _fields(r)
    r = client.get(url + "/samples", params={"format": "xml"}, headers=auth["clinician"])
    assert "query.format" in _fields(r)
    assert store.get_session(sess["id"])["phases"] == []
    store.stop_session(sess["id"])
