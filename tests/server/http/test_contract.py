"""The OpenAPI document is the API (the failures schemathesis found, each
reproduced here; tests/server/api/test_schemathesis.py runs schemathesis itself)."""

from __future__ import annotations

from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT


def test_options_and_unknown_methods_get_405_with_the_full_allow(client, auth):
    for path, methods in (("/api/v1/sessions", {"GET", "POST"}),
                          ("/api/v1/subjects", {"GET", "POST"}),
                          ("/api/v1/subjects/1", {"GET", "PATCH"}),
                          ("/api/v1/subjects/1/profiles", {"GET", "POST"}),
                          ("/api/v1/subjects/1/profiles/identify", {"POST"})):
        for method in ("OPTIONS", "PUT", "DELETE"):
            r = client.request(method, path, headers=auth["admin"])
            assert r.status_code == 405, (method, path)
            assert set(r.headers["allow"].split(", ")) == methods, (method, path)


def test_invalid_json_is_a_documented_422(client, auth):
    for path in ("/api/v1/subjects", "/api/v1/sessions", "/api/v1/users"):
        r = client.post(path, content=b"\xff\xfe\xfd", headers={
            **auth["admin"], "content-type": "application/json"})
        assert r.status_code == 422, (path, r.text)
        assert r.json()["detail"][0]["loc"] == ["body"]


def test_a_broken_form_body_is_a_documented_422(client, auth, store):
    # Starlette's parser answers a broken multipart body with a bare 400 that the
    # document does not name (schemathesis found it on the identification upload)
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": "FORM-01"})
    boundary = "d40bd5e5f5889da0f6a6e963fda77e1d"
    body = (f"--{boundary}\r\n".encode() + "\U000b184f\u00b6\u00b9".encode()
            + f"--{boundary}--\r\n".encode())
    r = client.post(f"/api/v1/subjects/{subject['id']}/profiles/identify", content=body,
                    headers={**auth["admin"],
                             "content-type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body"]
    assert r.json()["detail"][0]["type"] == "form_invalid"


def test_every_422_has_one_documented_shape(client, auth, app):
    doc = app.openapi()
    assert doc["components"]["schemas"]["ValidationErrors"]["properties"]["detail"][
        "type"] == "array"
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            ref = op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"]
            assert ref.endswith("/ValidationErrors"), (method, path)
            if path not in ("/api/v1/health", "/api/v1/auth/token"):
                assert {"401", "403"} <= set(op["responses"]), (method, path)
    r = client.post("/api/v1/users", headers=auth["admin"])     # no body
    assert r.status_code == 422 and isinstance(r.json()["detail"], list)


def test_schema_violating_requests_are_refused(client, auth, session):
    assert client.get("/api/v1/sessions", params={"until": "0.5"},
                      headers=auth["admin"]).status_code == 422
    assert client.get("/api/v1/sessions", params={"since": "2026-01-01"},
                      headers=auth["admin"]).status_code == 422
    assert client.get("/api/v1/sessions", params={"since": "2026-01-01T00:00:00Z"},
                      headers=auth["admin"]).status_code == 200
    r = client.post(f"/api/v1/sessions/{session['id']}/marks", json={"t_s": False},
                    headers=auth["therapist"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "t_s"]


def test_schema_valid_requests_are_accepted(client, auth, session, store, app):
    r = client.get(f"/api/v1/sessions/{session['id']}/samples",
                   params={"t0": -1e9, "t1": 999999999.0, "max_points": 2},
                   headers=auth["clinician"])
    assert r.status_code == 200                      # the widest range the schema allows
    # an end before the start is no interval: a 422 naming t1 (the schema cannot say it,
    # the route's description does)
    r = client.get(f"/api/v1/sessions/{session['id']}/samples",
                   params={"t0": 999999999.0, "t1": -1e9, "max_points": 2},
                   headers=auth["clinician"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "t1"
    schema = app.openapi()["components"]["schemas"]
    # what the schema allows the route takes, what it refuses it does not allow
    assert "null" not in str(schema["SubjectUpdate"]["properties"]["affected_side"])
    r = client.patch(f"/api/v1/subjects/{session['subject_id']}",
                     json={"affected_side": None}, headers=auth["therapist"])
    assert r.status_code == 422
    assert set(schema["ProfileIn"]["required"]) == {"inertia_kg_m2", "damping_nm_s_per_rad",
                                                    "gravity", "friction"}
    assert client.post(f"/api/v1/subjects/{session['subject_id']}/profiles",
                       json={"robot_id": "r", "profile": {}},
                       headers=auth["therapist"]).status_code == 422
    r = client.post(f"/api/v1/subjects/{session['subject_id']}/profiles",
                    json={"robot_id": "r", "profile": {**EXAMPLE_PROFILE, "note": "kept"}},
                    headers=auth["therapist"])
    assert r.status_code == 201
    estimators = {m["properties"]["estimator"]["const"]
                  for name, m in schema.items() if name.startswith("SessionStart")}
    assert estimators == {"momentum", "kalman", "kalman-momentum"}
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": "CONTRACT1"})
    store.add_profile(subject["id"], "robot-c", EXAMPLE_PROFILE)
    r = client.post("/api/v1/sessions", json={
        "robot_id": "robot-c", "subject_id": subject["id"], "estimator": "momentum",
        "params": {"k_i": 0.85, "friction_load": 0}}, headers=auth["therapist"])
    assert r.status_code == 201 and r.json()["params"]["k_i"] == 0.85


def test_a_phase_before_the_current_one_is_a_409(client, auth, session):
    url = f"/api/v1/sessions/{session['id']}/phases"
    assert client.post(url, json={"mode": "passive", "t_s": 5.0},
                       headers=auth["therapist"]).status_code == 201
    r = client.post(url, json={"mode": "active-1", "t_s": 1.0}, headers=auth["therapist"])
    assert r.status_code == 409 and "before the start" in r.json()["detail"]
