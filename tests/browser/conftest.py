"""One real stack (``python -m server.cli.stack --simulate``) and one chromium for the module."""

from __future__ import annotations

import shutil
from urllib.parse import urlsplit

import pytest

from tests.browser._stack import ARTIFACTS, CHROMIUM, ROOT, launch, running_stack


@pytest.fixture(scope="module")
def stack():
    if not shutil.which(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup installs it)")
    if not (ROOT / "web" / "static" / "vendor" / "live.js").exists():
        pytest.skip("the dashboard bundle is not built: cd web && npm ci && npm run build")
    with running_stack() as (base, data_dir):
        yield base


@pytest.fixture(scope="module")
def browser_ctx(stack):
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = launch(p)
        # bypass_csp: the tests' probes evaluate strings, which the pages' CSP forbids; the
        # CSP itself is checked without it (tests/browser/test_csp.py)
        ctx = browser.new_context(viewport={"width": 1500, "height": 1100},
                                  accept_downloads=True, bypass_csp=True)
        # a slow shared machine: every wait, click and navigation may take a while
        ctx.set_default_timeout(60_000)
        ctx.set_default_navigation_timeout(60_000)
        hosts: set[str] = set()
        ctx.on("request", lambda req: hosts.add(urlsplit(req.url).netloc or req.url))
        errors: list[str] = []
        ctx.on("weberror", lambda e: errors.append(str(e.error)))
        yield {"ctx": ctx, "base": stack, "hosts": hosts, "errors": errors}
        ctx.close()
        browser.close()
