"""Credentials and size limits before a request body is read (issue 15, finding 7).

:class:`BodyGate` is a pure ASGI middleware in front of the app. For a request that
carries a body (any method but GET/HEAD/OPTIONS, or a declared ``Content-Length``):

1. **Credentials first.** Unless the path is one of :data:`PUBLIC_BODY_PATHS` (the
   login form), the request must carry a token that :func:`server.security.decode_token`
   accepts (signature, issuer, expiry), as ``Authorization: Bearer`` or as the dashboard's
   session cookie. Otherwise it is answered ``401`` at once, without reading a byte of
   the body (an unknown path too: nobody learns which paths exist, and nobody makes the
   server read 60 MB to say 404). The route checks the token fully afterwards (account
   enabled, token version).
2. **Declared size.** A ``Content-Length`` over the limit (the upload limit for paths
   ending in ``/identify``, else the JSON limit) is answered ``422`` (``loc: ["body"]``)
   without reading.
3. **Streamed size.** The body is passed through as it arrives, counted, never buffered
   here; the message that goes over the limit raises :class:`BodyTooLarge` (a 422 of the
   same shape) inside the route's body parsing.
"""

from __future__ import annotations

from typing import Any

from starlette.exceptions import HTTPException

from server.security import TokenError, decode_token

#: Paths that take a body without a token: the login form and the cookie exchange
#: (whose token is in its Authorization header, checked by the route itself).
PUBLIC_BODY_PATHS = frozenset({"/api/v1/auth/token"})
#: Routes whose body is a recording upload (the larger limit applies).
UPLOAD_SUFFIXES = ("/identify",)
COOKIE = "talus_session"
_NO_BODY = ("GET", "HEAD", "OPTIONS")


def too_large_detail(limit: int) -> list[dict[str, Any]]:
    return [{"loc": ["body"], "type": "too_large",
             "msg": f"request body is larger than the limit of {limit} bytes"}]


class BodyTooLarge(HTTPException):
    """A streamed body went over the limit (answered 422, ``loc: ["body"]``)."""

    def __init__(self, limit: int):
        super().__init__(422, detail=too_large_detail(limit))


def _bearer(headers: dict[bytes, bytes]) -> str:
    auth = headers.get(b"authorization", b"").decode("latin-1")
    if auth[:7].lower() == "bearer ":
        return auth[7:].strip()
    for part in headers.get(b"cookie", b"").decode("latin-1").split(";"):
        name, _, value = part.strip().partition("=")
        if name == COOKIE:
            return value.strip().strip('"')
    return ""


async def _send_json(send, status: int, body: bytes, extra: list | None = None) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(extra or [])]})
    await send({"type": "http.response.body", "body": body})


class BodyGate:
    """ASGI middleware: credentials, then the declared size, then the streamed size."""

    def __init__(self, app, settings, max_body_bytes: int, max_upload_bytes: int):
        self.app = app
        self.settings = settings
        self.max_body = max_body_bytes
        self.max_upload = max_upload_bytes

    def _authenticated(self, headers: dict[bytes, bytes]) -> bool:
        token = _bearer(headers)
        if not token:
            return False
        try:
            decode_token(self.settings, token)
        except TokenError:
            return False
        return True

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        has_body = scope["method"] not in _NO_BODY or (declared not in (None, b"0")) \
            or b"transfer-encoding" in headers
        if not has_body:
            return await self.app(scope, receive, send)
        path = scope["path"]
        if path not in PUBLIC_BODY_PATHS and not self._authenticated(headers):
            return await _send_json(
                send, 401, b'{"detail":"not authenticated: send Authorization: Bearer '
                           b'<token> (nothing was read)"}',
                [(b"www-authenticate", b"Bearer")])
        limit = self.max_upload if path.endswith(UPLOAD_SUFFIXES) else self.max_body
        if declared is not None:
            try:
                size = int(declared)
            except ValueError:
                size = limit + 1
            if size > limit:
                import json
                return await _send_json(send, 422, json.dumps(
                    {"detail": too_large_detail(limit)}).encode())
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        return await self.app(scope, counted, send)
