"""The live stream: decimation that keeps spikes, the frames a browser receives, the
per-phase metrics, and the 3D view reached through the proxy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from server.dashboard.cookie_auth import COOKIE
from server.dashboard.live_feed import BUCKET_S, Ring, decimate
from server.live import wire

FS = 2000.0


def test_decimate_keeps_every_bucket_extreme_in_order():
    rng = np.random.default_rng(3)
    t = np.arange(0, 1.0, 1 / FS)
    x = rng.normal(size=(t.size, 2))
    x[777, 0] = 50.0                      # a one-sample spike
    starts, first, second = decimate(t, x, BUCKET_S, t_end=1.0)
    per = int(round(BUCKET_S * FS))
    assert starts.size == t.size // per
    blocks = x.reshape(-1, per, 2)
    lo, hi = blocks.min(axis=1), blocks.max(axis=1)
    np.testing.assert_array_equal(np.minimum(first, second), lo)
    np.testing.assert_array_equal(np.maximum(first, second), hi)
    assert first[777 // per, 0] == 50.0 or second[777 // per, 0] == 50.0


def test_decimate_drops_the_incomplete_last_bucket():
    t = np.arange(0, 0.0155, 1 / FS)
    starts, _, _ = decimate(t, t[:, None], BUCKET_S, t_end=0.010)
    assert starts.tolist() == [0.0]


def test_ring_wraps_around():
    r = Ring(10, 1)
    r.extend(np.arange(7.0)[:, None])
    n, rows = r.since(0)
    r.extend(np.arange(7.0, 15.0)[:, None])
    n2, rows2 = r.since(n)
    assert n2 == 15 and rows2[:, 0].tolist() == list(range(7, 15))
    assert r.last(3)[:, 0].tolist() == [12.0, 13.0, 14.0]
    assert r.since(0)[1][:, 0].tolist() == list(range(5, 15))   # only what the ring holds


def _feed(hub, t0: float, n: int, seq0: int, spike_at: int | None = None) -> None:
    t = t0 + np.arange(n) / FS
    theta = 0.2 * np.sin(2 * np.pi * t)
    if spike_at is not None:
        theta[spike_at] = 0.9
    tau_robot = 2.0 * np.ones(n)
    tau_ext = np.ones(n)
    for i in range(0, n, 20):
        s = slice(i, i + 20)
        hub.ingest("sim-1", "samples", wire.encode_samples(
            seq0 + i, t[s], theta[s], 0.0, tau_robot[s], theta[s] * 0.5, tau_ext[s]))
        hub.ingest("sim-1", "estimates", wire.encode_estimates(
            seq0 + i, t[s], 1.5, 0.5, 1.0, 0.1))


def _frames(ws, k: int) -> list[dict]:
    out = []
    while len(out) < k:
        m = json.loads(ws.receive_text())
        if m["type"] == "d":
            out.append(m)
    return out


def test_stream_sends_decimated_frames_with_the_spike(web):
    hub = web["hub"]
    _feed(hub, 0.0, 4000, 0, spike_at=1234)
    hub.ingest("sim-1", "samples", b"\x01\x01garbage")          # counted, not fatal
    web["client"].cookies.set(COOKIE, web["token"])
    with web["client"].websocket_connect("/ws/live/sim-1") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["type"] == "hello" and hello["bucket_s"] == BUCKET_S
        first = _frames(ws, 1)[0]
        s, e = first["s"], first["e"]
        assert len(s["theta"]) == 2 * len(s["t"])
        assert len(s["t"]) == 199                           # 2 s, the last bucket still open
        assert max(s["theta"]) == pytest.approx(0.9)
        assert e["tau"][:2] == [1.5, 1.5]
        # a kind-2 frame's band is the 95 % interval tau -+ 1.96 std, no held flag
        assert e["lo"][0] == pytest.approx(1.5 - 1.96 * 0.1, abs=1e-3)
        assert e["hi"][0] == pytest.approx(1.5 + 1.96 * 0.1, abs=1e-3)
        assert e["held"][0] is None
        assert first["st"]["rejected"] == 1 and first["st"]["gaps"] == 0
        # the therapist marks a phase: metrics follow from there on
        ws.send_text(json.dumps({"type": "phase", "name": "active-1"}))
        _frames(ws, 1)
        _feed(hub, 2.0, 2000, 4000)
        _feed(hub, 3.5, 1000, 7000)                         # 1000 samples missing: a gap
        later = _frames(ws, 3)
    st = later[-1]["st"]
    assert st["gaps"] == 1000
    (phase,) = st["phases"]
    assert phase["name"] == "active-1"
    assert phase["rmse_nm"] == pytest.approx(0.5)           # |1.5 - 1.0|
    assert phase["e_percent"] == pytest.approx(25.0)        # |1.5 - 2| / 2 (eq. 5.1)
    t_new = [t for f in later if "s" in f for t in f["s"]["t"]]
    assert t_new == sorted(t_new) and min(t_new) >= 1.99 - 1e-9


def _session(web) -> str:
    """A stored session (a review view needs one that exists)."""
    from tests.support.store import EXAMPLE_SUBJECT
    subject = web["store"].create_subject(EXAMPLE_SUBJECT)
    return str(web["store"].start_session(subject["id"], "sim-1", "kalman", {})["id"])


def test_alerts_are_pushed_at_once(web):
    hub = web["hub"]
    web["store"].ensure_robot("sim-1")   # a live feed only for a robot that exists
    web["client"].cookies.set(COOKIE, web["token"])
    with web["client"].websocket_connect("/ws/live/sim-1") as ws:
        json.loads(ws.receive_text())
        hub.ingest("sim-1", "alerts", wire.alert_message(
            "sim-1", "robot_torque", "raised", 10, 1.0, 24.0, 23.0, "N m"))
        while True:
            m = json.loads(ws.receive_text())
            if m["type"] == "alert":
                break
    assert m["kind"] == "robot_torque" and m["state"] == "raised" and m["value"] == 24.0


def test_viewer_reached_through_the_proxy(web):
    import websockets  # noqa: F401 - the proxy's client

    c = web["client"]
    c.cookies.set(COOKIE, web["token"])
    web["store"].ensure_robot("sim-1")   # a 3D view only for a robot that exists
    r = c.get("/viewer/live/sim-1/")
    assert r.status_code == 200 and "<html" in r.text[:200].lower()
    scene = web["app"].state.talus_viewer_hub.scene("live", "sim-1")
    assert scene.server.get_host() == "127.0.0.1"
    with c.websocket_connect("/viewer/live/sim-1", subprotocols=["viser-v1.1.1"]) as ws:
        assert ws.accepted_subprotocol == "viser-v1.1.1"
        assert len(ws.receive_bytes()) > 0               # viser's first scene messages


def test_review_pose_moves_the_scene(web):
    c = web["client"]
    c.cookies.set(COOKIE, web["token"])
    sid = _session(web)
    r = c.post(f"/viewer/review/{sid}/pose", json={"theta_rad": 0.2, "theta_ref_rad": 0.1,
                                                   "tau_passive_nm": -3.0,
                                                   "tau_active_nm": 4.0})
    assert r.status_code == 200
    scene = web["app"].state.talus_viewer_hub.scene("review", sid)
    assert scene.pose == (0.2, 0.1, -3.0, 4.0)
    w, x, y, z = scene.foot.wxyz
    assert (w, x, z) == pytest.approx((math.cos(0.1), 0.0, 0.0))
    assert y == pytest.approx(-math.sin(0.1))              # dorsiflexion lifts the toes


def test_idle_views_are_stopped(web, monkeypatch):
    import time

    from server.dashboard import viewer

    c = web["client"]
    c.cookies.set(COOKIE, web["token"])
    sid = _session(web)
    assert c.post(f"/viewer/review/{sid}/pose", json={"theta_rad": 0.1}).status_code == 200
    hub = web["app"].state.talus_viewer_hub
    port = hub.scene("review", sid).port
    monkeypatch.setattr(hub, "idle_stop_s", 0.0)
    monkeypatch.setattr(viewer, "SWEEP_S", 0.0)
    deadline = time.monotonic() + 10
    while f"review/{sid}" in hub._scenes and time.monotonic() < deadline:
        time.sleep(0.05)
    assert f"review/{sid}" not in hub._scenes
    import socket
    with socket.socket() as s, pytest.raises(OSError):
        s.settimeout(1)
        s.connect(("127.0.0.1", port))       # its viser server is gone


def test_robot_list_has_live_and_registered_robots(web):
    web["store"].ensure_robot("room2-bot")
    _feed(web["hub"], 0.0, 400, 0)
    web["client"].cookies.set(COOKIE, web["token"])
    robots = web["client"].get("/web/robots").json()["robots"]
    assert [r["robot_id"] for r in robots] == ["room2-bot", "sim-1"]
    assert robots[0]["alive"] is False
