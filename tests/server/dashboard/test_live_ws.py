"""Roles hold on every WebSocket message, and live feeds / 3D views
exist only for robots and sessions that exist, within caps, freed when unused."""

from __future__ import annotations

import json

import pytest
from starlette.websockets import WebSocketDisconnect

from server.live import wire
from tests.support.secure_app import actions


def _feed(hub, robot: str, n: int = 200) -> None:
    import numpy as np
    t = np.arange(n) * 0.0005
    hub.ingest(robot, "samples", wire.encode_samples(0, t, t * 0, 0.0, t * 0, t * 0, t * 0))


def _hello(ws) -> dict:
    m = json.loads(ws.receive_text())
    assert m["type"] == "hello"
    return m


def test_a_clinician_cannot_mark_phases(client, app, as_cookie, store):
    hub = app.state.talus_live_hub
    _feed(hub, "sim-1")
    as_cookie("clinician")
    with client.websocket_connect("/ws/live/sim-1") as ws:
        _hello(ws)
        ws.send_text(json.dumps({"type": "phase", "name": "active-3"}))
        while (m := json.loads(ws.receive_text()))["type"] != "error":
            pass
        assert "may not" in m["detail"]
    assert hub.feeds["sim-1"].phases == []            # nothing reached the stream
    refused = actions(store, "refused")
    assert refused and refused[0]["username"] == "clinician-1"
    as_cookie("therapist")
    with client.websocket_connect("/ws/live/sim-1") as ws:
        _hello(ws)
        ws.send_text(json.dumps({"type": "phase", "name": "active-1"}))
        while not hub.feeds["sim-1"].phases:
            json.loads(ws.receive_text())
    assert [p.name for p in hub.feeds["sim-1"].phases] == ["active-1"]
    streams = actions(store, "stream")
    assert {e["username"] for e in streams} == {"clinician-1", "therapist-1"}


def test_no_feed_for_a_robot_that_does_not_exist(client, app, as_cookie):
    hub = app.state.talus_live_hub
    as_cookie("therapist")
    for i in range(30):
        with pytest.raises(WebSocketDisconnect) as exc, \
                client.websocket_connect(f"/ws/live/made-up-{i}") as ws:
            ws.receive_text()
        assert exc.value.code == 1008
    assert hub.feeds == {}                            # no 5 MB ring per made-up id


def test_a_registered_robot_feed_is_freed_when_unused(client, app, as_cookie, store):
    store.ensure_robot("offline-bot")
    hub = app.state.talus_live_hub
    as_cookie("therapist")
    with client.websocket_connect("/ws/live/offline-bot") as ws:
        _hello(ws)
        assert "offline-bot" in hub.feeds
    ws_done = hub.feeds.get("offline-bot")
    assert ws_done is None                           # it never sent anything: freed


def test_live_streams_are_capped_per_user_and_in_total(client, app, as_cookie, settings):
    hub = app.state.talus_live_hub
    _feed(hub, "sim-1")
    as_cookie("therapist")
    assert settings.live_streams_per_user == 2 and settings.live_streams_total == 3
    with client.websocket_connect("/ws/live/sim-1") as a, \
            client.websocket_connect("/ws/live/sim-1") as b:
        _hello(a), _hello(b)
        with pytest.raises(WebSocketDisconnect) as exc, \
                client.websocket_connect("/ws/live/sim-1") as c:
            c.receive_text()
        assert exc.value.code == 1013                # the third of one user: try later
        as_cookie("admin")
        with client.websocket_connect("/ws/live/sim-1") as d:
            _hello(d)                                # another user: the third in total
            with pytest.raises(WebSocketDisconnect) as exc, \
                    client.websocket_connect("/ws/live/sim-1") as e:
                e.receive_text()
            assert exc.value.code == 1013            # the fourth in total
    as_cookie("therapist")
    with client.websocket_connect("/ws/live/sim-1") as again:   # leases were released
        _hello(again)


def test_viewers_only_for_sessions_that_exist_and_capped(client, app, as_cookie, session,
                                                          store):
    as_cookie("clinician")
    r = client.get("/viewer/review/987654/")
    assert r.status_code == 404
    assert client.post("/viewer/review/987654/pose", json={}).status_code == 404
    assert client.get("/viewer/live/made-up/").status_code == 404
    assert getattr(app.state, "talus_viewer_hub", None) is None or \
        app.state.talus_viewer_hub.count() == 0       # no viser server was started
    sessions = [session] + [store.start_session(session["subject_id"], f"robot-v{i}",
                                                "kalman", {}) for i in range(3)]
    ids = [str(s["id"]) for s in sessions]
    assert client.get(f"/viewer/review/{ids[0]}/").status_code == 200
    assert client.get(f"/viewer/review/{ids[1]}/").status_code == 200
    r = client.get(f"/viewer/review/{ids[2]}/")       # a third view of one user
    assert r.status_code == 429 and "3D views" in r.json()["detail"]
    as_cookie("therapist")
    assert client.get(f"/viewer/review/{ids[2]}/").status_code == 200   # 3 in total
    assert client.get(f"/viewer/review/{ids[3]}/").status_code == 429   # a fourth
    assert client.get(f"/viewer/review/{ids[0]}/").status_code == 200   # shared scene
    assert app.state.talus_viewer_hub.count() == 3
    views = actions(store, "view")
    assert {e["target"] for e in views} == {f"session:{i}" for i in ids[:3]}
