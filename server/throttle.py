"""The login throttle (issue 15, finding 2): slow a guesser, never lock the real user out.

Two counters in the store (:mod:`sessions.audit`, shared by every API process):

- **per (user, address)**, ``pair:{username}|{address}``: from the
  ``login_user_threshold``-th failure on, that username is refused *from that address*
  for ``login_base_delay_s * 2**(n - threshold)`` s (at most ``login_max_delay_s``). A
  guesser on one address is slowed exponentially; the same user from another address
  (the real user at their workstation) is not affected.
- **per address**, ``ip:{address}``: a budget of ``login_ip_threshold`` failures over all
  usernames, after which the address is refused for every username (the same doubling),
  so rotating usernames from one address does not escape the backoff.

A refused login is answered 429 with ``Retry-After`` without checking the password, and
audited (``login-refused``), like every failure (``login-failed``). A success clears the
pair's counter. The address is the peer's, or the one a trusted proxy names
(``--forwarded-allow-ips``; :mod:`server.app` installs uvicorn's proxy-headers middleware
only for those proxies), never a header from anyone else.
"""

from __future__ import annotations

from sessions.audit import BackoffPolicy


def keys(username: str, address: str) -> tuple[str, str]:
    """The store keys of the (user, address) pair and of the address."""
    return f"pair:{username[:64]}|{address[:64]}", f"ip:{address[:100]}"


def policies(settings) -> tuple[BackoffPolicy, BackoffPolicy]:
    pair = BackoffPolicy(settings.login_user_threshold, settings.login_base_delay_s,
                         settings.login_max_delay_s)
    addr = BackoffPolicy(settings.login_ip_threshold, settings.login_base_delay_s,
                         settings.login_max_delay_s)
    return pair, addr


def refused_for_s(store, username: str, address: str) -> float:
    """Seconds this login must wait (0: go ahead and check the password)."""
    return store.login_locked_for_s(list(keys(username, address)))


def failed(store, settings, username: str, address: str) -> None:
    pair_key, ip_key = keys(username, address)
    pair, addr = policies(settings)
    store.login_failed([(pair_key, pair), (ip_key, addr)])


def succeeded(store, username: str, address: str) -> None:
    store.login_succeeded([keys(username, address)[0]])
