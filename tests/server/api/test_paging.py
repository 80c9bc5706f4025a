"""The lists page the same way (``limit``/``offset``, ``X-Total-Count``, RFC 8288 ``Link``),
filter by subject code and start day; the samples export refuses ``t1 < t0``, rounds the
sample time to 0.1 us, writes ``held`` as a JSON boolean, and the review page's own
drawing (``purpose=plot``) writes no audit row while an export does."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from tests.support.store import EXAMPLE_SUBJECT, synthetic_stream

LINK_RE = re.compile(r'<([^>]+)>; rel="(\w+)"')


def _links(resp) -> dict[str, str]:
    return {rel: url for url, rel in LINK_RE.findall(resp.headers.get("Link", ""))}


@pytest.fixture(scope="module")
def five_sessions(client, auth, new_code):
    """Five completed sessions of one new subject on one robot."""
    t = auth["therapist"]
    code = new_code("PG")
    sid = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": code},
                      headers=t).json()["id"]
    ids = []
    for _ in range(5):
        s = client.post("/api/v1/sessions", json={"robot_id": "robot-pg", "subject_id": sid,
                                                  "estimator": "kalman"}, headers=t).json()
        assert client.post(f"/api/v1/sessions/{s['id']}/stop", headers=t).status_code == 200
        ids.append(s["id"])
    return {"code": code, "subject_id": sid, "ids": ids}


def test_sessions_page_with_total_and_links(client, auth, five_sessions):
    code = five_sessions["code"]
    r = client.get("/api/v1/sessions", params={"subject_code": code, "limit": 2},
                   headers=auth["clinician"])
    assert r.status_code == 200
    assert r.headers["X-Total-Count"] == "5"
    assert [s["id"] for s in r.json()] == five_sessions["ids"][::-1][:2]   # newest first
    links = _links(r)
    assert set(links) == {"next", "first", "last"}        # no prev on the first page
    assert links["next"].startswith("/api/v1/sessions?")
    # following next, then last, walks the whole list once
    seen = [s["id"] for s in r.json()]
    url = links["next"]
    while url:
        page = client.get(url, headers=auth["clinician"])
        assert page.headers["X-Total-Count"] == "5"
        seen += [s["id"] for s in page.json()]
        assert "prev" in _links(page)
        url = _links(page).get("next")
    assert seen == five_sessions["ids"][::-1]
    last = client.get(links["last"], headers=auth["clinician"])
    assert [s["id"] for s in last.json()] == [five_sessions["ids"][0]]
    assert "subject_code=" + code in links["last"]       # the filters are kept


def test_sessions_by_start_day(client, auth, five_sessions):
    code = five_sessions["code"]
    today = datetime.now(UTC).date()
    r = client.get("/api/v1/sessions", params={"subject_code": code, "on": today.isoformat()},
                   headers=auth["therapist"])
    assert r.headers["X-Total-Count"] == "5" and len(r.json()) == 5
    other = (today - timedelta(days=3)).isoformat()
    r = client.get("/api/v1/sessions", params={"subject_code": code, "on": other},
                   headers=auth["therapist"])
    assert r.headers["X-Total-Count"] == "0" and r.json() == []
    assert client.get("/api/v1/sessions", params={"on": "31-01-2026"},
                      headers=auth["therapist"]).status_code == 422


def test_subjects_page_the_same_way_and_filter_by_code(client, auth, five_sessions):
    r = client.get("/api/v1/subjects", params={"limit": 1}, headers=auth["clinician"])
    total = int(r.headers["X-Total-Count"])
    assert total >= 1 and len(r.json()) == 1
    assert ("next" in _links(r)) == (total > 1)
    r = client.get("/api/v1/subjects", params={"code": five_sessions["code"]},
                   headers=auth["clinician"])
    assert r.headers["X-Total-Count"] == "1"
    assert [s["id"] for s in r.json()] == [five_sessions["subject_id"]]
    # the same bounds on both lists
    for path in ("/api/v1/subjects", "/api/v1/sessions"):
        assert client.get(path, params={"limit": 1001},
                          headers=auth["clinician"]).status_code == 422
        assert client.get(path, params={"limit": 1000},
                          headers=auth["clinician"]).status_code == 200


def test_the_list_headers_are_in_the_openapi_document(client):
    doc = client.get("/openapi.json").json()
    for path in ("/api/v1/sessions", "/api/v1/subjects"):
        headers = doc["paths"][path]["get"]["responses"]["200"].get("headers", {})
        assert {"X-Total-Count", "Link"} <= set(headers), path


@pytest.fixture(scope="module")
def recorded(client, auth, store, new_code):
    t = auth["therapist"]
    sid = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("PGS")},
                      headers=t).json()["id"]
    sess = client.post("/api/v1/sessions", json={"robot_id": "robot-pgs", "subject_id": sid,
                                                 "estimator": "kalman"}, headers=t).json()
    n = 4000
    # a start time whose multiples of 0.5 ms are not exact binary fractions
    seq, smp, est = synthetic_stream(n, t0=165.8995)
    est["held"] = (np.arange(n) // 100) % 2 == 1
    with store.recorder(sess["id"]) as rec:
        for i in range(0, n, 1000):
            rec.append(seq[i:i + 1000], {k: v[i:i + 1000] for k, v in smp.items()},
                       {k: v[i:i + 1000] for k, v in est.items()})
    assert client.post(f"/api/v1/sessions/{sess['id']}/stop", headers=t).status_code == 200
    return {"session_id": sess["id"], "subject_id": sid, "t": smp["t_s"], "held": est["held"]}


def test_samples_t1_before_t0_is_refused(client, auth, recorded):
    url = f"/api/v1/sessions/{recorded['session_id']}/samples"
    r = client.get(url, params={"t0": 166.5, "t1": 166.0}, headers=auth["clinician"])
    assert r.status_code == 422
    assert "t1" in r.text and "before t0" in r.text


def test_json_times_rounded_to_the_sample_and_held_boolean(client, auth, recorded):
    url = f"/api/v1/sessions/{recorded['session_id']}/samples"
    r = client.get(url, params={"format": "json"}, headers=auth["clinician"])
    assert r.status_code == 200
    cols = r.json()["columns"]
    t = cols["t_s"]
    assert len(t) == recorded["t"].size
    # every time a whole number of 0.1 us, within 1e-7 s of the recorded one
    assert all(len(repr(x).split(".")[-1]) <= 7 for x in t), [x for x in t if
                                                             len(repr(x).split(".")[-1]) > 7][:3]
    assert np.max(np.abs(np.array(t) - recorded["t"])) <= 0.5e-7
    assert cols["held"] == [bool(x) for x in recorded["held"]]
    assert all(type(x) is bool for x in cols["held"])


def test_the_page_drawing_is_not_an_export_but_an_export_is(client, auth, store, recorded):
    url = f"/api/v1/sessions/{recorded['session_id']}/samples"
    target = f"session:{recorded['session_id']}"

    def exports() -> int:
        return sum(1 for e in store.audit_entries(limit=1000, action="export")
                   if e["target"] == target)

    before = exports()
    r = client.get(url, params={"format": "json", "max_points": 800, "purpose": "plot"},
                   headers=auth["clinician"])
    assert r.status_code == 200 and r.json()["decimated"] is True
    assert exports() == before
    # a plot is a screen's worth, never a way round the export's audit
    from server.api.sessions import PLOT_DEFAULT_POINTS, PLOT_MAX_POINTS
    for asked, most in ((None, PLOT_DEFAULT_POINTS), (200_000, PLOT_MAX_POINTS)):
        r = client.get(url, params={"format": "json", "purpose": "plot",
                                    **({"max_points": asked} if asked else {})},
                       headers=auth["clinician"])
        assert r.status_code == 200 and r.json()["n"] <= most
    assert exports() == before
    assert client.get(url, params={"format": "csv"}, headers=auth["clinician"]).status_code == 200
    assert exports() == before + 1


def test_phase_gains_go_by_their_unit_suffixed_names(client, auth, store, subject):
    sess = store.start_session(subject["id"], "robot-names", "kalman", {})
    url = f"/api/v1/sessions/{sess['id']}/phases"
    t = auth["therapist"]
    r = client.post(url, json={"mode": "passive", "k_v_nm_per_rad": 30.0,
                               "b_v_nm_s_per_rad": 2.5, "t_s": 0.0}, headers=t)
    assert r.status_code == 201, r.text
    assert (r.json()["k_v_nm_per_rad"], r.json()["b_v_nm_s_per_rad"]) == (30.0, 2.5)
    # an older client's short names still work, and read back under both
    r = client.post(url, json={"mode": "active-1", "k_v": 40.0, "t_s": 1.0}, headers=t)
    assert r.status_code == 201 and r.json()["k_v_nm_per_rad"] == 40.0
    phases = client.get(f"/api/v1/sessions/{sess['id']}", headers=t).json()["phases"]
    assert [(p["k_v_nm_per_rad"], p["k_v"]) for p in phases] == [(30.0, 30.0), (40.0, 40.0)]
    # one quantity, one value: not both names at once
    r = client.post(url, json={"mode": "active-2", "k_v": 40.0, "k_v_nm_per_rad": 41.0},
                    headers=t)
    assert r.status_code == 422 and "not both" in r.text


def test_a_bound_broken_is_given_with_the_problem(client, auth, new_code):
    """The bound a number broke comes with its problem (``ctx``), never the input: a page
    says it in its own unit ("Foot length must be less than 40 cm")."""
    r = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": new_code("BND"),
                                              "foot_length_m": 3.0}, headers=auth["therapist"])
    assert r.status_code == 422
    (d,) = r.json()["detail"]
    assert d["loc"] == ["body", "foot_length_m"] and d["ctx"] == {"lt": 0.4}
    assert "input" not in d and "3.0" not in r.text


def test_every_list_pages_the_same_way(client, auth, five_sessions):
    """Every list the API answers (found from its own OpenAPI document, so a new list cannot
    be forgotten) takes ``limit``/``offset``, documents its headers and says its total and
    its pages."""
    doc = client.get("/openapi.json").json()
    values = {"subject_id": str(five_sessions["subject_id"]), "robot_id": "robot-pg"}
    lists = []
    for path, ops in doc["paths"].items():
        op = ops.get("get")
        ok = (op or {}).get("responses", {}).get("200", {})
        schema = ok.get("content", {}).get("application/json", {}).get("schema", {})
        if schema.get("type") != "array":
            continue
        params = {p["name"] for p in op.get("parameters", [])}
        assert {"limit", "offset"} <= params, path
        assert {"X-Total-Count", "Link"} <= set(ok.get("headers", {})), path
        for name, value in values.items():
            path = path.replace("{" + name + "}", value)
        assert "{" not in path, f"no value for a parameter of {path}"
        lists.append(path)
    assert len(lists) >= 8, lists
    for path in lists:
        full = client.get(path, headers=auth["admin"])
        assert full.status_code == 200, (path, full.text)
        total = int(full.headers["X-Total-Count"])
        assert total >= len(full.json())
        one = client.get(path, params={"limit": 1, "offset": 0}, headers=auth["admin"])
        assert one.status_code == 200 and len(one.json()) == min(1, total), path
        links = _links(one)
        assert "first" in links and "last" in links, (path, one.headers.get("Link"))
        assert ("next" in links) == (total > 1), path
