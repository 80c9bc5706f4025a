"""The 3D view's viser servers answer only the authenticated proxy.

viser 1.1.1 serves HTTP and its WebSocket on a TCP port (``ViserServer(host, port)``):
it has no Unix-socket option and no authentication hook of its own. What it does have is
one call, ``websockets.asyncio.server.serve(..., process_request=...)`` in
``viser.infra._infra``, through which every request passes before viser sees it.
:func:`install` wraps that call (through a shim of the ``websockets`` name in that module
only, nothing global) so that every viser server of this process refuses, with 403, any
request that lacks the header :data:`HEADER` carrying :data:`SECRET`, a random value made
once per process and never printed or sent to a browser. :mod:`server.dashboard.viewer`
adds the header to what it forwards (HTTP through httpx, the WebSocket through
websockets), after it has checked the session cookie. So a local user who finds a viser
port (``ss -ltn``) gets 403 for the page, the scripts and the WebSocket (the torque
stream included).

``tests/server/dashboard/test_viewer.py`` checks it against a real ViserServer: if a viser
release changes this call, the test fails rather than the guard silently going away.
"""

from __future__ import annotations

import hmac
import http
import inspect
import secrets
import threading
from typing import Any

HEADER = "X-Talus-Viewer-Secret"
SECRET = secrets.token_urlsafe(32)
_lock = threading.Lock()
_installed = False


class _Shim:
    """An object that answers like ``real`` except for the names in ``overrides``."""

    def __init__(self, real: Any, overrides: dict[str, Any]):
        self._real = real
        self._overrides = overrides

    def __getattr__(self, name: str) -> Any:
        if name in self._overrides:
            return self._overrides[name]
        return getattr(self._real, name)


def _guarded_serve(real_serve):
    def serve(handler, *args, process_request=None, **kwargs):
        async def check(connection, request):
            given = request.headers.get(HEADER, "")
            if not hmac.compare_digest(given.encode(), SECRET.encode()):
                return connection.respond(http.HTTPStatus.FORBIDDEN,
                                          "forbidden: only through the dashboard\n")
            if process_request is None:
                return None
            out = process_request(connection, request)
            return await out if inspect.isawaitable(out) else out

        return real_serve(handler, *args, process_request=check, **kwargs)

    return serve


def install() -> None:
    """Make every viser server of this process require the secret header (idempotent)."""
    global _installed
    with _lock:
        if _installed:
            return
        from viser.infra import _infra
        real = _infra.websockets
        server_mod = real.asyncio.server
        _infra.websockets = _Shim(real, {"asyncio": _Shim(real.asyncio, {
            "server": _Shim(server_mod, {"serve": _guarded_serve(server_mod.serve)})})})
        _installed = True


def headers() -> dict[str, str]:
    """The header the proxy adds to what it forwards to a viser server."""
    return {HEADER: SECRET}
