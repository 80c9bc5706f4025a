"""Shared fixtures: paths to the thesis numbers and the reference recordings in shared/."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REFERENCE = SHARED / "reference"
RECORDINGS = REFERENCE / "recordings"


@pytest.fixture(scope="session")
def thesis() -> dict:
    """shared/reference/thesis-parameters.json."""
    if not (REFERENCE / "thesis-parameters.json").is_file():
        pytest.skip("shared/reference is not beside this checkout")
    return json.loads((REFERENCE / "thesis-parameters.json").read_text())


@pytest.fixture(scope="session")
def recordings_dir() -> Path:
    if not RECORDINGS.is_dir():
        pytest.skip("shared/reference/recordings is not beside this checkout")
    return RECORDINGS
