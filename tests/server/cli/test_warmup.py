"""``talus warmup`` (server/cli/commands/warmup.py): every cached numba kernel of the
shipped packages is compiled into a fresh ``NUMBA_CACHE_DIR``, and a second process loads
every one from there, compiling nothing (what the container image relies on).

The warm-up runs in subprocesses: numba reads ``NUMBA_CACHE_DIR`` when it is imported and
this process's kernels are already bound to the suite's cache.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from server.cli.commands import warmup
from tests.server.live.conftest import ROOT

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

PROBE = """
import argparse, json
from server.cli.commands import warmup
check = warmup.run(argparse.Namespace(check=True))      # 1: a cold cache, all compiled
report = warmup.warm_up()                               # (the same process: its counts)
kernels = {**warmup.cached_kernels(), **warmup.fused_kernels()}
print(json.dumps({
    "check": check,
    "compiled": report.compiled, "loaded": report.loaded, "uncached": report.uncached,
    "inlined": [n for n, d in kernels.items() if d.targetoptions.get("inline") == "always"],
    "index": {n: d._cache._cache_file._index_path for n, d in kernels.items()},
}))
"""


def _run(args: list[str], cache) -> subprocess.CompletedProcess:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache / "numba"),
               TALUS_CACHE_DIR=str(cache / "talus"))
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=240)


def test_every_cache_true_module_is_warmed():
    """A new ``cache=True`` kernel in a module the warm-up does not know fails here (the
    fused step's generated modules have their own list, fused_kernels)."""
    found = set()
    for pkg in ("estimation", "server", "sessions"):
        for path in (ROOT / pkg).rglob("*.py"):
            if re.search(r"jit\([^)]*\bcache\s*=\s*True", path.read_text()):
                found.add(".".join(path.relative_to(ROOT).with_suffix("").parts))
    assert found == set(warmup.CACHED_MODULES)


def test_warmup_writes_every_kernel_and_a_second_process_compiles_nothing(tmp_path):
    first = _run(["-c", PROBE], tmp_path)
    assert first.returncode == 0, first.stderr
    report = json.loads(first.stdout.strip().splitlines()[-1])
    assert report["check"] == 1 and "the cache was missed for" in first.stderr
    assert report["uncached"] == []
    warmed = set(report["compiled"]) | set(report["loaded"])
    # every kernel ran, but those numba only ever inlines into their callers
    assert set(report["index"]) - warmed == set(report["inlined"])
    assert len([n for n in warmed if n.startswith("fused ")]) == 3    # one per estimator
    for name in warmed:
        index = report["index"][name]
        assert index.startswith(str(tmp_path / "numba")) and os.path.isfile(index), name
        stem = index[:-len(".nbi")]
        assert any(f.startswith(os.path.basename(stem) + ".") and f.endswith(".nbc")
                   for f in os.listdir(os.path.dirname(index))), name
    fused_sources = sorted((tmp_path / "talus" / "fused").glob("*.py"))
    assert len(fused_sources) == 3
    stamps = [p.stat().st_mtime_ns for p in fused_sources]

    second = _run(["-m", "server.cli", "warmup", "--check"], tmp_path)
    assert second.returncode == 0, second.stdout + second.stderr
    assert " 0 compiled" in second.stdout, second.stdout
    # the generated sources were read, not written again: numba's stamps still match
    assert [p.stat().st_mtime_ns for p in fused_sources] == stamps

