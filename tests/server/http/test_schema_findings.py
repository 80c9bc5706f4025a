"""What a schema-driven fuzzer found: a metric that is not a number made the progress JSON
a 500; a ``max_points`` the schema allows was refused when it was above JSON's row limit."""

from __future__ import annotations

import math

import pytest
import sqlalchemy as sa

from server.api import sessions as sessions_api
from tests.support.store import synthetic_stream


@pytest.fixture()
def recorded(store, session):
    seq, smp, est = synthetic_stream(3000)
    with store.recorder(session["id"]) as rec:
        rec.append(seq, smp, est)
    return session


def _a_nan_in_the_record(store, session_id: int) -> None:
    """The NaN each backend can hold: in a metric's JSON on SQLite, in a phase's float
    column (K_v) on PostgreSQL (whose JSON refuses NaN, and SQLite's REAL stores it as NULL)."""
    from sessions.models import Metric
    if store.backend == "sqlite":
        with store.write() as s:
            m = s.scalars(sa.select(Metric).where(Metric.session_id == session_id)).first()
            m.values = {**m.values, "rmse_nm": math.nan, "lag_s": math.inf}
    else:
        with store.engine.begin() as conn:
            conn.execute(sa.text("UPDATE phases SET k_v = 'NaN'::float8 "
                                 "WHERE session_id = :sid"), {"sid": session_id})


def test_progress_with_a_metric_that_is_not_a_number(client, auth, store, recorded):
    sid = recorded["id"]
    store.add_phase(sid, "passive", 0.0)
    store.add_phase(sid, "active-1", 0.5)
    store.stop_session(sid)
    _a_nan_in_the_record(store, sid)
    url = f"/api/v1/subjects/{recorded['subject_id']}/progress"
    r = client.get(url, headers=auth["clinician"])
    assert r.status_code == 200, r.text[:300]
    assert "NaN" not in r.text and "Infinity" not in r.text
    rows = r.json()["rows"]
    column = "rmse_nm" if store.backend == "sqlite" else "k_v_nm_per_rad"
    assert rows and any(row["mode"] != "all" and row[column] is None for row in rows)
    fhir = client.get(url, params={"format": "fhir"}, headers=auth["clinician"])
    assert fhir.status_code == 200 and "NaN" not in fhir.text


def test_every_allowed_max_points_is_served(client, auth, recorded, monkeypatch):
    # JSON's row limit lowered under the recorded 3000 samples (the real one is 200 000)
    monkeypatch.setattr(sessions_api, "MAX_JSON_ROWS", 1000)
    url = f"/api/v1/sessions/{recorded['id']}/samples"
    for points in (2, 999, 2500, 1_000_000):
        r = client.get(url, params={"format": "json", "max_points": points},
                       headers=auth["clinician"])
        assert r.status_code == 200, (points, r.text[:300])
        body = r.json()
        assert 2 <= body["n"] <= min(points, 1000)
        assert body["decimated"] is True
    # without max_points the limit is still a 422 that says what to do
    r = client.get(url, params={"format": "json"}, headers=auth["clinician"])
    assert r.status_code == 422 and "max_points" in r.text
    csv = client.get(url, params={"format": "csv", "max_points": 2500},
                     headers=auth["clinician"])
    assert csv.status_code == 200 and csv.text.count("\n") > 1000    # CSV is not capped
