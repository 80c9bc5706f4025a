"""Shared fixtures: paths to the thesis numbers and the reference recordings.

Both are facts from outside the project (the thesis's tables; recordings an independent
simulator made, with their truth), kept in ``tests/data/reference`` so that a clone runs
every test against them; ``SOURCE.md`` there says what each recording is.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

# The suites start Zenoh components with plain tcp on loopback: a lab bench, allowed only
# on loopback and only with this switch (server.live.transport.zenoh_config). The tests of the
# switch itself clear it; talus serve and its children use mutual TLS regardless.
os.environ.setdefault("TALUS_ZENOH_INSECURE_LAB_BENCH", "1")

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "reference"
RECORDINGS = REFERENCE / "recordings"


@pytest.fixture(scope="session")
def thesis() -> dict:
    """tests/data/reference/thesis-parameters.json (the thesis's numbers)."""
    if not (REFERENCE / "thesis-parameters.json").is_file():
        pytest.skip("tests/data/reference is missing from this checkout")
    return json.loads((REFERENCE / "thesis-parameters.json").read_text())


@pytest.fixture(scope="session")
def recordings_dir() -> Path:
    if not RECORDINGS.is_dir():
        pytest.skip("tests/data/reference/recordings is missing from this checkout")
    return RECORDINGS


def pytest_collection_modifyitems(config, items):
    """With pytest-xdist (``--dist loadgroup``, as scripts/check runs it) every test file
    runs whole on one worker, so a module's stack, router or app starts once; and the
    browser tests run one file after another on one worker: each starts a whole stack and a
    chromium, and two of those at once on a two-core machine miss the pages' deadlines."""
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        group = "browser" if path.startswith("tests/browser/") else path
        item.add_marker(pytest.mark.xdist_group(group))
