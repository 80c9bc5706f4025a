"""The authorization matrix: every route, without a token, with an expired or forged one,
and with each role; only the allowed combinations get past 401/403, and nothing about a
subject appears in an error."""

from __future__ import annotations

import numpy as np
import pytest

from server.auth import security
from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT, synthetic_stream

# the admin has every permission; the therapist reads and writes patient data and runs
# sessions; the clinician only reads
READ = {"admin", "therapist", "clinician"}
WRITE = {"admin", "therapist"}
ADMIN = {"admin"}
ALL = {"admin", "therapist", "clinician"}
PUBLIC = {("GET", "/api/v1/health"), ("POST", "/api/v1/auth/token")}

S = "/api/v1/subjects/{subject_id}"
X = "/api/v1/sessions/{session_id}"
#: (method, path template) -> roles allowed. Written out here, independent of the code.
MATRIX = {
    ("GET", "/api/v1/auth/me"): ALL,
    ("POST", "/api/v1/auth/password"): ALL,
    ("POST", "/api/v1/auth/refresh"): ALL,
    ("POST", "/api/v1/auth/logout"): ALL,
    ("GET", "/api/v1/robots"): ALL,
    ("GET", "/api/v1/robots/controllers"): ALL,
    ("GET", "/api/v1/robots/{robot_id}/controller"): ALL,
    ("POST", "/api/v1/robots/{robot_id}/command"): WRITE,
    ("GET", "/api/v1/robots/{robot_id}/checks"): ALL,
    ("POST", "/api/v1/robots/{robot_id}/checks"): WRITE,
    ("GET", "/api/v1/robots/{robot_id}/checks/run"): ALL,
    ("GET", "/api/v1/audit"): ADMIN,
    ("GET", "/api/v1/users"): ADMIN,
    ("POST", "/api/v1/users"): ADMIN,
    ("POST", "/api/v1/users/{user_id}/disable"): ADMIN,
    ("POST", "/api/v1/users/{user_id}/enable"): ADMIN,
    ("PATCH", "/api/v1/users/{user_id}"): ADMIN,
    ("POST", "/api/v1/users/{user_id}/password"): ADMIN,
    ("GET", "/api/v1/subjects"): READ,
    ("POST", "/api/v1/subjects"): WRITE,
    ("GET", S): READ,
    ("PATCH", S): WRITE,
    ("GET", S + "/profiles"): READ,
    ("POST", S + "/profiles"): WRITE,
    ("POST", S + "/profiles/identify"): WRITE,
    ("GET", S + "/profiles/{robot_id}"): READ,
    ("GET", S + "/profiles/{robot_id}/versions"): READ,
    ("GET", S + "/profiles/{robot_id}/versions/{version}"): READ,
    ("GET", S + "/progress"): READ,
    ("GET", S + "/report"): READ,
    ("GET", "/api/v1/identification-jobs/{job_id}"): READ,
    ("GET", "/api/v1/sessions"): READ,
    ("POST", "/api/v1/sessions"): WRITE,
    ("GET", X): READ,
    ("POST", X + "/stop"): WRITE,
    ("POST", X + "/resume"): WRITE,
    ("POST", X + "/phases"): WRITE,
    ("POST", X + "/marks"): WRITE,
    ("POST", X + "/amendments"): WRITE,
    ("POST", X + "/identification/accept"): WRITE,
    ("GET", X + "/samples"): READ,
    ("GET", X + "/report"): READ,
}
CALLERS = ("none", "expired", "forged", "admin", "therapist", "clinician")


def _api_routes(app):
    """(METHOD, path) of every operation in the OpenAPI schema under /api/v1."""
    return {(m.upper(), path) for path, ops in app.openapi()["paths"].items()
            if path.startswith("/api/v1") for m in ops}


def test_the_matrix_covers_every_route(app):
    routes = _api_routes(app)
    assert routes - PUBLIC == {k for k in MATRIX if k in routes}
    missing = {k for k in MATRIX if k not in routes}
    assert missing <= {("POST", S + "/profiles/identify")}, missing


