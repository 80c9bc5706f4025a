"""The dashboard's pages: ``/login``, ``/robots`` (the overview, where a login lands),
``/robots/{robot_id}`` (a robot's checks),
``/live/{robot_id}``, ``/sessions[/{id}]``,
``/subjects[/{id}]``, and the cookie endpoints ``/web/session``, ``/web/token``,
``/web/logout``, ``/web/robots``.

A page is the shared ``web/templates/layout.html`` around its own content
(:class:`Page`); behind the login, a request without a valid session cookie
(:mod:`server.dashboard.cookie_auth`) answers ``303`` to ``/login?next=...``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from string import Template
from urllib.parse import quote

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse

from server.dashboard.cookie_auth import COOKIE, cookie_user, verify_token
from server.dashboard.live_feed import live_hub

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
STATIC_DIR = WEB_DIR / "static"
TEMPLATES_DIR = WEB_DIR / "templates"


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


PAGES = {"robots": Page("Robots", "robots"), "robot": Page("Robot", "robot"),
         "live": Page("Live monitor", "live"), "sessions": Page("Sessions", "sessions"),
         "review": Page("Session review", "review"), "subjects": Page("Subjects", "subjects"),
         "subject": Page("Subject", "subject"), "account": Page("Account", "account")}
PAGES["admin"] = Page("Administration", "admin")   # /admin/users, /admin/audit
LOGIN = Page("Log in", "login", body="login.html", stylesheets=("talus.css",))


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


@dataclass(frozen=True)
class _Who:
    """The cookie's user, as :func:`sessions.audit.record` names who did something."""

    id: int
    username: str | None


def router() -> APIRouter:
    r = APIRouter(include_in_schema=False)

    @r.get("/")
    def root(request: Request):
        target = "/robots" if cookie_user(request) else "/login"
        return RedirectResponse(target, status_code=303)

    @r.get("/robots")
    def robots_page(request: Request):
        return _serve_page(request, "robots")

    @r.get("/robots/{robot_id}")
    def robot_page(request: Request, robot_id: str):
        """A robot's own page: its daily robot checks, and the button that runs one."""
        return _serve_page(request, "robot")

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

    @r.get("/admin/users")
    @r.get("/admin/audit")
    def admin_page(request: Request):
        # the same page for every role: the API answers 403 to all but an admin
        return _serve_page(request, "admin")

    @r.get("/account")
    def account_page(request: Request):
        """Change your password."""
        return _serve_page(request, "account")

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
    def logout(request: Request):
        """Clear the cookie and revoke its token (and the account's older ones: the
        store's token version) so that a copied cookie or token is dead too."""
        claims = cookie_user(request)
        store = getattr(request.app.state, "store", None)
        if claims is not None and store is not None:
            store.revoke_tokens(int(claims["sub"]), by=_Who(int(claims["sub"]),
                                                            claims.get("username")))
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

    return r


