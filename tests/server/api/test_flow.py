"""A therapist's day through the API: log in, subject, profile, live session, phases,
marks, stop, then the clinician's review: session detail, samples, progress, audit."""

from __future__ import annotations

import io

import numpy as np

from sessions.recording_csv import parse_recording
from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT, synthetic_stream


def _login(client, username, password):
    return client.post("/api/v1/auth/token", data={"username": username, "password": password})


def test_login_issues_an_expiring_token(client, users, settings):
    r = _login(client, "therapist-1", "correct horse battery")
    assert r.status_code == 200
    body = r.json()
    assert body["token_type"] == "bearer"
    assert body["expires_in"] == int(settings.token_expire_minutes * 60)
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {body['access_token']}"})
    assert me.json()["username"] == "therapist-1" and me.json()["role"] == "therapist"


def test_failed_logins_back_off_per_username(client, store, new_code):
    name = new_code("slow")
    store.create_user(name, hashed("right-password"), "clinician")
    for _ in range(3):   # the fixture's threshold
        assert _login(client, name, "wrong-password").status_code == 401
    r = _login(client, name, "right-password")   # locked: refused without checking
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    assert "retry" in r.json()["detail"]
    assert _login(client, "therapist-1", "correct horse battery").status_code == 200
    assert _login(client, "nobody-at-all", "whatever-pw").status_code == 401


def test_session_lifecycle_and_review(client, auth, store, new_code):
    t, c = auth["therapist"], auth["clinician"]
    r = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("FLOW")},
                    headers=t)
    assert r.status_code == 201
    sid = r.json()["id"]
    r = client.post(f"/api/v1/subjects/{sid}/profiles",
                    json={"robot_id": "robot-flow", "profile": EXAMPLE_PROFILE,
                          "fit_quality": {"r2": 0.97}}, headers=t)
    assert r.status_code == 201 and r.json()["version"] == 1
    stiff = {**EXAMPLE_PROFILE, "stiffness_nm_per_rad": 29.78}
    r = client.post(f"/api/v1/subjects/{sid}/profiles",
                    json={"robot_id": "robot-flow", "profile": stiff}, headers=t)
    assert r.json()["version"] == 2
    versions = client.get(f"/api/v1/subjects/{sid}/profiles/robot-flow/versions", headers=c)
    assert [v["version"] for v in versions.json()] == [1, 2]
    v1 = client.get(f"/api/v1/subjects/{sid}/profiles/robot-flow/versions/1", headers=c)
    assert v1.json()["fit_quality"] == {"r2": 0.97}

    r = client.post("/api/v1/sessions", json={"robot_id": "robot-flow", "subject_id": sid,
                                              "estimator": "kalman", "params": {"q_tau": 0.002}},
                    headers=t)
    assert r.status_code == 201, r.text
    sess = r.json()
    assert sess["status"] == "live" and sess["profile_version"] == 2
    again = client.post("/api/v1/sessions", json={"robot_id": "robot-flow", "subject_id": sid,
                                                  "estimator": "momentum"}, headers=t)
    assert again.status_code == 409
    # the worker's side: poll, record
    live = store.live_session_for_robot("robot-flow")
    assert live["id"] == sess["id"] and live["profile"]["stiffness_nm_per_rad"] == 29.78
    url = f"/api/v1/sessions/{sess['id']}"
    assert client.post(url + "/phases", json={"mode": "passive", "k_v": 20, "b_v": 1,
                                              "t_s": 0.0}, headers=t).status_code == 201
    seq, smp, est = synthetic_stream(20_000)
    smp["tau_ext_nm"][7_000] = 40.0   # a spike the decimated view must keep
    with store.recorder(sess["id"]) as rec:
        for i in range(0, 20_000, 500):
            rec.append(seq[i:i + 500], {k: v[i:i + 500] for k, v in smp.items()},
                       {k: v[i:i + 500] for k, v in est.items()})
    assert client.post(url + "/phases", json={"mode": "active-1", "k_v": 5, "t_s": 5.0},
                       headers=t).status_code == 201
    assert client.post(url + "/marks", json={"t_s": 6.0, "label": "cramp"},
                       headers=t).status_code == 201
    r = client.post(url + "/stop", headers=t)
    assert r.status_code == 200 and r.json()["status"] == "completed"
    assert client.post(url + "/stop", headers=t).status_code == 409

    detail = client.get(url, headers=c).json()
    assert [p["mode"] for p in detail["phases"]] == ["passive", "active-1"]
    assert [m["label"] for m in detail["metrics"]] == ["passive", "active-1", "all"]
    assert detail["metrics"][0]["n_samples"] == 10_000
    assert [e["payload"] for e in detail["events"]] == [{"label": "cramp"}]

    r = client.get(url + "/samples", params={"t0": 4.0, "t1": 6.0}, headers=c)
    assert r.headers["content-type"].startswith("text/csv")
    rec = parse_recording(io.StringIO(r.text))
    assert len(rec) == 4001 and rec.t_s[0] == 4.0 and rec.t_s[-1] == 6.0
    assert set(rec.phase) == {"passive", "active-1"}
    np.testing.assert_allclose(rec.theta_rad, smp["theta_rad"][8000:12001], atol=1e-6)

    r = client.get(url + "/samples", params={"format": "json", "max_points": 400}, headers=c)
    body = r.json()
    assert body["decimated"] and body["n"] <= 400
    assert max(body["columns"]["tau_ext_nm"]) == 40.0
    assert min(body["columns"]["theta_rad"]) == np.float32(smp["theta_rad"].min())
    # recorded without intervals: the proven band's columns are there, empty
    assert set(body["columns"]["tau_ankle_min_nm"]) == set(body["columns"]["tau_ankle_max_nm"]) \
        == {None}

    prog = client.get(f"/api/v1/subjects/{sid}/progress", headers=c).json()
    rows = prog["rows"]
    assert [(row["mode"], row["k_v_nm_per_rad"]) for row in rows] == [
        ("passive", 20.0), ("active-1", 5.0), ("all", None)]
    assert all(row["stiffness_nm_per_rad"] == 29.78 for row in rows)
    assert rows[0]["rmse_nm"] > 0
    csv_text = client.get(f"/api/v1/subjects/{sid}/progress", params={"format": "csv"},
                          headers=c).text
    assert csv_text.splitlines()[0].startswith("session_id,date,")
    assert len(csv_text.splitlines()) == 4

    listed = client.get("/api/v1/sessions", params={"subject_id": sid, "status": "completed"},
                        headers=c).json()
    assert [s["id"] for s in listed] == [sess["id"]]

    audit = client.get("/api/v1/audit", params={"limit": 1000}, headers=auth["admin"]).json()
    exports = {(a["username"], a["action"], a["target"]) for a in audit}
    assert ("clinician-1", "export", f"session:{sess['id']}") in exports
    assert ("therapist-1", "create", f"subject:{sid}") in exports
    assert ("clinician-1", "export", f"subject:{sid}") in exports
