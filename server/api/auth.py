"""Health, login (OAuth2 password form -> bearer JWT), the current user, robots, audit."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.security import OAuth2PasswordRequestForm

from server import security
from server.api.schemas import AuditPublic, Health, Message, RobotPublic, Token, UserPublic
from server.security import AnyUser, AuditReader, RobotReader, SettingsDep, StoreDep
from sessions.audit import BackoffPolicy

router = APIRouter()
AUTH_ERRORS = {401: {"model": Message}, 403: {"model": Message}}


@router.get("/health", response_model=Health, tags=["meta"])
def health(store: StoreDep) -> Health:
    """Liveness, without authentication."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        v = version("talus")
    except PackageNotFoundError:  # pragma: no cover
        v = "unknown"
    return Health(status="ok", version=v, store=store.backend)


@router.post("/auth/token", response_model=Token, tags=["auth"],
             responses={401: {"model": Message}, 429: {"model": Message}})
def login(request: Request, form: Annotated[OAuth2PasswordRequestForm, Depends()],
          store: StoreDep, settings: SettingsDep) -> Token:
    """Exchange a username and password for a bearer token.

    Repeated failures lock the username (and, with many more, the client address) for
    a growing time; a locked login is answered 429 with Retry-After, unchecked."""
    ip = request.client.host if request.client else "unknown"
    user_key, ip_key = f"user:{form.username[:100]}", f"ip:{ip}"
    wait = store.login_locked_for_s([user_key, ip_key])
    if wait:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            detail=f"too many failed logins: retry in {int(wait)} s",
                            headers={"Retry-After": str(int(wait))})
    found = store.user_credentials(form.username)
    ok = security.verify_password(found[1] if found else None, form.password)
    if not ok or found is None or found[0]["disabled"]:
        store.login_failed([
            (user_key, BackoffPolicy(settings.login_user_threshold, settings.login_base_delay_s,
                                     settings.login_max_delay_s)),
            (ip_key, BackoffPolicy(settings.login_ip_threshold, settings.login_base_delay_s,
                                   settings.login_max_delay_s)),
        ])
        store.audit(None, "login-failed", f"user:{form.username[:64]}", {"ip": ip})
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="wrong username or password, or the account is disabled",
                            headers={"WWW-Authenticate": "Bearer"})
    user, password_hash = found
    store.login_succeeded([user_key])
    if security.needs_rehash(password_hash):
        store.set_password_hash(user["id"], security.hash_password(form.password))
    store.audit(security.CurrentUser(user["id"], user["username"], user["role"]), "login",
                f"user:{user['id']}", {"ip": ip})
    ttl = int(settings.token_expire_minutes * 60)
    return Token(access_token=security.create_token(settings, user["id"], user["role"]),
                 token_type="bearer", expires_in=ttl)


@router.get("/auth/me", response_model=UserPublic, tags=["auth"], responses=AUTH_ERRORS)
def me(user: AnyUser, store: StoreDep) -> dict:
    """The account behind the token."""
    return store.get_user(user.id)


@router.get("/robots", response_model=list[RobotPublic], tags=["robots"], responses=AUTH_ERRORS)
def robots(user: RobotReader, store: StoreDep) -> list[dict]:
    """Robots the store knows (registered when a session first runs on them)."""
    return store.list_robots()


@router.get("/audit", response_model=list[AuditPublic], tags=["users"], responses=AUTH_ERRORS)
def audit_log(user: AuditReader, store: StoreDep,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0) -> list[dict]:
    """Who read, exported or changed what, newest first (admin)."""
    return store.audit_entries(limit, offset)
