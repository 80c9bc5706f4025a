"""The pages' HTML loads only same-origin assets, and every page names its bundle."""

from __future__ import annotations

import re

import pytest

from server.web import PAGES, TEMPLATES_DIR, WEB_DIR

TEMPLATES = sorted(p.name for p in TEMPLATES_DIR.glob("*.html"))


@pytest.mark.parametrize("name", TEMPLATES)
def test_templates_load_only_same_origin_assets(name):
    html = (TEMPLATES_DIR / name).read_text()
    refs = re.findall(r'(?:src|href)="([^"]*)"', html)
    assert refs, name
    for ref in refs:
        assert ref.startswith("/static/") or ref.startswith("data:"), (name, ref)
    assert "//" not in "".join(r for r in refs if not r.startswith("data:")), name


def test_every_page_has_its_script():
    entries = (WEB_DIR / "build.mjs").read_text()
    for template in [*PAGES.values(), "login.html"]:
        html = (TEMPLATES_DIR / template).read_text()
        (script,) = re.findall(r'src="/static/vendor/(\w+)\.js"', html)
        assert f"src/{script}.js" in entries
        assert (WEB_DIR / "src" / f"{script}.js").exists()


def test_page_sources_name_no_other_host():
    for path in (WEB_DIR / "src").glob("*.js"):
        text = path.read_text()
        assert not re.search(r"https?://(?!www\.w3\.org)", text), path.name
