"""Security headers and the API docs: every answer has the security headers; the pages' CSP has
no 'unsafe-inline'; /docs is Swagger UI from local assets behind the login, or off."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from server.http.headers import PAGE_CSP
from tests.support.secure_app import build_app, make_settings

HEADERS = {"x-content-type-options": "nosniff", "referrer-policy": "same-origin",
           "x-frame-options": "SAMEORIGIN"}


def test_every_answer_has_the_security_headers(client, as_cookie, auth):
    as_cookie("clinician")
    for path in ("/login", "/live", "/sessions", "/subjects", "/account", "/docs",
                 "/api/v1/health", "/static/talus.css", "/no-such-page"):
        r = client.get(path, headers=auth["clinician"], follow_redirects=False)
        for k, v in HEADERS.items():
            assert r.headers.get(k) == v, (path, k, r.headers.get(k))
        csp = r.headers["content-security-policy"]
        assert "unsafe-inline" not in csp and "frame-ancestors 'self'" in csp, path
    assert "script-src 'self';" in PAGE_CSP and "style-src 'self';" in PAGE_CSP


def test_the_pages_have_no_inline_script_or_style(client, as_cookie):
    as_cookie("clinician")
    for path in ("/login", "/live", "/sessions", "/subjects", "/account", "/docs"):
        html = client.get(path).text
        assert not re.search(r"<script(?![^>]*\bsrc=)[^>]*>", html), path
        assert "<style" not in html and " style=" not in html and " on" + "click=" not in html


def test_docs_are_local_and_behind_the_login(client, as_cookie):
    r = client.get("/docs", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=%2Fdocs"
    as_cookie("clinician")
    html = client.get("/docs").text
    assert "cdn." not in html and "https://" not in html
    for src in re.findall(r'(?:src|href)="([^"]+)"', html):
        assert src.startswith("/docs/assets/"), src
        assert client.get(src).status_code == 200, src
    assert client.get("/redoc").status_code == 404


def test_docs_can_be_turned_off(store, users):
    app = build_app(store, make_settings(api_docs=False))
    with TestClient(app) as c:
        assert c.get("/docs").status_code == 404
        assert c.get("/openapi.json").status_code == 404
