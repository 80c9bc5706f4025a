"""Security headers on every answer, as a pure ASGI middleware.

Every response gets::

    X-Content-Type-Options: nosniff
    Referrer-Policy: same-origin
    X-Frame-Options: SAMEORIGIN
    Content-Security-Policy: <see below>
    Cross-Origin-Opener-Policy: same-origin

The dashboard's pages load only their own bundles and stylesheets from ``/static`` (no
inline script or style: the pages' markup has none), so their policy is
:data:`PAGE_CSP`: ``'self'`` only, ``data:`` for images (the empty favicon), the 3D
view's iframe from ``'self'``, frames only inside our own pages (``frame-ancestors
'self'``). The one exception is the 3D view under ``/viewer/``: viser's client is a
page whose inline bootstrap script decompresses its bundle (WebAssembly zstd) and adds it
as an inline ``<script>``/``<style>``, and once a recorded session plays back in it, the
client evaluates a string as script (without ``'unsafe-eval'`` that is an uncaught
EvalError in the frame). That page gets :data:`VIEWER_CSP`, which allows exactly that
(``'unsafe-inline'``, ``'unsafe-eval'``, ``'wasm-unsafe-eval'``, ``blob:``) and still
nothing from another host, and may only be framed by our pages. Eval adds little to what
inline script already allows there; the pages themselves keep ``'self'`` only.
"""

from __future__ import annotations

PAGE_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
            "connect-src 'self'; font-src 'self'; frame-src 'self'; worker-src 'self'; "
            "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'self'")
VIEWER_CSP = ("default-src 'self'; "
              "script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
              "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
              "connect-src 'self' data: blob:; font-src 'self' data:; worker-src 'self' blob:; "
              "object-src 'none'; base-uri 'none'; frame-ancestors 'self'")
_COMMON = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"same-origin"),
           (b"x-frame-options", b"SAMEORIGIN"), (b"cross-origin-opener-policy", b"same-origin")]


def csp_for(path: str) -> str:
    return VIEWER_CSP if path.startswith("/viewer/") else PAGE_CSP


class SecurityHeaders:
    """ASGI middleware adding the headers above to every HTTP response."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        extra = [*_COMMON, (b"content-security-policy", csp_for(scope["path"]).encode())]

        async def add_headers(message):
            if message["type"] == "http.response.start":
                names = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = [*message.get("headers", []),
                                      *[(k, v) for k, v in extra if k not in names]]
            await send(message)

        return await self.app(scope, receive, add_headers)


def install(app, settings) -> None:
    """Add the headers middleware and the API docs (:mod:`server.http.api_docs`) to ``app``."""
    from server.http import api_docs
    api_docs.install(app, settings)
    app.add_middleware(SecurityHeaders)
