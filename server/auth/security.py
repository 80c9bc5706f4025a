"""Passwords (argon2) and access tokens (JWT, HS256, signed with the settings' secret).

:func:`decode_token` is the one place a token is checked (signature, issuer, expiry,
required claims); the API's bearer dependency (:mod:`server.deps`) and the dashboard's
cookie (:mod:`server.dashboard.cookie_auth`) both call it. The role policy that
:mod:`server.deps` enforces is :data:`POLICY`.

Who may do what (:data:`POLICY`; every route names one permission)::

    permission       admin  therapist  clinician
    patient:read      yes      yes        yes     subjects, profiles, sessions, samples, progress
    patient:write     yes      yes         -      create/edit subjects and profiles
    session:run       yes      yes         -      start/stop/resume sessions, phases, marks
    robots:read       yes      yes        yes     the robot list (no patient data)
    users:manage      yes       -          -      list, create, disable, enable users
    audit:read        yes       -          -      the audit log

The admin has every permission: it manages accounts and reads the audit log, and it may
also read patient data and run sessions (the one-command demo's ``admin`` uses the
dashboard directly). Whatever it reads, exports or changes is in the audit log like
anyone else's.

Errors: no or a bad/expired token, or a disabled user: 401. A role without the
route's permission: 403, decided before anything is looked up, so the answer is the
same whether or not the subject or session exists. A role with the permission gets
404 for an id that does not exist. No error message carries a subject's data.
"""

from __future__ import annotations

import time
import uuid
from typing import Any

import jwt
from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from server.settings import Settings

POLICY: dict[str, frozenset[str]] = {
    "patient:read": frozenset({"admin", "therapist", "clinician"}),
    "patient:write": frozenset({"admin", "therapist"}),
    "session:run": frozenset({"admin", "therapist"}),
    "robots:read": frozenset({"admin", "therapist", "clinician"}),
    "users:manage": frozenset({"admin"}),
    "audit:read": frozenset({"admin"}),
}
ISSUER = "talus"
MIN_PASSWORD_CHARS = 8

_hasher = PasswordHasher()
_DUMMY_HASH = _hasher.hash("not a real password: equalizes timing for unknown users")


def hash_password(password: str) -> str:
    if len(password) < MIN_PASSWORD_CHARS:
        raise ValueError(f"password must have at least {MIN_PASSWORD_CHARS} characters")
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """True when ``password`` matches; an unknown user (None) costs the same time."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def needs_rehash(password_hash: str) -> bool:
    return _hasher.check_needs_rehash(password_hash)


def create_token(settings: Settings, user_id: int, role: str,
                 expires_in_s: float | None = None, version: int = 0,
                 auth_time: int | None = None) -> str:
    """A signed token; ``version`` is the user's token version (``ver``: revocation),
    ``auth_time`` when its chain of refreshes began with a password (now if None)."""
    now = int(time.time())
    ttl = settings.token_expire_minutes * 60 if expires_in_s is None else expires_in_s
    claims = {"sub": str(user_id), "role": role, "iat": now, "exp": now + int(ttl),
              "iss": ISSUER, "jti": uuid.uuid4().hex, "ver": int(version),
              "auth_time": int(now if auth_time is None else auth_time)}
    return jwt.encode(claims, settings.secret_key.get_secret_value(),
                      algorithm=settings.jwt_algorithm)


class TokenError(ValueError):
    """A token that cannot be used: bad signature or issuer, a claim missing or malformed."""


class TokenExpired(TokenError):
    """A well-signed token past its ``exp``."""


def decode_token(settings: Settings, token: str) -> dict[str, Any]:
    """The claims of a valid access token (signature, issuer, ``exp``, ``sub``, ``iat``;
    ``sub`` an integer user id), else :class:`TokenExpired` or :class:`TokenError`."""
    try:
        claims = jwt.decode(token, settings.secret_key.get_secret_value(),
                            algorithms=[settings.jwt_algorithm], issuer=ISSUER,
                            options={"require": ["exp", "sub", "iat"]})
        int(claims["sub"])
    except jwt.ExpiredSignatureError:
        raise TokenExpired("the token has expired") from None
    except (jwt.InvalidTokenError, ValueError) as exc:
        raise TokenError(f"the token is invalid: {exc}") from None
    return claims


def token_current(claims: dict[str, Any], user: dict[str, Any]) -> bool:
    """Whether a token's version is the user's current one (not revoked)."""
    ver = claims.get("ver", 0)
    return isinstance(ver, int) and ver == int(user.get("token_version", 0) or 0)
