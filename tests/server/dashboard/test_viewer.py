"""The viser servers answer only the authenticated proxy; the pose route checks
Origin, content type and its JSON."""

from __future__ import annotations

import asyncio

import httpx
import pytest


def test_a_viser_port_refuses_requests_without_the_proxy_secret(client, as_cookie, session,
                                                                  app):
    import websockets

    as_cookie("therapist")
    sid = str(session["id"])
    assert client.get(f"/viewer/review/{sid}/").status_code == 200   # through the proxy
    port = app.state.talus_viewer_hub.scene("review", sid).port
    direct = httpx.get(f"http://127.0.0.1:{port}/", timeout=10)
    assert direct.status_code == 403 and "<html" not in direct.text.lower()

    async def ws_direct():
        async with websockets.connect(f"ws://127.0.0.1:{port}",
                                      subprotocols=["viser-v1.1.1"], open_timeout=10):
            pass

    with pytest.raises(websockets.InvalidStatus) as exc:
        asyncio.run(ws_direct())
    assert exc.value.response.status_code == 403
    from server.dashboard.viser_guard import headers
    assert httpx.get(f"http://127.0.0.1:{port}/", headers=headers(),
                     timeout=10).status_code == 200


def test_the_pose_route_checks_origin_type_and_json(client, as_cookie, session):
    as_cookie("therapist")
    url = f"/viewer/review/{session['id']}/pose"
    foreign = client.post(url, content=b'{"theta_rad": 1}',
                          headers={"origin": "http://evil.example", "content-type": "text/plain"})
    assert foreign.status_code == 403
    plain = client.post(url, content=b'{"theta_rad": 1}', headers={"content-type": "text/plain"})
    assert plain.status_code == 415
    listed = client.post(url, json=[1, 2, 3])
    assert listed.status_code == 422 and listed.json()["detail"][0]["loc"] == ["body"]
    bad = client.post(url, json={"theta_rad": "x", "tau_active_nm": 1e300})
    assert bad.status_code == 422
    assert {tuple(d["loc"]) for d in bad.json()["detail"]} == {("body", "theta_rad"),
                                                               ("body", "tau_active_nm")}
    ok = client.post(url, json={"theta_rad": 0.1}, headers={"origin": "http://testserver"})
    assert ok.status_code == 200
