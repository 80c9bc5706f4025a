"""Pages, the live WebSocket and the 3D-view proxy refuse requests without a valid
session cookie; the cookie is made only from a valid token."""

from __future__ import annotations

import time

import jwt
import pytest
from starlette.websockets import WebSocketDisconnect

from server.auth import security
from server.dashboard.cookie_auth import COOKIE

PAGES = ["/live", "/live/sim-1", "/sessions", "/sessions/1", "/subjects", "/subjects/1"]


@pytest.mark.parametrize("path", PAGES)
def test_pages_redirect_to_login_without_cookie(web, path):
    r = web["client"].get(path, follow_redirects=False)
    assert r.status_code == 303
    assert r.headers["location"].startswith("/login?next=")
    assert "Talus" not in r.text


def test_login_page_and_assets_are_public(web):
    c = web["client"]
    assert c.get("/login").status_code == 200
    assert "login-form" in c.get("/login").text
    assert c.get("/static/talus.css").status_code == 200


def _cookie(web, token: str) -> None:
    web["client"].cookies.set(COOKIE, token)


def _forged(web, **claims) -> str:
    base = {"sub": str(web["user"]["id"]), "role": "therapist", "iat": int(time.time()),
            "exp": int(time.time()) + 600, "iss": security.ISSUER}
    base.update(claims)
    key = claims.pop("_key", None) or web["settings"].secret_key.get_secret_value()
    return jwt.encode({k: v for k, v in base.items() if k != "_key"}, key, algorithm="HS256")


BAD_TOKENS = {
    "garbage": lambda web: "not-a-jwt",
    "wrong_key": lambda web: _forged(web, _key="x" * 48),
    "expired": lambda web: _forged(web, exp=int(time.time()) - 5),
    "unknown_user": lambda web: _forged(web, sub="999"),
    "wrong_issuer": lambda web: _forged(web, iss="someone-else"),
}


@pytest.mark.parametrize("bad", sorted(BAD_TOKENS))
def test_bad_cookies_are_refused_everywhere(web, bad):
    _cookie(web, BAD_TOKENS[bad](web))
    c = web["client"]
    assert c.get("/live/sim-1", follow_redirects=False).status_code == 303
    assert c.get("/viewer/live/sim-1/").status_code == 401
    assert c.post("/viewer/review/1/pose", json={}).status_code == 401
    assert c.get("/web/robots").status_code == 401
    assert c.get("/web/token").status_code == 401
    for path in ("/ws/live/sim-1", "/viewer/live/sim-1"):
        with pytest.raises(WebSocketDisconnect) as exc, c.websocket_connect(path):
            pass
        assert exc.value.code == 1008


def test_disabled_account_loses_its_cookie(web):
    _cookie(web, web["token"])
    c = web["client"]
    assert c.get("/live/sim-1", follow_redirects=False).status_code == 200
    web["store"].set_user_disabled(web["user"]["id"], True)
    assert c.get("/live/sim-1", follow_redirects=False).status_code == 303


def test_no_cookie_websockets_and_proxy_refused(web):
    c = web["client"]
    assert c.get("/viewer/live/sim-1/").status_code == 401
    assert c.get("/viewer/review/3/index.html").status_code == 401
    for path in ("/ws/live/sim-1", "/viewer/live/sim-1", "/viewer/review/2/"):
        with pytest.raises(WebSocketDisconnect) as exc, c.websocket_connect(path):
            pass
        assert exc.value.code == 1008


def test_cross_origin_websocket_refused_even_with_cookie(web):
    _cookie(web, web["token"])
    with pytest.raises(WebSocketDisconnect), web["client"].websocket_connect(
            "/ws/live/sim-1", headers={"origin": "http://evil.example"}):
        pass


def test_session_cookie_only_from_a_valid_token(web):
    c = web["client"]
    assert c.post("/web/session").status_code == 401
    assert c.post("/web/session", headers={"Authorization": "Bearer nope"}).status_code == 401
    r = c.post("/web/session", headers={"Authorization": f"Bearer {web['token']}"})
    assert r.status_code == 200
    assert r.json()["user"] == "thera"
    set_cookie = r.headers["set-cookie"]
    assert f"{COOKIE}=" in set_cookie
    assert "HttpOnly" in set_cookie and "SameSite=strict" in set_cookie
    assert c.get("/live/sim-1", follow_redirects=False).status_code == 200
    assert c.get("/web/token").json()["access_token"] == web["token"]
    c.post("/web/logout")
    assert c.get("/live/sim-1", follow_redirects=False).status_code == 303


def test_bad_robot_id_is_refused(web):
    _cookie(web, web["token"])
    with pytest.raises(WebSocketDisconnect), web["client"].websocket_connect("/ws/live/a.b"):
        pass
    assert web["client"].get("/viewer/live/a.b/").status_code == 404
    assert web["client"].get("/viewer/elsewhere/x/").status_code == 404