@pytest.fixture(scope="module")
def world(store, users, new_code):
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": new_code("AUTHZ")})
    store.add_profile(subject["id"], "robot-authz", EXAMPLE_PROFILE)
    sess = store.start_session(subject["id"], "robot-authz", "kalman", {})
    seq, smp, est = synthetic_stream(4000)
    with store.recorder(sess["id"]) as rec:
        rec.append(seq, smp, est)
    victim = store.create_user(new_code("victim"), hashed("granite orbit"),
                               "clinician")
    job = store.create_identification_job(subject["id"], "robot-authz", kind="impedance",
                                          method="auto", kv_nm_per_rad=5, bv_nm_s_per_rad=0,
                                          filename="x.csv", upload_bytes=1,
                                          runner_id="authz", max_unfinished=1)
    return {"subject": subject, "session": sess, "victim": victim, "new_code": new_code,
            "job": job}


def _request(world, method, path, role):
    new_code = world["new_code"]
    ids = {"subject_id": world["subject"]["id"], "session_id": world["session"]["id"],
           "user_id": world["victim"]["id"], "robot_id": "robot-authz", "version": 1,
           "job_id": world["job"]["id"]}
    url = path.format(**ids)
    body = None
    if (method, path) == ("POST", "/api/v1/users"):
        body = {"username": new_code("u"), "password": "granite orbit", "role": "clinician"}
    elif (method, path) == ("POST", "/api/v1/auth/logout"):
        body = {"token": "not-a-token"}   # revokes nothing
    elif (method, path) == ("POST", "/api/v1/auth/password"):
        body = {"current_password": "correct horse battery", "new_password": "short"}
    elif (method, path) == ("POST", "/api/v1/subjects"):
        body = {**EXAMPLE_SUBJECT, "code": new_code("NEW")}
    elif (method, path) == ("PATCH", "/api/v1/users/{user_id}"):
        body = {"role": "clinician"}
    elif (method, path) == ("POST", "/api/v1/users/{user_id}/password"):
        body = {"password": "a new pass phrase"}
    elif (method, path) == ("PATCH", S):
        body = {"notes": f"edited by {role}"}
    elif (method, path) == ("POST", S + "/profiles"):
        body = {"robot_id": "robot-authz", "profile": EXAMPLE_PROFILE}
    elif (method, path) == ("POST", "/api/v1/sessions"):
        body = {"robot_id": new_code("robot-"), "subject_id": ids["subject_id"],
                "estimator": "kalman"}
    elif path.endswith("/phases"):
        body = {"mode": "passive", "k_v": 20.0, "t_s": 0.5}
    elif path.endswith("/marks"):
        body = {"t_s": 1.0, "label": "look"}
    elif path.endswith("/amendments"):
        body = {"t_s": 1.0, "text": "the second phase was active-2"}   # live: 409
    elif path.endswith("/command"):
        body = {"v": 1, "k_v_nm_per_rad": 10}     # no robot answers: 409
    elif path.endswith("/checks") and method == "POST":
        body = {"simulate": {"seed": 1}}
    return method, url, body


def _headers(settings, users, tokens, caller):
    if caller == "none":
        return {}
    if caller == "expired":
        u = users["therapist"]
        return {"Authorization": "Bearer " + security.create_token(settings, u["id"],
                                                                   "therapist", -30)}
    if caller == "forged":
        import jwt
        forged = jwt.encode({"sub": str(users["admin"]["id"]), "role": "admin", "iat": 0,
                             "exp": 2**40, "iss": "talus"}, "not-the-secret-" * 4,
                            algorithm="HS256")
        return {"Authorization": "Bearer " + forged}
    return {"Authorization": "Bearer " + tokens[caller]}


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", sorted(MATRIX), ids=lambda r: f"{r[0]} {r[1]}")
def test_route_access(client, app, settings, users, tokens, world, route, caller):
    if route not in _api_routes(app):
        pytest.skip("route not built")
    method, url, body = _request(world, *route, caller)
    r = client.request(method, url, json=body, headers=_headers(settings, users, tokens, caller))
    code = world["subject"]["code"]
    if caller in ("none", "expired", "forged"):
        assert r.status_code == 401, r.text
        assert r.headers.get("www-authenticate") == "Bearer"
        assert "detail" in r.json()
    elif caller not in MATRIX[route]:
        assert r.status_code == 403, r.text
        assert code not in r.text
    else:
        assert r.status_code not in (401, 403) and r.status_code < 500, r.text


