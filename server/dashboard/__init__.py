"""The therapist's dashboard: pages, their assets, the live WebSocket and the 3D view.

``include_web(app, settings)`` is the one entry point (called by
:func:`server.app.create_app`). It adds:

- ``/login`` (public) and the pages ``/robots`` (the clinic overview, the landing page),
  ``/live/{robot_id}``, ``/sessions``,
  ``/sessions/{id}``, ``/subjects``, ``/subjects/{id}`` (behind the login: without a
  valid session cookie a page answers ``303`` to ``/login?next=...``);
- ``/static/...``: the pages' own scripts and styles and the npm-built bundle
  (``web/static/vendor``, made by ``npm run build``); no page loads anything from
  another host;
- ``POST /web/session``: turns the bearer token that ``/api/v1/auth/token`` issued into
  an HttpOnly, SameSite=Strict cookie (``talus_session``) so that requests the page
  script cannot decorate (the 3D view's iframe, WebSockets) are authenticated too;
  ``POST /web/logout`` clears it;
- ``/ws/overview`` (:mod:`server.dashboard.overview`, a tile per robot),
  ``/ws/live/{robot_id}`` (:mod:`server.dashboard.live_feed`) and ``/viewer/...``
  (:mod:`server.dashboard.viewer`), both checking the cookie (and the Origin of
  WebSockets, :mod:`server.dashboard.cookie_auth`) before anything else.

Page scripts call the REST API with ``Authorization: Bearer`` from ``sessionStorage``
(a new tab, whose storage is empty, gets it back from ``GET /web/token`` with the
cookie); when the token expires they show a banner that says so and link to the login.

The modules: :mod:`~server.dashboard.pages` (the pages and the cookie endpoints),
:mod:`~server.dashboard.cookie_auth` (who is asking), :mod:`~server.dashboard.live_feed`
(the Zenoh hub and the decimated WebSocket stream), :mod:`~server.dashboard.viewer` (the
3D view). Pages and viewer both import the cookie check and the hub; neither imports the
other.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI


def include_web(app: FastAPI, settings: Any) -> None:
    """Add the dashboard's pages, assets, live WebSocket and 3D view to ``app``."""
    from fastapi.staticfiles import StaticFiles

    from server.dashboard import live_feed, overview, pages, viewer

    app.state.talus_web_settings = settings
    pages.STATIC_DIR.mkdir(parents=True, exist_ok=True)
    if not (pages.STATIC_DIR / "vendor" / "live.js").exists():
        logging.getLogger("talus.web").warning(
            "the dashboard's scripts are not built: run `npm ci && npm run build` in %s "
            "(scripts/setup does it)", pages.WEB_DIR)
    app.mount("/static", StaticFiles(directory=pages.STATIC_DIR), name="static")
    app.include_router(pages.router())
    app.include_router(live_feed.router())
    app.include_router(overview.router())
    app.include_router(viewer.router())
