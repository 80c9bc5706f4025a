"""The FastAPI application: ``create_app(settings) -> FastAPI`` (OpenAPI at /docs).

Errors answer JSON with a readable ``detail``: 401 (no, bad or expired token), 403
(the role may not), 404 (no such record), 409 (conflict: a second live session on a
robot, a duplicate code), 422 (bad input: ``detail`` lists each problem with ``loc``
naming the field, including ``body`` for a body over the size limit), 429 (login
backoff). Nothing is stored when a request is refused.
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.api import router
from server.settings import Settings
from sessions.errors import Conflict, NotFound, StoreError, StoreInputError
from sessions.store import Store, open_store

#: Routes whose body is a recording upload (the larger limit applies).
UPLOAD_SUFFIXES = ("/identify",)


def _too_large(limit: int) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": [{
        "loc": ["body"], "type": "too_large",
        "msg": f"request body is larger than the limit of {limit} bytes"}]})


class BodyLimit:
    """ASGI middleware: refuse a request body over the limit with 422 (``loc: body``)."""

    def __init__(self, app, max_body_bytes: int, max_upload_bytes: int):
        self.app = app
        self.max_body = max_body_bytes
        self.max_upload = max_upload_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            return await self.app(scope, receive, send)
        limit = self.max_upload if scope["path"].endswith(UPLOAD_SUFFIXES) else self.max_body
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None:
            try:
                if int(declared) > limit:
                    return await _too_large(limit)(scope, receive, send)
            except ValueError:
                return await _too_large(limit)(scope, receive, send)
        body = bytearray()
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > limit:
                return await _too_large(limit)(scope, receive, send)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)


def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = []
    for e in exc.errors():
        errors.append({"loc": list(e.get("loc", ())), "msg": e.get("msg", "invalid"),
                       "type": e.get("type", "value_error")})
    return JSONResponse(status_code=422, content=jsonable_encoder({"detail": errors}))


def _store_error(_request: Request, exc: StoreError) -> JSONResponse:
    if isinstance(exc, StoreInputError):
        loc = [exc.field] if exc.field else []
        return JSONResponse(status_code=422, content={"detail": [
            {"loc": loc, "msg": str(exc), "type": "value_error"}]})
    code = 404 if isinstance(exc, NotFound) else 409 if isinstance(exc, Conflict) else 400
    return JSONResponse(status_code=code, content={"detail": str(exc)})


def create_app(settings: Settings, store: Store | None = None, *, web: bool = True) -> FastAPI:
    """The API app over ``store`` (default: the store the settings name, migrated).

    With ``web`` (default) the dashboard (:func:`server.web.include_web`) is added when
    it is installed; the API tests leave it out."""
    own_store = store is None

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        if own_store:
            app.state.store.close()

    app = FastAPI(title="Talus", version="0.1.0", lifespan=lifespan,
                  description="Ankle torque estimation for the Anklebot: subjects, parameter "
                              "profiles, sessions, exports. Every route but /api/v1/health "
                              "needs a bearer token from /api/v1/auth/token.")
    app.state.settings = settings
    app.state.store = store if store is not None else open_store(
        data_dir=settings.data_dir, database_url=settings.database_url)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StoreError, _store_error)
    app.include_router(router)
    if web:
        try:
            from server.web import include_web
        except ModuleNotFoundError as exc:  # the dashboard is not part of this install
            if exc.name != "server.web":
                raise
        else:
            include_web(app, settings)
    app.add_middleware(BodyLimit, max_body_bytes=settings.max_body_bytes,
                       max_upload_bytes=settings.max_upload_bytes)
    return app
