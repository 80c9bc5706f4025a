"""No open redirect: after the login, ``next`` is followed only if it is a plain path of this
site. The page's own function (web/src/safe_next.js) is run by node on the attack list."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
BAD = ["/\\evil.example/x", "/\t/evil.example", "//evil.example", "/\\/evil.example",
       "https://evil.example/", "javascript:alert(1)", "evil.example", "/\n/evil.example",
       "/ /x", "\\\\evil.example", "", " /live", "/live\r", "/\u2215evil.example",
       "/x\u0000", "http:/\\evil.example"]
GOOD = ["/live", "/live/sim-1", "/sessions/12?t0=1.5&t1=2", "/subjects/3#progress",
        "/docs", "/%5Cevil.example", "/%0a"]


def _run(values: list[str]) -> list[str]:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (scripts/setup installs it)")
    script = (f"import('{(ROOT / 'web/src/safe_next.js').as_posix()}').then(m => "
              f"console.log(JSON.stringify({json.dumps(values)}.map(v => m.safeNext(v)))))")
    out = subprocess.run([node, "--input-type=module", "-e", script], capture_output=True,
                         text=True, timeout=60, check=True)
    return json.loads(out.stdout)


def test_login_next_accepts_only_plain_same_origin_paths():
    assert _run(BAD) == ["/live"] * len(BAD)
    assert _run(GOOD) == GOOD


def test_the_login_page_uses_it():
    src = (ROOT / "web/src/login.js").read_text()
    assert "safeNext(qs(\"next\")" in src and "startsWith(\"/\")" not in src
    bundle = ROOT / "web/static/vendor/login.js"
    if bundle.exists():   # the built bundle is the one the browser runs
        assert "(?![/\\\\])" in bundle.read_text()
