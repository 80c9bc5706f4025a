"""Identifier patterns shared by the wire, the store and the API: one home for each.

``ROBOT_ID_PATTERN`` is the contract of docs/design.md (robot ids match
``[A-Za-z0-9_-]{1,64}``); ``MODE_PATTERN`` names a phase mode or an event kind.
Compiled forms are for ``fullmatch``; the anchored forms are for JSON Schema (pydantic).
"""

from __future__ import annotations

import re

ROBOT_ID_PATTERN = r"[A-Za-z0-9_-]{1,64}"
MODE_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}"

ROBOT_ID_RE = re.compile(ROBOT_ID_PATTERN)
MODE_RE = re.compile(MODE_PATTERN)


def anchored(pattern: str) -> str:
    """``pattern`` anchored at both ends, as JSON Schema's ``pattern`` needs."""
    return f"^{pattern}$"