def test_a_refused_role_learns_nothing_about_which_subjects_exist(client, world, auth):
    sid = world["subject"]["id"]
    for method, template, body in (("PATCH", S, {"notes": "x"}),
                                   ("POST", S + "/profiles", {"robot_id": "r",
                                                              "profile": EXAMPLE_PROFILE})):
        real = client.request(method, template.format(subject_id=sid), json=body,
                              headers=auth["clinician"])
        fake = client.request(method, template.format(subject_id=99_999), json=body,
                              headers=auth["clinician"])
        assert real.status_code == fake.status_code == 403
        assert real.json() == fake.json()


def test_the_admin_reads_and_runs_and_is_audited(client, world, auth, store, new_code):
    """The admin may read patient data and run sessions; each of those is in the audit log
    under its own name, like anyone else's."""
    sid = world["subject"]["id"]
    r = client.get(S.format(subject_id=sid), headers=auth["admin"])
    assert r.status_code == 200 and r.json()["code"] == world["subject"]["code"]
    assert client.get(S.format(subject_id=99_999), headers=auth["admin"]).status_code == 404
    robot = new_code("robot-adm-")
    r = client.post("/api/v1/sessions", json={"robot_id": robot, "subject_id": sid,
                                              "estimator": "kalman"}, headers=auth["admin"])
    assert r.status_code == 201, r.text
    xid = r.json()["id"]
    assert client.post(f"/api/v1/sessions/{xid}/stop", headers=auth["admin"]).status_code == 200
    r = client.get(f"/api/v1/sessions/{world['session']['id']}/samples?format=csv",
                   headers=auth["admin"])
    assert r.status_code == 200
    audit = client.get("/api/v1/audit", params={"limit": 1000}, headers=auth["admin"]).json()
    mine = [e for e in audit if e.get("username") == "admin-1"]
    targets = {(e["action"], e["target"]) for e in mine}
    assert ("read", f"subject:{sid}") in targets, mine[:5]
    assert any(t == f"session:{xid}" for _, t in targets), mine[:5]
    assert any(t == f"session:{world['session']['id']}" and a != "read" for a, t in targets)


def test_missing_subject_is_404_without_data(client, auth, world):
    r = client.get(S.format(subject_id=99_999), headers=auth["clinician"])
    assert r.status_code == 404 and world["subject"]["code"] not in r.text


def test_refused_writes_change_nothing(client, auth, world, store, new_code):
    sid = world["subject"]["id"]
    before = store.get_subject(sid)
    r = client.patch(S.format(subject_id=sid), json={"body_mass_kg": 99.0},
                     headers=auth["clinician"])
    assert r.status_code == 403
    assert store.get_subject(sid)["body_mass_kg"] == before["body_mass_kg"]
    n = len(store.list_subjects())
    r = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("NO")},
                    headers=auth["clinician"])
    assert r.status_code == 403 and len(store.list_subjects()) == n


def test_disabled_account_token_stops_working(client, settings, store, auth, new_code):
    u = store.create_user(new_code("gone"), hashed("granite orbit"), "clinician")
    headers = {"Authorization": "Bearer " + security.create_token(settings, u["id"], "clinician")}
    assert client.get("/api/v1/subjects", headers=headers).status_code == 200
    assert client.post(f"/api/v1/users/{u['id']}/disable", headers=auth["admin"]).status_code == 200
    r = client.get("/api/v1/subjects", headers=headers)
    assert r.status_code == 401 and "disabled" in r.json()["detail"]
    assert client.post(f"/api/v1/users/{u['id']}/enable", headers=auth["admin"]).status_code == 200
    # enabling again does not revive the old token; a new login works
    assert client.get("/api/v1/subjects", headers=headers).status_code == 401
    fresh = security.create_token(settings, u["id"], "clinician",
                                  version=store.token_version(u["id"]))
    assert client.get("/api/v1/subjects",
                      headers={"Authorization": f"Bearer {fresh}"}).status_code == 200


def test_role_comes_from_the_store_not_the_token(client, settings, users, new_code):
    # a clinician's token that claims "therapist" still acts as a clinician
    import jwt
    tok = jwt.decode(security.create_token(settings, users["clinician"]["id"], "clinician"),
                     options={"verify_signature": False})
    tok["role"] = "therapist"
    forged_role = jwt.encode(tok, settings.secret_key.get_secret_value(), algorithm="HS256")
    r = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("R")},
                    headers={"Authorization": f"Bearer {forged_role}"})
    assert r.status_code == 403


def test_health_needs_no_token(client):
    r = client.get("/api/v1/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    assert np.isin(r.json()["store"], ["sqlite", "postgresql"])
