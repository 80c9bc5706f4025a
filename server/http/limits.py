"""Credentials and size limits before a request body is read.

:class:`BodyGate` is a pure ASGI middleware in front of the app. For a request that
carries a body (any method but GET/HEAD/OPTIONS, or a declared ``Content-Length``):

1. **Credentials first, all of them.** Unless the path is one of
   :data:`PUBLIC_BODY_PATHS` (the login form), the request must carry a token, as
   ``Authorization: Bearer`` or as the dashboard's session cookie, that passes every
   check a route makes (:func:`server.auth.security.decode_token`: signature, issuer, expiry;
   then the store: the account exists, is enabled, and the token's version is current, so
   a logged-out or revoked token is refused here too). Otherwise it is answered ``401`` at
   once, without reading a byte of the body (an unknown path too: nobody learns which
   paths exist, and nobody makes the server read 60 MB to say 404). A recording upload
   (the larger limit) also needs a role that may upload (:data:`UPLOAD_PERMISSION`),
   else ``403``, unread: FastAPI reads a body before it runs the route's dependencies, so
   the route's own 401/403 would come after the whole upload.
2. **Declared size.** A ``Content-Length`` over the limit (the upload limit for paths
   ending in ``/identify``, else the JSON limit) is answered ``422`` (``loc: ["body"]``)
   without reading.
3. **Streamed size.** The body is passed through as it arrives, counted, never buffered
   here; the message that goes over the limit raises :class:`BodyTooLarge` (a 422 of the
   same shape) inside the route's body parsing.
4. **Time.** Each part of the body must come in time (:class:`server.http.timeouts.BodyDeadline`:
   ``body_idle_timeout_s`` after the previous part, ``body_timeout_s`` in all), else a
   408: a client that trickles a body does not hold a worker thread for ever.
"""

from __future__ import annotations

from typing import Any

from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from server.auth.security import POLICY, TokenError, decode_token, token_current
from server.http.timeouts import BodyDeadline

#: Paths that take a body without a token: the login form and the cookie exchange
#: (whose token is in its Authorization header, checked by the route itself).
PUBLIC_BODY_PATHS = frozenset({"/api/v1/auth/token"})
#: Routes whose body is a recording upload (the larger limit applies).
UPLOAD_SUFFIXES = ("/identify",)
#: the permission the upload routes need (their route checks it again)
UPLOAD_PERMISSION = "patient:write"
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

    def _refusal(self, store, headers: dict[bytes, bytes], upload: bool) -> int | None:
        """None when the token passes every check (and may upload, for an upload), else
        the status to answer (401, or 403 for a role that may not upload)."""
        token = _bearer(headers)
        if not token:
            return 401
        try:
            claims = decode_token(self.settings, token)
        except TokenError:
            return 401
        if store is None:
            role = claims.get("role")
        else:
            try:
                user = store.get_user(int(claims["sub"]))
            except Exception:  # noqa: BLE001 - sessions.errors.NotFound or a closed store
                return 401
            if user.get("disabled") or not token_current(claims, user):
                return 401
            role = user.get("role")
        if upload and role not in POLICY[UPLOAD_PERMISSION]:
            return 403
        return None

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
        upload = path.endswith(UPLOAD_SUFFIXES)
        if path not in PUBLIC_BODY_PATHS:
            app = scope.get("app")
            store = getattr(getattr(app, "state", None), "store", None)
            refusal = await run_in_threadpool(self._refusal, store, headers, upload)
            if refusal == 401:
                return await _send_json(
                    send, 401, b'{"detail":"not authenticated, or the token was revoked or '
                               b'its account disabled: send Authorization: Bearer <token> '
                               b'(nothing was read)"}',
                    [(b"www-authenticate", b"Bearer")])
            if refusal == 403:
                return await _send_json(
                    send, 403, b'{"detail":"this role may not upload recordings '
                               b'(patient:write; nothing was read)"}')
        limit = self.max_upload if upload else self.max_body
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
        timed = BodyDeadline(receive, self.settings.body_idle_timeout_s,
                             self.settings.body_timeout_s)

        async def counted():
            nonlocal seen
            message = await timed()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        return await self.app(scope, counted, send)
