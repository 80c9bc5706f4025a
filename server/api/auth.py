"""Health, login (OAuth2 password form -> bearer JWT), the current user, robots, audit."""

from __future__ import annotations

import time
from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.security import OAuth2PasswordRequestForm
from pydantic import BeforeValidator

from server import deps
from server.api.paging import (
    DEFAULT_LIMIT,
    PAGE_HEADERS,
    PAGED,
    Limit,
    Offset,
    page_of,
    set_page_headers,
)
from server.api.schemas import (
    AuditPublic,
    Health,
    Logout,
    Message,
    PasswordChange,
    RobotPublic,
    Token,
    UserPublic,
)
from server.auth import security, throttle
from server.auth.passwords import PasswordPolicyError, check_password
from server.deps import AnyUser, AuditReader, RobotReader, SettingsDep, StoreDep
from server.http.contract import rfc3339
from sessions.errors import NotFound, StoreInputError
from sessions.store.base import NAME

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

    Repeated failures slow that username from that address and, over every address, the
    account (but from an address it logged in from before); many failures from one
    address make its usernames slow after one failure (:mod:`server.auth.throttle`). A slowed
    login is answered 429 with Retry-After, unchecked."""
    ip = request.client.host if request.client else "unknown"
    # A name no account can have (a control character, a NUL that PostgreSQL refuses in
    # text) is a failed login like any other: throttled and audited under its escaped
    # form, never looked up.
    valid = NAME.fullmatch(form.username) is not None
    username = form.username if valid else ascii(form.username)[1:-1]
    name = username[:64]
    wait = throttle.refused_for_s(store, settings, username, ip)
    if wait:
        store.audit(None, "login-refused", f"user:{name}", {"ip": ip, "retry_after_s": wait})
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            detail=f"too many failed logins: retry in {int(wait)} s",
                            headers={"Retry-After": str(int(wait))})
    found = store.user_credentials(form.username) if valid else None
    ok = security.verify_password(found[1] if found else None, form.password)
    if not ok or found is None or found[0]["disabled"]:
        throttle.failed(store, settings, username, ip)
        store.audit(None, "login-failed", f"user:{name}", {"ip": ip})
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="wrong username or password, or the account is disabled",
                            headers={"WWW-Authenticate": "Bearer"})
    user, password_hash = found
    throttle.succeeded(store, form.username, ip)
    if security.needs_rehash(password_hash):
        store.set_password_hash(user["id"], security.hash_password(form.password))
    store.audit(deps.CurrentUser(user["id"], user["username"], user["role"]), "login",
                f"user:{user['id']}", {"ip": ip})
    ttl = int(settings.token_expire_minutes * 60)
    return Token(access_token=security.create_token(settings, user["id"], user["role"],
                                                    version=user.get("token_version", 0)),
                 token_type="bearer", expires_in=ttl)


@router.post("/auth/logout", status_code=status.HTTP_204_NO_CONTENT, tags=["auth"],
             responses=AUTH_ERRORS)
def logout(body: Logout, user: AnyUser, store: StoreDep, settings: SettingsDep) -> Response:
    """Log out: revoke ``body.token`` (as RFC 7009: the token to end, which may be the
    one of this request) and with it every token of its account issued so far. Only your
    own tokens (an admin: anyone's); a token that is not valid, or not yours, changes
    nothing (204 all the same, so nothing is learnt about it)."""
    try:
        claims = security.decode_token(settings, body.token)
        owner = store.get_user(int(claims["sub"]))
    except (security.TokenError, NotFound):
        return Response(status_code=status.HTTP_204_NO_CONTENT)
    if (owner["id"] == user.id or user.role == "admin") and security.token_current(claims,
                                                                                   owner):
        store.revoke_tokens(owner["id"], by=user, reason="logout")
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/auth/refresh", response_model=Token, tags=["auth"], responses=AUTH_ERRORS)
def refresh(user: AnyUser, store: StoreDep, settings: SettingsDep,
            token: Annotated[str | None, Depends(deps.oauth2_scheme)]) -> Token:
    """A new token for the bearer of a valid one (not expired, not revoked, the account
    enabled), with the account's current role: a long export or a script refreshes before
    its token expires instead of sending the password again. Up to ``session_max_hours``
    (default 12) after the password login that began the chain; then 401, log in again.
    A logout or a password change revokes the whole chain. Audited (``refresh``)."""
    try:
        claims = security.decode_token(settings, token or "")   # AnyUser checked it
    except security.TokenError:     # the dashboard's cookie: its page logs in again
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="send the token to refresh as Authorization: Bearer",
                            headers={"WWW-Authenticate": "Bearer"}) from None
    began = claims.get("auth_time", claims["iat"])
    if not isinstance(began, int) or time.time() - began > settings.session_max_hours * 3600:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail=f"this login is over {settings.session_max_hours:g} h old: "
                                   "log in again with the password",
                            headers={"WWW-Authenticate": "Bearer"})
    account = store.get_user(user.id)
    store.audit(user, "refresh", f"user:{user.id}", {"login_age_s": int(time.time() - began)})
    return Token(access_token=security.create_token(
        settings, user.id, account["role"], version=account.get("token_version", 0),
        auth_time=began), token_type="bearer", expires_in=int(settings.token_expire_minutes * 60))


@router.post("/auth/password", response_model=Token, tags=["auth"],
             responses={**AUTH_ERRORS, 429: {"model": Message}})
def change_password(body: PasswordChange, user: AnyUser, store: StoreDep,
                    settings: SettingsDep) -> Token:
    """Change your password (the current one is checked; the new one must pass the
    policy of :mod:`server.auth.passwords`). Every older token is revoked; the answer is a
    new token. Wrong current passwords are throttled like logins (429 with Retry-After,
    unchecked), so a token cannot be used to guess the password."""
    wait = throttle.password_refused_for_s(store, user.id)
    if wait:
        store.audit(user, "password-refused", f"user:{user.id}", {"retry_after_s": wait})
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            detail=f"too many wrong passwords: retry in {int(wait)} s",
                            headers={"Retry-After": str(int(wait))})
    found = store.user_credentials(user.username)
    if found is None or not security.verify_password(found[1], body.current_password):
        throttle.password_failed(store, settings, user.id)
        store.audit(user, "password-refused", f"user:{user.id}")
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            detail="the current password is wrong: nothing was changed")
    throttle.password_succeeded(store, user.id)
    try:
        check_password(body.new_password, user.username)
    except PasswordPolicyError as exc:
        raise StoreInputError(str(exc), field="new_password") from None
    version = store.change_password(user.id, security.hash_password(body.new_password), by=user)
    ttl = int(settings.token_expire_minutes * 60)
    return Token(access_token=security.create_token(settings, user.id, user.role,
                                                    version=version),
                 token_type="bearer", expires_in=ttl)


@router.get("/auth/me", response_model=UserPublic, tags=["auth"], responses=AUTH_ERRORS)
def me(user: AnyUser, store: StoreDep) -> dict:
    """The account behind the token."""
    out = store.get_user(user.id)
    store.audit(user, "read", f"user:{user.id}")
    return out


@router.get("/robots", response_model=list[RobotPublic], tags=["robots"],
            responses={**AUTH_ERRORS, **PAGED})
def robots(user: RobotReader, store: StoreDep, request: Request, response: Response,
           limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    """Robots the store knows (registered when a session first runs on them)."""
    return page_of(request, response, store.list_robots(), limit, offset)


@router.get("/audit", response_model=list[AuditPublic], tags=["users"],
            responses={**AUTH_ERRORS, 200: {"content": {"application/json": {},
                                                        "text/csv": {}},
                                            "headers": PAGE_HEADERS}})
def audit_log(user: AuditReader, store: StoreDep, request: Request, response: Response,
              limit: Annotated[int, Query(ge=1, le=100_000, description=(
                  "rows per page (default 100, at most 1000 as JSON, 100 000 as CSV); "
                  "X-Total-Count and Link tell the rest"))] = 100,
              offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
              username: Annotated[str | None, Query(max_length=64)] = None,
              action: Annotated[str | None, Query(max_length=32)] = None,
              subject_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
              since: Annotated[datetime, BeforeValidator(rfc3339)] | None = None,
              until: Annotated[datetime, BeforeValidator(rfc3339)] | None = None,
              format: Literal["json", "csv"] = "json"):
    """Who read, exported or changed what, newest first (admin): filter by user name,
    action, subject (its own rows and its sessions') and time (``since <= at <= until``);
    ``format=csv`` downloads the rows. At most 1000 rows as JSON, 100 000 as CSV."""
    if format == "json":
        limit = min(limit, 1000)
    filters = {"username": username, "action": action, "subject_id": subject_id,
               "since": since, "until": until}
    out = store.audit_entries(limit, offset, **filters)
    set_page_headers(request, response, store.audit_count(**filters), limit, offset)
    store.audit(user, "read" if format == "json" else "export", "audit",
                {"count": len(out), "offset": offset,
                 **{k: str(v) for k, v in filters.items() if v is not None}})
    if format == "json":
        return out
    from sessions import exports
    return Response(exports.audit_csv(out), media_type="text/csv", headers={
        "Content-Disposition": 'attachment; filename="talus-audit.csv"'})
