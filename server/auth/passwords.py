r"""The password policy (NIST SP 800-63B, sec. 3.1.1.2 "Password Verifiers").

A new password must:

- have at least :data:`MIN_CHARS` (8) and at most 256 characters (no other composition
  rule: spaces and any Unicode are allowed);
- not consist of whitespace only (``"        "``), and not contain the username (in any
  case: ``therapist-17`` is refused to ``therapist-1``; a username of fewer than
  :data:`MIN_NAME_IN_PASSWORD` characters only when the password is that name);
- be hard to guess by a strength estimate: zxcvbn's score (Wheeler, "zxcvbn: Low-Budget
  Password Strength Estimation", USENIX Security 2016) of at least :data:`MIN_SCORE` (3:
  "safely unguessable: moderate protection from offline slow-hash scenario", about 10**8
  guesses), with the username and the product's own words as known inputs. Repeats,
  sequences and keyboard walks (``aaaaaaaa``, ``abcdefgh``, ``qwertyui``) and a dictionary
  word with a digit (``talus123``) score 0 to 2. zxcvbn's cost grows with the length
  (about 1 s of CPU for 256 characters), so it rates the first :data:`SCORED_CHARS`
  characters only: a strong prefix is a strong password;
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
#: zxcvbn's score a new password needs (0..4)
MIN_SCORE = 3
#: the characters zxcvbn rates (its own default limit; its cost grows with the length)
SCORED_CHARS = 72
#: a shorter username is refused only as the whole password, not inside one
MIN_NAME_IN_PASSWORD = 3
#: words a guesser targeting this service tries first
PRODUCT_WORDS = ("talus", "ankle", "robot", "rehab", "admin", "therapist", "clinician")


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
    if username and (password.casefold() == username.casefold()
                     or (len(username) >= MIN_NAME_IN_PASSWORD
                         and username.casefold() in password.casefold())):
        raise PasswordPolicyError("the password must not be or contain the username")
    if password.lower() in common_passwords():
        raise PasswordPolicyError("this password is in a list of common or breached "
                                  "passwords: choose another")
    score = strength(password, username)
    if score < MIN_SCORE:
        raise PasswordPolicyError(f"the password is too easy to guess (strength {score} of 4, "
                                  f"at least {MIN_SCORE} needed): use a longer phrase of "
                                  "unrelated words")
    return password


def strength(password: str, username: str | None = None) -> int:
    """zxcvbn's score (0..4) of the first :data:`SCORED_CHARS` characters, the username
    and :data:`PRODUCT_WORDS` counted as words a guesser knows."""
    from zxcvbn import zxcvbn
    known = [*PRODUCT_WORDS, *([username] if username else [])]
    return int(zxcvbn(password[:SCORED_CHARS], user_inputs=known,
                      max_length=SCORED_CHARS)["score"])


@lru_cache(maxsize=1)
def schema_constraints() -> dict[str, Any]:
    """JSON Schema of the rules a schema can state: some non-space character; the rest
    (not the username, not listed, strong enough) in the description, and ``format:
    password`` (OpenAPI's own name for a secret string), which a schema-driven fuzzer can be
    given a generator of acceptable passwords for."""
    return {"pattern": r"\S", "format": "password",
            "description": "NIST SP 800-63B: 8 to 256 characters, not only spaces, not "
                           "containing the username, not a common or breached password, "
                           "zxcvbn strength score at least 3 of 4 (server.auth.passwords)"}
