"""The FastAPI application: ``create_app(settings) -> FastAPI`` (OpenAPI at /docs).

Errors answer JSON with a readable ``detail``: 401 (no, bad or expired token), 403
(the role may not), 404 (no such record), 409 (conflict: a second live session on a
robot, a duplicate code), 422 (bad input: ``detail`` lists each problem with ``loc``
naming the field, including ``body`` for a body over the size limit), 429 (login
backoff; identification jobs over their limits, :mod:`server.jobs.identify_jobs`). Nothing is
stored when a request is refused.
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.api import router
from server.http import contract, headers
from server.http.limits import BodyGate
from server.jobs.identify_jobs import IdentifyJobs
from server.settings import Settings
from sessions.errors import Conflict, NotFound, StoreError, StoreInputError
from sessions.store import Store, open_store


def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = []
    for e in exc.errors():
        item = {"loc": list(e.get("loc", ())), "msg": e.get("msg", "invalid"),
                "type": e.get("type", "value_error")}
        # the bound a number broke (never the input itself), so that a page can say it in
        # its own unit: "Foot length must be less than 40 cm"
        bounds = {k: v for k, v in (e.get("ctx") or {}).items()
                  if k in ("gt", "ge", "lt", "le") and isinstance(v, int | float)
                  and not isinstance(v, bool)}
        if bounds:
            item["ctx"] = bounds
        errors.append(item)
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

    With ``web`` (default) the dashboard (:func:`server.dashboard.include_web`) is added when
    it is installed; the API tests leave it out."""
    own_store = store is None

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if app.state.identify_jobs.closed:   # started again after a shutdown
            app.state.identify_jobs = IdentifyJobs(app.state.store, settings)
        yield
        app.state.identify_jobs.close()
        if own_store:
            app.state.store.close()

    app = FastAPI(title="Talus", version="0.1.0", lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url="/openapi.json" if settings.api_docs else None,
                  description="Ankle torque estimation for the Anklebot: subjects, parameter "
                              "profiles, sessions, exports. Every route but /api/v1/health "
                              "needs a bearer token from /api/v1/auth/token.")
    app.state.settings = settings
    app.state.store = store if store is not None else open_store(
        data_dir=settings.data_dir, database_url=settings.database_url)
    app.state.identify_jobs = IdentifyJobs(app.state.store, settings)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StoreError, _store_error)
    app.include_router(router)
    if web:
        try:
            from server.dashboard import include_web
        except ModuleNotFoundError as exc:  # the dashboard is not part of this install
            if exc.name != "server.dashboard":
                raise
        else:
            include_web(app, settings)
    contract.install(app)
    app.add_middleware(BodyGate, settings=settings, max_body_bytes=settings.max_body_bytes,
                       max_upload_bytes=settings.max_upload_bytes)
    headers.install(app, settings)
    if settings.forwarded_allow_ips:
        from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware
        app.add_middleware(ProxyHeadersMiddleware,
                           trusted_hosts=settings.forwarded_allow_ips)
    return app
