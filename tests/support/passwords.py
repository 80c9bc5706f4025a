"""Argon2 hashes for test accounts, made once per password and process.

A hash takes about 0.15 s here, with the production parameters (which the password tests
check as they are). Fixtures that make three accounts for each of a hundred tests spent
most of a minute hashing the same password again. :func:`hashed` is still a real argon2
hash of that password, so every login in a test verifies it as production does; only the
salt is shared between the test accounts that use one password.
"""

from __future__ import annotations

import functools

from server.auth import security


@functools.cache
def hashed(password: str) -> str:
    """``security.hash_password(password)``, computed once per password."""
    return security.hash_password(password)
