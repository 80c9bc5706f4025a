"""Online identification on the pages: the live feed forwards the worker's
status ``identification`` field unchanged, and the page scripts' pure functions
(web/src/identification.js, run in node) turn it and the subject's profile versions into
the 95 % bands the live page prints and the subject page plots."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from server.dashboard.live_feed import LiveHub
from server.live import wire

ROOT = Path(__file__).resolve().parents[3]
IDENT = {"stiffness_nm_per_rad": 29.6, "stiffness_se_nm_per_rad": 0.5,
         "damping_nm_s_per_rad": 1.98, "damping_se_nm_s_per_rad": 0.07,
         "inertia_kg_m2": 0.04, "inertia_se_kg_m2": 0.0, "phase": "3 passive",
         "learning": True, "rows_used": 60000, "moving_share": 0.6, "prior": "profile",
         "accepted": True, "errors": 0}


def test_live_feed_forwards_the_tracked_values():
    hub = LiveHub(None)
    hub.ingest("r9", "status", wire.status_message("r9", state="streaming",
                                                   identification=IDENT))
    state = hub.feed("r9").state()
    assert state["status"]["identification"] == IDENT


def _node(script: str):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    out = subprocess.run([node, "--input-type=module", "-e", script], cwd=ROOT / "web",
                         capture_output=True, text=True, timeout=60, check=True)
    return json.loads(out.stdout)


def test_live_page_line_has_the_95_percent_bands():
    got = _node("import {trackedText, band} from './src/identification.js';"
                f"const i = {json.dumps(IDENT)};"
                "console.log(JSON.stringify({t: trackedText(i), k: band(29.6, 0.5),"
                " none: trackedText(null), held: trackedText({...i, learning: false,"
                " stiffness_se_nm_per_rad: 0})}))")
    assert got["k"]["lo"] == pytest.approx(29.6 - 1.96 * 0.5)
    assert got["k"]["hi"] == pytest.approx(29.6 + 1.96 * 0.5)
    assert "29.6 N m/rad (95 %: 28.6–30.6)" in got["t"]
    assert "1.98 N m s/rad (95 %: 1.84–2.12)" in got["t"]
    assert "learning" in got["t"] and "can be accepted" in got["t"]
    assert got["none"] == ""
    assert "held" in got["held"] and "(prior)" in got["held"]


def test_subject_page_points_mark_offline_and_online():
    profiles = [
        {"version": 1, "source": "manual", "profile": {"stiffness_nm_per_rad": 20}},
        {"version": 2, "source": "identification:impedance", "robot_id": "r",
         "profile": {"stiffness_nm_per_rad": 30.3, "damping_nm_s_per_rad": 1.99,
                     "provenance": {"uncertainties": {"stiffness_nm_per_rad": 0.49,
                                                      "damping_nm_s_per_rad": 0.02}}}},
        {"version": 3, "source": "identification:online", "robot_id": "r",
         "recording": {"session_id": 7},
         "profile": {"stiffness_nm_per_rad": 29.5, "damping_nm_s_per_rad": 2.05,
                     "provenance": {"uncertainties": {"stiffness_nm_per_rad": 0.9,
                                                      "damping_nm_s_per_rad": 0.1}}}},
    ]
    got = _node("import {identifiedPoints} from './src/identification.js';"
                f"console.log(JSON.stringify(identifiedPoints({json.dumps(profiles)})))")
    assert [(p["kind"], p["version"], p["session_id"]) for p in got] == [
        ("offline", 2, None), ("online", 3, 7)]
    assert got[1]["k"]["lo"] == pytest.approx(29.5 - 1.96 * 0.9)
    assert got[0]["b"]["hi"] == pytest.approx(1.99 + 1.96 * 0.02)
