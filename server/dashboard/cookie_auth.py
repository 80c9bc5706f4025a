"""Who is asking, for the dashboard: the session cookie of a page request or WebSocket.

``POST /web/session`` (:mod:`server.dashboard.pages`) turns an API bearer token into the
HttpOnly, SameSite=Strict cookie :data:`COOKIE`; every page, the live feed and the 3D
view check it here. The token itself is checked by :func:`server.auth.security.decode_token`,
the same code as the API's bearer dependency; WebSockets must also come from our own
origin.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from fastapi import Request, WebSocket

from server.auth.security import TokenError, decode_token, token_current

COOKIE = "talus_session"


def verify_token(token: str, settings: Any, store: Any = None) -> dict | None:
    """The claims of a valid access token (as :func:`server.deps.current_user`
    checks it: signature, issuer, expiry, and an enabled account when ``store`` is
    given), with ``username`` added; None otherwise."""
    if not token or settings is None or settings.secret_key is None:
        return None
    try:
        claims = decode_token(settings, token)
    except TokenError:
        return None
    if store is not None:
        try:
            user = store.get_user(int(claims["sub"]))
        except Exception:  # noqa: BLE001 - sessions.errors.NotFound or a closed store
            return None
        if user.get("disabled") or not token_current(claims, user):
            return None
        claims["username"] = user.get("username")
        claims["role"] = user.get("role", claims.get("role"))
    return claims


def cookie_user(conn: Request | WebSocket) -> dict | None:
    """The claims of the session cookie of an HTTP request or WebSocket handshake."""
    state = conn.app.state
    return verify_token(conn.cookies.get(COOKIE, ""), getattr(state, "talus_web_settings", None),
                        getattr(state, "store", None))


def same_origin(ws: WebSocket) -> bool:
    """A cookie-authenticated WebSocket must come from our own pages (no CSWSH)."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True  # not a browser: no ambient cookie to abuse
    return urlsplit(origin).netloc == ws.headers.get("host", "")


async def ws_guard(ws: WebSocket) -> dict | None:
    """Refuse the handshake (HTTP 403) unless the cookie is valid and same-origin."""
    user = cookie_user(ws) if same_origin(ws) else None
    if user is None:
        await ws.close(code=1008)
    return user
