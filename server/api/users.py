"""User accounts (admin only): list, create, disable, enable, change the role, reset the
password. Nobody changes their own role or disables themselves here, and the last enabled
admin keeps the role (409), so an admin cannot lock the clinic out."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status

from server.api.paging import DEFAULT_LIMIT, PAGED, Limit, Offset, page_of
from server.api.schemas import (
    LOGIN_RESPONSES,
    Message,
    PasswordReset,
    RowId,
    UserCreate,
    UserPublic,
    UserRoleUpdate,
)
from server.auth import security
from server.auth.passwords import PasswordPolicyError, check_password
from server.deps import StoreDep, UserAdmin
from sessions.errors import StoreInputError

router = APIRouter(prefix="/users", tags=["users"], responses=LOGIN_RESPONSES)
UserId = RowId


@router.get("", response_model=list[UserPublic], responses=PAGED)
def list_users(user: UserAdmin, store: StoreDep, request: Request, response: Response,
               limit: Limit = DEFAULT_LIMIT, offset: Offset = 0) -> list[dict]:
    out = page_of(request, response, store.list_users(), limit, offset)
    store.audit(user, "read", "users", {"count": len(out)})
    return out


@router.post("", response_model=UserPublic, status_code=status.HTTP_201_CREATED,
             responses={409: {"model": Message}})
def create_user(body: UserCreate, user: UserAdmin, store: StoreDep) -> dict:
    """A new account; the password must pass :mod:`server.auth.passwords` (NIST SP 800-63B)."""
    try:
        check_password(body.password, body.username)
    except PasswordPolicyError as exc:
        raise StoreInputError(str(exc), field="password") from None
    created = store.create_user(body.username, security.hash_password(body.password), body.role)
    store.audit(user, "create", f"user:{created['id']}", {"role": body.role})
    return created


@router.post("/{user_id}/disable", response_model=UserPublic,
             responses={404: {"model": Message}, 409: {"model": Message}})
def disable_user(user_id: UserId, user: UserAdmin, store: StoreDep) -> dict:
    """Disable an account: its tokens stop working at once. You cannot disable yourself."""
    if user_id == user.id:
        from sessions.errors import Conflict
        raise Conflict("you cannot disable your own account")
    return store.set_user_disabled(user_id, True, by=user)


@router.post("/{user_id}/enable", response_model=UserPublic, responses={404: {"model": Message}})
def enable_user(user_id: UserId, user: UserAdmin, store: StoreDep) -> dict:
    return store.set_user_disabled(user_id, False, by=user)


@router.patch("/{user_id}", response_model=UserPublic,
              responses={404: {"model": Message}, 409: {"model": Message}})
def change_role(user_id: UserId, body: UserRoleUpdate, user: UserAdmin, store: StoreDep) -> dict:
    """Change an account's role; it applies to the account's next request."""
    if user_id == user.id:
        from sessions.errors import Conflict
        raise Conflict("you cannot change your own role")
    return store.set_user_role(user_id, body.role, by=user)


@router.post("/{user_id}/password", response_model=UserPublic,
             responses={404: {"model": Message}, 409: {"model": Message}})
def reset_password(user_id: UserId, body: PasswordReset, user: UserAdmin,
                   store: StoreDep) -> dict:
    """Set a new password (tell it to the user by another channel); it must pass the
    policy of :mod:`server.auth.passwords`, and the user's older tokens stop working. Not your
    own (409): that is ``POST /auth/password``, which asks for the current one (so
    that a stolen admin token cannot set a new admin password)."""
    if user_id == user.id:
        from sessions.errors import Conflict
        raise Conflict("change your own password with POST /api/v1/auth/password")
    target = store.get_user(user_id)
    try:
        check_password(body.password, target["username"])
    except PasswordPolicyError as exc:
        raise StoreInputError(str(exc), field="password") from None
    store.change_password(user_id, security.hash_password(body.password), by=user)
    return store.get_user(user_id)
