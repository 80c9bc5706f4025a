"""The therapist's dashboard: pages, their assets, the live WebSocket and the 3D view.

``include_web(app, settings)`` is the one entry point (called by
:func:`server.app.create_app`). It adds:

- ``/login`` (public) and the pages ``/live/{robot_id}``, ``/sessions``,
  ``/sessions/{id}``, ``/subjects``, ``/subjects/{id}`` (behind the login: without a
  valid session cookie a page answers ``303`` to ``/login?next=...``);
- ``/static/...``: the pages' own scripts and styles and the npm-built bundle
  (``web/static/vendor``, made by ``npm run build``); no page loads anything from
  another host;
- ``POST /web/session``: turns the bearer token that ``/api/v1/auth/token`` issued into
  an HttpOnly, SameSite=Strict cookie (``talus_session``) so that requests the page
  script cannot decorate (the 3D view's iframe, WebSockets) are authenticated too;
  ``POST /web/logout`` clears it;
- ``/ws/live/{robot_id}`` (:mod:`server.live_ws`) and ``/viewer/...``
  (:mod:`server.viewer`), both checking the cookie (and the Origin of WebSockets)
  before anything else.

Page scripts call the REST API with ``Authorization: Bearer`` from ``sessionStorage``
(a new tab, whose storage is empty, gets it back from ``GET /web/token`` with the
cookie); when the token expires they show a banner that says so and link to the login.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from string import Template
from typing import Any
from urllib.parse import quote, urlsplit

import jwt
from fastapi import APIRouter, FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
STATIC_DIR = WEB_DIR / "static"
TEMPLATES_DIR = WEB_DIR / "templates"
COOKIE = "talus_session"



@dataclass(frozen=True)
class Page:
    """One page: ``templates/layout.html`` filled with its title, stylesheets and body.

    ``script`` names its bundle (``web/src/<script>.js``, built into ``/static/vendor``);
    ``body`` is a template file holding the page's own markup, or None for the element
    the script renders the page into.
    """

    title: str
    script: str
    body: str | None = None
    stylesheets: tuple[str, ...] = ("vendor/uPlot.min.css", "talus.css")


PAGES = {"live": Page("Live monitor", "live"), "sessions": Page("Sessions", "sessions"),
         "review": Page("Session review", "review"), "subjects": Page("Subjects", "subjects"),
         "subject": Page("Subject", "subject")}
LOGIN = Page("Log in", "login", body="login.html", stylesheets=("talus.css",))


# --- who is asking ------------------------------------------------------------------------

def verify_token(token: str, settings: Any, store: Any = None) -> dict | None:
    """The claims of a valid access token (as :func:`server.security.current_user`
    checks it: signature, issuer, expiry, and an enabled account when ``store`` is
    given), with ``username`` added; None otherwise."""
    if not token or settings is None or settings.secret_key is None:
        return None
    from server.security import ISSUER
    try:
        claims = jwt.decode(token, settings.secret_key.get_secret_value(),
                            algorithms=[settings.jwt_algorithm], issuer=ISSUER,
                            options={"require": ["exp", "sub", "iat"]})
        user_id = int(claims["sub"])
    except (jwt.InvalidTokenError, ValueError):
        return None
    if store is not None:
        try:
            user = store.get_user(user_id)
        except Exception:  # noqa: BLE001 - sessions.errors.NotFound or a closed store
            return None
        if user.get("disabled"):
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


# --- pages --------------------------------------------------------------------------------

def _template(name: str) -> str:
    return (TEMPLATES_DIR / name).read_text(encoding="utf-8")


def render_page(page: Page) -> str:
    """The page's HTML: the shared layout around its own content."""
    body = _template(page.body).rstrip("\n") if page.body else '  <main id="app"></main>'
    stylesheets = "\n".join(f'  <link rel="stylesheet" href="/static/{s}">'
                             for s in page.stylesheets)
    return Template(_template("layout.html")).substitute(
        title=page.title, stylesheets=stylesheets, body=body, script=page.script)


def _html(page: Page) -> HTMLResponse:
    return HTMLResponse(render_page(page), headers={"Cache-Control": "no-store"})


def _login_redirect(request: Request) -> RedirectResponse:
    target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=303)


def _serve_page(request: Request, name: str):
    if cookie_user(request) is None:
        return _login_redirect(request)
    return _html(PAGES[name])


