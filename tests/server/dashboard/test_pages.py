"""The pages' HTML (the layout around each page's content) loads only same-origin assets,
and every page names its bundle."""

from __future__ import annotations

import re

import pytest

from server.dashboard.pages import LOGIN, PAGES, WEB_DIR, render_page

PAGE_NAMES = [*PAGES, "login"]


def _html(name: str) -> str:
    return render_page(LOGIN if name == "login" else PAGES[name])


@pytest.mark.parametrize("name", PAGE_NAMES)
def test_pages_load_only_same_origin_assets(name):
    html = _html(name)
    refs = re.findall(r'(?:src|href)="([^"]*)"', html)
    assert refs, name
    for ref in refs:
        assert ref.startswith("/static/") or ref.startswith("data:"), (name, ref)
    assert "//" not in "".join(r for r in refs if not r.startswith("data:")), name


def test_every_page_has_its_script():
    entries = (WEB_DIR / "build.mjs").read_text()
    for name in PAGE_NAMES:
        (script,) = re.findall(r'src="/static/vendor/(\w+)\.js"', _html(name))
        assert f"src/{script}.js" in entries
        assert (WEB_DIR / "src" / f"{script}.js").exists()


def test_pages_fill_the_layout():
    for name in PAGE_NAMES:
        html = _html(name)
        assert "$" not in html, name
        assert html.startswith("<!doctype html>") and html.endswith("</html>\n"), name
        assert html.count("<title>") == 1 and "· Talus</title>" in html, name
    assert 'id="login-form"' in _html("login")


def test_page_sources_name_no_other_host():
    for path in (WEB_DIR / "src").glob("*.js"):
        text = path.read_text()
        assert not re.search(r"https?://(?!www\.w3\.org)", text), path.name
