r"""The password policy (NIST SP 800-63B, sec. 3.1.1.2 "Password Verifiers").

A new password must:

- have at least :data:`MIN_CHARS` (8) and at most 256 characters (no other composition
  rule: spaces and any Unicode are allowed);
- not consist of whitespace only (``"        "``), and not be the username (in any case);
- not be in a list of common and breached passwords: the 30,000 most frequent passwords
  of leaked password sets that the ``zxcvbn`` package ships (``zxcvbn.frequency_lists``,
  Dropbox's zxcvbn, "passwords": from the Xato, RockYou and similar corpora), compared
  case-insensitively. The OpenAPI schema states the length and the non-space rule
  (``minLength``, ``maxLength``, ``pattern: \S``) and describes the others (a
  ``not: {enum: [...]}`` of the 11,611 listed passwords of 8+ characters made schema-driven
  fuzzers hang, so the list is named, not inlined).

:func:`check_password` raises :class:`PasswordPolicyError` (a ``ValueError``) with the
reason; routes answer it as a 422 naming the field.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

MIN_CHARS = 8
MAX_CHARS = 256


class PasswordPolicyError(ValueError):
    """A password the policy refuses; the message says why."""


@lru_cache(maxsize=1)
def common_passwords() -> frozenset[str]:
    """The common/breached list (lower case), from the zxcvbn package."""
    from zxcvbn.frequency_lists import FREQUENCY_LISTS
    return frozenset(p.lower() for p in FREQUENCY_LISTS["passwords"])


def check_password(password: str, username: str | None = None) -> str:
    """``password`` if the policy accepts it, else :class:`PasswordPolicyError`."""
    if not isinstance(password, str):
        raise PasswordPolicyError("the password must be a string")
    if len(password) < MIN_CHARS:
        raise PasswordPolicyError(f"the password must have at least {MIN_CHARS} characters")
    if len(password) > MAX_CHARS:
        raise PasswordPolicyError(f"the password must have at most {MAX_CHARS} characters")
    if not password.strip():
        raise PasswordPolicyError("the password must not be only spaces")
    if username and password.casefold() == username.casefold():
        raise PasswordPolicyError("the password must not be the username")
    if password.lower() in common_passwords():
        raise PasswordPolicyError("this password is in a list of common or breached "
                                  "passwords: choose another")
    return password


@lru_cache(maxsize=1)
def schema_constraints() -> dict[str, Any]:
    """JSON Schema of the rules a schema can state: some non-space character; the rest
    (not the username, not listed) in the description."""
    return {"pattern": r"\S",
            "description": "NIST SP 800-63B: 8 to 256 characters, not only spaces, not the "
                           "username, not a common or breached password (server.passwords)"}