def _router() -> APIRouter:
    r = APIRouter(include_in_schema=False)

    @r.get("/")
    def root(request: Request):
        target = "/live" if cookie_user(request) else "/login"
        return RedirectResponse(target, status_code=303)

    @r.get("/login")
    def login_page():
        return _html(LOGIN)

    @r.get("/live")
    @r.get("/live/{robot_id}")
    def live_page(request: Request, robot_id: str | None = None):
        return _serve_page(request, "live")

    @r.get("/sessions")
    def sessions_page(request: Request):
        return _serve_page(request, "sessions")

    @r.get("/sessions/{session_id}")
    def review_page(request: Request, session_id: str):
        return _serve_page(request, "review")

    @r.get("/subjects")
    def subjects_page(request: Request):
        return _serve_page(request, "subjects")

    @r.get("/subjects/{subject_id}")
    def subject_page(request: Request, subject_id: str):
        return _serve_page(request, "subject")

    @r.post("/web/session")
    async def open_session(request: Request):
        auth = request.headers.get("authorization", "")
        token = auth[7:] if auth.lower().startswith("bearer ") else ""
        claims = verify_token(token, request.app.state.talus_web_settings,
                              getattr(request.app.state, "store", None))
        if claims is None:
            raise HTTPException(401, "invalid or expired token",
                                headers={"WWW-Authenticate": "Bearer"})
        exp = claims.get("exp")
        max_age = max(1, int(exp - time.time())) if isinstance(exp, (int, float)) else 3600
        resp = JSONResponse({"user": claims.get("username"), "role": claims.get("role"),
                             "exp": exp})
        resp.set_cookie(COOKIE, token, max_age=max_age, httponly=True, samesite="strict",
                        secure=request.url.scheme == "https", path="/")
        return resp

    @r.get("/web/token")
    def session_token(request: Request):
        """The bearer token behind the session cookie, for a page opened in a new tab
        (whose sessionStorage is empty). Same-origin only: no CORS headers are sent."""
        claims = cookie_user(request)
        if claims is None:
            raise HTTPException(401, "not logged in")
        return JSONResponse({"access_token": request.cookies[COOKIE], "token_type": "bearer",
                             "user": claims.get("username"), "exp": claims.get("exp")},
                            headers={"Cache-Control": "no-store"})

    @r.post("/web/logout")
    def logout():
        resp = JSONResponse({"ok": True})
        resp.delete_cookie(COOKIE, path="/")
        return resp

    @r.get("/web/robots")
    def robots(request: Request):
        if cookie_user(request) is None:
            raise HTTPException(401, "not logged in")
        robots = {r["robot_id"]: r for r in live_hub(request.app).robots()}
        store = getattr(request.app.state, "store", None)
        if store is not None:  # registered robots that are offline now
            for r in store.list_robots():
                robots.setdefault(r["id"], {"robot_id": r["id"], "alive": False,
                                            "rate_hz": 0.0})
        return {"robots": [robots[k] for k in sorted(robots)]}

    @r.websocket("/ws/live/{robot_id}")
    async def live_ws(websocket: WebSocket, robot_id: str):
        from server import live_ws as lw
        if await ws_guard(websocket) is None:
            return
        if not lw.ROBOT_ID_RE.match(robot_id):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        try:
            await lw.stream(websocket, live_hub(websocket.app), robot_id)
        except Exception:  # noqa: BLE001 - a browser going away ends its stream only
            pass

    return r


# --- the live hub (one per app) --------------------------------------------------------------

_hub_lock = threading.Lock()


def live_hub(app: FastAPI):
    """The app's :class:`server.live_ws.LiveHub`, opened on first use.

    ``server.stack`` (or a test) may set ``app.state.talus_live_hub`` beforehand; else a
    Zenoh session is opened from the settings' Zenoh options.
    """
    from server import live_ws as lw
    with _hub_lock:
        hub = getattr(app.state, "talus_live_hub", None)
        if hub is None:
            hub = lw.LiveHub(_open_zenoh(app.state.talus_web_settings)).start()
            app.state.talus_live_hub = hub
        return hub


def _open_zenoh(settings: Any):
    """The API process's Zenoh session, from TALUS_ZENOH_MODE/CONNECT/LISTEN."""
    import os

    from server import zenoh_config

    def env_list(name: str) -> list[str]:
        return [e.strip() for e in os.environ.get(name, "").split(",") if e.strip()]

    return zenoh_config.open_session(os.environ.get("TALUS_ZENOH_MODE", "peer"),
                                     env_list("TALUS_ZENOH_CONNECT"),
                                     env_list("TALUS_ZENOH_LISTEN"),
                                     config_file=os.environ.get("TALUS_ZENOH_CONFIG"))


def include_web(app: FastAPI, settings: Any) -> None:
    """Add the dashboard's pages, assets, live WebSocket and 3D view to ``app``."""
    from server import viewer

    app.state.talus_web_settings = settings
    STATIC_DIR.mkdir(parents=True, exist_ok=True)
    if not (STATIC_DIR / "vendor" / "live.js").exists():
        logging.getLogger("talus.web").warning(
            "the dashboard's scripts are not built: run `npm ci && npm run build` in %s "
            "(scripts/setup does it)", WEB_DIR)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.include_router(_router())
    app.include_router(viewer.router())
