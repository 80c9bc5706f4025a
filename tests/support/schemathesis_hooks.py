"""schemathesis hooks for Talus: generate new passwords the strength rule accepts.

A new password is ``format: password`` in the OpenAPI document, and the server refuses
one that zxcvbn rates under 3 of 4 (server.auth.passwords): a rule no JSON Schema keyword
states, so a fuzzer's own strings for that field are mostly refused, and its "valid data
accepted" check would fail on them. Loaded by tests/server/api/test_schemathesis.py, and
by the CLI::

    SCHEMATHESIS_HOOKS=tests.support.schemathesis_hooks st run --checks all ...
"""

from __future__ import annotations

import hashlib

import schemathesis
from hypothesis import strategies as st


def strong_passwords() -> st.SearchStrategy[str]:
    """24 hex digits of a hash (zxcvbn's score 4), whatever example Hypothesis picks."""
    return st.integers(0, 2**63).map(
        lambda n: "pw-" + hashlib.sha256(str(n).encode()).hexdigest()[:24])


schemathesis.openapi.format("password", strong_passwords())
