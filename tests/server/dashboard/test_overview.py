"""The clinic overview: the page behind the login, its WebSocket, and the tile data (the
active torque's min/max per bucket with its +/-2 std band, open alerts, controller)."""

from __future__ import annotations

import json

import numpy as np
from starlette.websockets import WebSocketDisconnect

from estimation.sim.controller import ControllerState
from server.dashboard import overview
from server.dashboard.cookie_auth import COOKIE
from server.live import wire
from server.live.robot import controller as wc
from server.live.robot.command_client import ControllerClient

FS = 2000.0


def _estimates(hub, rid: str, n: int, std: float = 0.5) -> np.ndarray:
    t = np.arange(n) / FS
    act = 3.0 * np.sin(2 * np.pi * t)
    act[1234] = 9.0                                   # a one-sample spike
    for i in range(0, n, 20):
        s = slice(i, i + 20)
        hub.ingest(rid, "estimates", wire.encode_estimates(i, t[s], act[s] + 1.0, 1.0, act[s],
                                                           std))
    return act


def test_the_overview_page_needs_the_login_and_is_where_root_sends(web):
    c = web["client"]
    r = c.get("/robots", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith("/login?next=")
    c.cookies.set(COOKIE, web["token"])
    assert c.get("/robots").status_code == 200
    assert c.get("/", follow_redirects=False).headers["location"] == "/robots"
    c.cookies.clear()
    try:
        with c.websocket_connect("/ws/overview") as ws:
            ws.receive_text()
        raise AssertionError("the overview socket opened without a cookie")
    except WebSocketDisconnect:
        pass


def test_spark_keeps_each_buckets_extremes_and_the_band():
    from server.dashboard.live_feed import LiveHub
    hub = LiveHub(None)
    act = _estimates(hub, "r1", 4000)
    cur = overview._SparkCursor()
    s = overview.spark(hub.feeds["r1"], cur, first=True)
    # reference: bucket k holds the samples with floor(t / w) == k (as the live plots)
    t = np.arange(4000) / FS
    bucket = np.floor(t / overview.SPARK_BUCKET_S).astype(int)
    n_buckets = int(bucket[-1])                        # the last one is still open
    assert len(s["t"]) == n_buckets
    assert s["t"][1] == overview.SPARK_BUCKET_S
    pairs = np.array(s["a"]).reshape(-1, 2)
    lo = np.array([act[bucket == k].min() for k in range(n_buckets)])
    hi = np.array([act[bucket == k].max() for k in range(n_buckets)])
    np.testing.assert_allclose(pairs.min(axis=1), lo, atol=1e-5)
    np.testing.assert_allclose(pairs.max(axis=1), hi, atol=1e-5)
    assert 9.0 in pairs[bucket[1234]]                  # the spike survives
    np.testing.assert_allclose(s["lo"], lo - 1.0, atol=1e-3)   # tau_active - 2 std
    np.testing.assert_allclose(s["hi"], hi + 1.0, atol=1e-3)
    assert overview.spark(hub.feeds["r1"], cur, first=False) is None   # nothing new yet


def test_open_alerts_are_the_kinds_last_raised():
    alerts = [{"kind": "robot_torque", "state": "raised", "serial": 1},
              {"kind": "kv_limit", "state": "raised", "serial": 2, "message": "K_v 60"},
              {"kind": "robot_torque", "state": "cleared", "serial": 3}]
    assert [a["kind"] for a in overview.open_alerts(alerts)] == ["kv_limit"]


def test_the_overview_socket_sends_a_tile_per_robot(web):
    hub, store = web["hub"], web["store"]
    _estimates(hub, "r1", 3000)
    hub.ingest("r2", "alerts", wire.alert_message("r2", "robot_torque", "raised", 5, 0.1, 24.0,
                                                  23.0, "N m"))
    client = ControllerClient(None)
    client.ingest("r1", wc.parse_controller(wc.controller_message(
        "r1", ControllerState(100, 0.05, "active-2", 60.0, 5.0, None, "active-2"), True)))
    web["app"].state.talus_controller_client = client
    subject = store.create_subject({"code": "OV-1", "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    store.start_session(subject["id"], "r1", "kalman", {})
    c = web["client"]
    c.cookies.set(COOKIE, web["token"])
    with c.websocket_connect("/ws/overview") as ws:
        frame = json.loads(ws.receive_text())
    assert frame["type"] == "o"
    tiles = {t["id"]: t for t in frame["robots"]}
    assert set(tiles) >= {"r1", "r2"}
    r1 = tiles["r1"]
    assert r1["subject"] == "OV-1" and r1["controller"]["mode"] == "active-2"
    assert r1["controller"]["k_v_nm_per_rad"] == 60.0 and len(r1["s"]["t"]) > 10
    assert [a["kind"] for a in tiles["r2"]["alerts"]] == ["robot_torque"]
    assert tiles["r2"]["controller"] is None
