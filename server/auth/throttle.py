"""The login throttle: slow a guesser, never lock a real user out, no CAPTCHA.

Counters live in the store (:mod:`sessions.audit`, shared by every API process). A login
is refused unchecked (429 with ``Retry-After``, audited ``login-refused``) while a key
that applies to it is locked; every failure is audited (``login-failed``).

- **per (user, address)**, ``pair:{username}|{address}``: from the
  ``login_user_threshold``-th failure on, that username is refused *from that address*
  for ``login_base_delay_s * 2**(n - threshold)`` s (at most ``login_max_delay_s``). The
  same user from another address (the real user at their workstation) is not affected.
- **per account, over every address**, ``acct:{username}``: from the
  ``login_account_threshold``-th failure on, the same doubling, so a guesser spreading
  guesses over many addresses (a botnet, a cloud) is slowed too. It does not apply from an
  address the account has logged in from before (``known:{username}|{address}``, kept
  ``login_known_address_days``): the real user at their usual workstation or clinic NAT
  keeps logging in while their account is being guessed at from elsewhere (the "device
  cookie" idea of OWASP's authentication cheat sheet, keyed by address so that no cookie
  is needed).
- **per address**, ``ip:{address}``: a budget of ``login_ip_threshold`` failures over all
  usernames. Spending it does not refuse the address (a clinic's NAT or proxy carries many
  real users, whom one guesser behind it must not lock out); it makes the address's pairs
  strict: from then on a username is slowed from that address after its *first* failure.
  A guesser rotating usernames gets one guess per name and then the doubling per name;
  every other user behind the address still logs in with the right password.

A success clears the pair's counter and marks the address known for the account. The
address is the peer's, or the one a trusted proxy names (``--forwarded-allow-ips``;
:mod:`server.app` installs uvicorn's proxy-headers middleware only for those proxies),
never a header from anyone else.

``POST /auth/password`` (a wrong *current* password) counts against
``password:{user_id}`` with the pair's rule, so a stolen token cannot be used to guess
the account's password either.
"""

from __future__ import annotations

from datetime import timedelta

from sessions.audit import BackoffPolicy
from sessions.models import utcnow


def keys(username: str, address: str) -> dict[str, str]:
    """The store keys of the pair, the account, the address and the known address."""
    name, addr = username[:64], address[:64]
    return {"pair": f"pair:{name}|{addr}", "account": f"acct:{name}",
            "ip": f"ip:{address[:100]}", "known": f"known:{name}|{addr}"}


def _policy(settings, threshold: int) -> BackoffPolicy:
    return BackoffPolicy(threshold, settings.login_base_delay_s, settings.login_max_delay_s)


def _known(state: dict, key: str, settings) -> bool:
    row = state.get(key)
    max_age = timedelta(days=settings.login_known_address_days)
    return row is not None and utcnow() - row["last_at"] <= max_age


def refused_for_s(store, settings, username: str, address: str) -> float:
    """Seconds this login must wait (0: go ahead and check the password)."""
    k = keys(username, address)
    state = store.login_state(list(k.values()))
    applied = [k["pair"]] if _known(state, k["known"], settings) else [k["pair"], k["account"]]
    return store.login_locked_for_s(applied)


def failed(store, settings, username: str, address: str) -> None:
    k = keys(username, address)
    ip_row = store.login_state([k["ip"]]).get(k["ip"])
    forget = timedelta(seconds=BackoffPolicy.forget_after_s)
    spent = (ip_row is not None and ip_row["count"] >= settings.login_ip_threshold
             and utcnow() - ip_row["last_at"] <= forget)
    pair = _policy(settings, 1 if spent else settings.login_user_threshold)
    # the address's own row only counts (its lock is never consulted)
    store.login_failed([(k["pair"], pair),
                        (k["account"], _policy(settings, settings.login_account_threshold)),
                        (k["ip"], _policy(settings, settings.login_ip_threshold))])


def succeeded(store, username: str, address: str) -> None:
    k = keys(username, address)
    store.login_succeeded([k["pair"]], known=k["known"])


def password_key(user_id: int) -> str:
    return f"password:{user_id}"


def password_refused_for_s(store, user_id: int) -> float:
    return store.login_locked_for_s([password_key(user_id)])


def password_failed(store, settings, user_id: int) -> None:
    store.login_failed([(password_key(user_id), _policy(settings,
                                                        settings.login_user_threshold))])


def password_succeeded(store, user_id: int) -> None:
    store.login_succeeded([password_key(user_id)])
