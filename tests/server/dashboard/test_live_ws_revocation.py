"""An open live WebSocket closes at once when its user is disabled, logged out or given
another role, and its user is checked before each message is acted on (no phase marked
after that)."""

from __future__ import annotations

import json
import time

import pytest
from starlette.websockets import WebSocketDisconnect

from server.dashboard import live_feed
from tests.server.dashboard.test_live_ws import _feed, _hello

#: how soon after the change the socket must be closed (the recheck runs every 0.5 s;
#: the rest is a loaded test machine's slack)
CLOSE_WITHIN_S = 5.0


def _closed_within(ws, seconds: float) -> tuple[int, float]:
    """(close code, seconds it took) reading frames until the server closes."""
    t0 = time.monotonic()
    with pytest.raises(WebSocketDisconnect) as exc:
        while time.monotonic() - t0 < seconds:
            ws.receive_text()
    return exc.value.code, time.monotonic() - t0


@pytest.fixture()
def therapist_socket(client, app, as_cookie):
    _feed(app.state.talus_live_hub, "sim-1")
    t = as_cookie("therapist")

    def open_():
        return client.websocket_connect("/ws/live/sim-1")
    return t, open_


def test_disabling_the_user_closes_the_socket(client, auth, users, therapist_socket):
    _, open_ = therapist_socket
    with open_() as ws:
        _hello(ws)
        ws.receive_text()                                       # streaming
        uid = users["therapist"]["id"]
        assert client.post(f"/api/v1/users/{uid}/disable",
                           headers=auth["admin"]).status_code == 200
        code, took = _closed_within(ws, CLOSE_WITHIN_S)
    assert code == 1008 and took < CLOSE_WITHIN_S


def test_logging_out_closes_the_socket(client, therapist_socket):
    t, open_ = therapist_socket
    with open_() as ws:
        _hello(ws)
        r = client.post("/api/v1/auth/logout", json={"token": t},
                        headers={"Authorization": f"Bearer {t}"})
        assert r.status_code == 204
        code, _ = _closed_within(ws, CLOSE_WITHIN_S)
    assert code == 1008


def test_a_role_change_closes_the_socket(client, auth, users, therapist_socket):
    _, open_ = therapist_socket
    with open_() as ws:
        _hello(ws)
        uid = users["therapist"]["id"]
        assert client.patch(f"/api/v1/users/{uid}", json={"role": "clinician"},
                           headers=auth["admin"]).status_code == 200
        code, _ = _closed_within(ws, CLOSE_WITHIN_S)
    assert code == 1008


def test_each_message_is_checked_before_it_is_acted_on(client, app, auth, users,
                                                       therapist_socket, monkeypatch):
    # no periodic check in this test: only the message's own check can stop the mark
    monkeypatch.setattr(live_feed, "RECHECK_S", 3600.0, raising=False)
    hub = app.state.talus_live_hub
    _, open_ = therapist_socket
    with open_() as ws:
        _hello(ws)
        ws.send_text(json.dumps({"type": "phase", "name": "active-1"}))
        while not hub.feeds["sim-1"].phases:
            ws.receive_text()
        uid = users["therapist"]["id"]
        assert client.post(f"/api/v1/users/{uid}/disable",
                           headers=auth["admin"]).status_code == 200
        ws.send_text(json.dumps({"type": "phase", "name": "active-3"}))
        ws.send_text(json.dumps({"type": "recording", "state": "stop"}))
        code, _ = _closed_within(ws, CLOSE_WITHIN_S)
    assert code == 1008
    assert [p.name for p in hub.feeds["sim-1"].phases] == ["active-1"]
