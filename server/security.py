"""Passwords (argon2), access tokens (JWT, HS256, signed with the settings' secret) and
the one dependency that enforces roles.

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
from dataclasses import dataclass
from typing import Annotated

import jwt
from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer

from server.settings import Settings
from sessions.errors import NotFound
from sessions.store import Store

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
                 expires_in_s: float | None = None) -> str:
    now = int(time.time())
    ttl = settings.token_expire_minutes * 60 if expires_in_s is None else expires_in_s
    claims = {"sub": str(user_id), "role": role, "iat": now, "exp": now + int(ttl),
              "iss": ISSUER, "jti": uuid.uuid4().hex}
    return jwt.encode(claims, settings.secret_key.get_secret_value(),
                      algorithm=settings.jwt_algorithm)


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail=message,
                         headers={"WWW-Authenticate": "Bearer"})


oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/v1/auth/token", auto_error=False)


@dataclass(frozen=True)
class CurrentUser:
    id: int
    username: str
    role: str


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> Store:
    return request.app.state.store


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def current_user(store: StoreDep, settings: SettingsDep,
                 token: Annotated[str | None, Depends(oauth2_scheme)]) -> CurrentUser:
    """The user of a valid, unexpired token whose account is enabled (else 401)."""
    if not token:
        raise _unauthorized("not authenticated: send Authorization: Bearer <token>")
    try:
        claims = jwt.decode(token, settings.secret_key.get_secret_value(),
                            algorithms=[settings.jwt_algorithm], issuer=ISSUER,
                            options={"require": ["exp", "sub", "iat"]})
        user_id = int(claims["sub"])
    except jwt.ExpiredSignatureError:
        raise _unauthorized("the token has expired: log in again") from None
    except (jwt.InvalidTokenError, ValueError):
        raise _unauthorized("the token is invalid") from None
    try:
        user = store.get_user(user_id)
    except NotFound:
        raise _unauthorized("the token is invalid") from None
    if user["disabled"]:
        raise _unauthorized("the account is disabled")
    return CurrentUser(user["id"], user["username"], user["role"])


def allow(permission: str):
    """A dependency that yields the current user if their role has ``permission`` (else 403)."""
    roles = POLICY[permission]

    def check(user: Annotated[CurrentUser, Depends(current_user)]) -> CurrentUser:
        if user.role not in roles:
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                detail=f"the {user.role} role may not do this ({permission})")
        return user

    check.__name__ = f"allow_{permission.replace(':', '_')}"
    return Depends(check)


PatientReader = Annotated[CurrentUser, allow("patient:read")]
PatientWriter = Annotated[CurrentUser, allow("patient:write")]
SessionRunner = Annotated[CurrentUser, allow("session:run")]
RobotReader = Annotated[CurrentUser, allow("robots:read")]
UserAdmin = Annotated[CurrentUser, allow("users:manage")]
AuditReader = Annotated[CurrentUser, allow("audit:read")]
AnyUser = Annotated[CurrentUser, Depends(current_user)]
