"""The OpenAPI document is the API: the answers FastAPI gives outside the routes, made to
match what the document says.

- **405 with the full ``Allow``**: FastAPI registers one route per method, so Starlette's
  405 names only the first route's method. :func:`method_not_allowed` answers 405 with
  every method the path has (``OPTIONS`` included in what is refused, never advertised).
- **Invalid JSON is a 422**, not an undocumented 400: a body that is not UTF-8 or not
  JSON answers ``{"detail": [{"loc": ["body"], "type": "json_invalid", "msg": ...}]}``,
  the shape of every other 422; so does a form body (multipart or urlencoded) that
  Starlette's parser refuses (``"type": "form_invalid"``).
- **One 422 shape, documented**: :func:`openapi` rewrites every operation's 422 to the
  ``ValidationErrors`` schema (a list of ``{loc, msg, type}``), which is what
  :func:`server.app._validation_error` and the store's input errors answer.
- **Every status a route can return is documented**: 401 and 403 on every route behind
  the login, 422 where there is input, 408 where there is a body (one that comes too
  slowly, :mod:`server.http.timeouts`), 429 on the login.
"""

from __future__ import annotations

import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

#: FastAPI's message for a body it could not decode (``fastapi.routing``).
_PARSE_ERROR = "There was an error parsing the body"

VALIDATION_ERRORS = {
    "title": "ValidationErrors",
    "type": "object",
    "required": ["detail"],
    "properties": {"detail": {"type": "array", "minItems": 1, "items": {
        "type": "object", "required": ["loc", "msg", "type"],
        "properties": {"loc": {"type": "array", "items": {"anyOf": [{"type": "string"},
                                                                      {"type": "integer"}]}},
                       "msg": {"type": "string"}, "type": {"type": "string"}}}}},
}
MESSAGE = {"title": "Message", "type": "object", "required": ["detail"],
           "properties": {"detail": {"type": "string"}}}


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method the OpenAPI document gives the path ``path`` (empty if none); of the
    templates that match, the most literal ones (``/profiles/identify`` rather than
    ``/profiles/{robot_id}``), as a reader of the document resolves it."""
    found: dict[int, set[str]] = {}
    for template, ops in (app.openapi().get("paths") or {}).items():
        pattern = re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template))
        if re.fullmatch(pattern, path):
            found.setdefault(template.count("{"), set()).update(m.upper() for m in ops)
    return sorted(found[min(found)]) if found else []


async def http_error(request: Request, exc: StarletteHTTPException):
    """405 with the full ``Allow``; a body FastAPI could not parse as a 422; else as usual."""
    if exc.status_code == 405:
        allow = allowed_methods(request.app, request.url.path) if request.app.openapi_url \
            else []
        headers = {"Allow": ", ".join(allow)} if allow else dict(exc.headers or {})
        return JSONResponse({"detail": "Method Not Allowed"}, status_code=405, headers=headers)
    if exc.status_code == 400 and exc.detail == _PARSE_ERROR:
        return JSONResponse(status_code=422, content={"detail": [
            {"loc": ["body"], "type": "json_invalid",
             "msg": "the body is not valid JSON (UTF-8)"}]})
    if exc.status_code == 400 and _is_form(request):
        # Starlette's form parser refuses a broken multipart or urlencoded body with a
        # bare 400; it is bad input like any other, in the one documented 422 shape
        return JSONResponse(status_code=422, content={"detail": [
            {"loc": ["body"], "type": "form_invalid",
             "msg": f"the form body cannot be read: {exc.detail}"}]})
    return await http_exception_handler(request, exc)


def _is_form(request: Request) -> bool:
    kind = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    return kind in ("multipart/form-data", "application/x-www-form-urlencoded")


def install(app: FastAPI) -> None:
    """Add the handlers and the OpenAPI rewrite to ``app``."""
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.openapi = lambda: openapi(app)  # type: ignore[method-assign]


_PUBLIC = {"/api/v1/health", "/api/v1/auth/token"}


def openapi(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document, with the error answers as they are (see module doc)."""
    if app.openapi_schema:
        return app.openapi_schema
    doc = get_openapi(title=app.title, version=app.version, description=app.description,
                      routes=app.routes)
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    schemas["ValidationErrors"] = VALIDATION_ERRORS
    schemas.setdefault("Message", MESSAGE)
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    ref = {"$ref": "#/components/schemas/ValidationErrors"}
    msg = {"$ref": "#/components/schemas/Message"}
    for path, item in doc.get("paths", {}).items():
        for op in item.values():
            if not isinstance(op, dict):
                continue
            responses = op.setdefault("responses", {})
            if path not in _PUBLIC:
                for code, text in (("401", "not authenticated, or the token is invalid"),
                                   ("403", "the role may not do this")):
                    responses.setdefault(code, {"description": text,
                                                "content": {"application/json": {"schema": msg}}})
            if "requestBody" in op:             # server.http.timeouts: a trickled body
                responses.setdefault("408", {
                    "description": "the request body came too slowly (nothing was done)",
                    "content": {"application/json": {"schema": msg}}})
            responses["422"] = {"description": "invalid input: each problem with `loc` "
                                               "naming the field",
                                "content": {"application/json": {"schema": ref}}}
    app.openapi_schema = doc
    return doc


_RFC3339 = re.compile(r"\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d+)?([Zz]|[+-]\d{2}:\d{2})")


def rfc3339(value: Any) -> Any:
    """A query date-time must be RFC 3339 (``format: date-time``), not a bare number."""
    if isinstance(value, str) and not _RFC3339.fullmatch(value):
        raise ValueError("must be an RFC 3339 date-time such as 2026-01-31T12:00:00Z")
    return value
