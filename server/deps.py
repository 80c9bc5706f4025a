"""Request dependencies of the API routes: the store, the settings, the current user
and the role checks (as the FastAPI full-stack template's ``api/deps.py``).

A route names its permission through one of the annotated types at the end
(``PatientReader``, ``SessionRunner``, ...); the policy table is
:data:`server.auth.security.POLICY`, and the errors are those of :mod:`server.auth.security`:
401 for no, a bad or an expired token or a disabled account, 403 for a role without
the permission (decided before anything is looked up).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer

from server.auth.security import POLICY, TokenError, TokenExpired, decode_token, token_current
from server.settings import Settings
from sessions.errors import NotFound
from sessions.store import Store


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
        claims = decode_token(settings, token)
        user_id = int(claims["sub"])
    except TokenExpired:
        raise _unauthorized("the token has expired: log in again") from None
    except TokenError:
        raise _unauthorized("the token is invalid") from None
    try:
        user = store.get_user(user_id)
    except NotFound:
        raise _unauthorized("the token is invalid") from None
    if user["disabled"]:
        raise _unauthorized("the account is disabled")
    if not token_current(claims, user):
        raise _unauthorized("the token was revoked (logout or password change): log in again")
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
