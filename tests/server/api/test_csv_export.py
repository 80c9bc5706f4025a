"""Exported text cells cannot run as spreadsheet formulas; numbers stay numbers."""

from __future__ import annotations

import csv
import io

from sessions.csv_safe import neutralise
from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)
from tests.support.store import EXAMPLE_PROFILE, synthetic_stream


def test_neutralise():
    for bad in ("=1+1", "+cmd", "-2+3", "@SUM(A1)", "\tx", "\rx", "=HYPERLINK(\"x\")"):
        assert neutralise(bad) == "'" + bad
    for ok in ("robot-1", "kalman", "", "a=b"):
        assert neutralise(ok) == ok
    assert neutralise(-0.5) == -0.5 and neutralise(None) is None


def test_progress_csv_neutralises_a_robot_id_starting_with_minus(client, auth, store, session):
    sid = session["subject_id"]
    store.add_profile(sid, "-cmd", EXAMPLE_PROFILE)
    s = store.start_session(sid, "-cmd", "kalman", {})
    seq, smp, est = synthetic_stream(2000)
    with store.recorder(s["id"]) as rec:
        rec.append(seq, smp, est)
    store.add_phase(s["id"], "active-1", 0.1)
    store.stop_session(s["id"])
    r = client.get(f"/api/v1/subjects/{sid}/progress", params={"format": "csv"},
                   headers=auth["clinician"])
    rows = list(csv.DictReader(io.StringIO(r.text)))
    mine = [row for row in rows if row["session_id"] == str(s["id"])]
    assert mine and {row["robot_id"] for row in mine} == {"'-cmd"}
    samples = client.get(f"/api/v1/sessions/{s['id']}/samples", headers=auth["clinician"])
    body = list(csv.DictReader(io.StringIO(samples.text)))
    assert {row["phase"] for row in body} >= {"active-1"}
    negative = [row for row in body if any(v.startswith("-") for v in row.values())]
    assert negative and all(not v.startswith("'") for row in negative
                            for k, v in row.items() if k != "phase")   # numbers untouched
