"""The robots a process keeps state for: those the store knows or an identity vouches for.

A Zenoh message names its robot in its key (``talus/robots/{id}/...``), and anybody who
can publish can make one up. Per-robot state (the live hub's 30 s rings, about 8 MB a
robot; the controllers' last states) is therefore made only for a robot that is

- in the store's robots (``store.list_robots()``: registered, or seen in a session), or
- named by a robot or bridge identity of the CA folder (:mod:`server.live.transport.pki`): the
  router lets only that certificate publish for it.

Anything else is counted in ``refused`` and costs nothing. A robot not known at a lookup
is looked up again at most every ``refresh_s``, so one registered while the service runs
is admitted within seconds; one removed from both is forgotten at the next refresh, and
the holders free its state (:meth:`LiveHub.prune <server.dashboard.hub.LiveHub.prune>`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger("talus.roster")

REFRESH_S = 5.0


class Roster:
    """``robot_id in roster``: see the module docstring."""

    def __init__(self, store=None, pki_dir: str | Path | None = None, *,
                 extra: tuple[str, ...] = (), refresh_s: float = REFRESH_S,
                 clock: Callable[[], float] = time.monotonic):
        self.store = store
        self.pki_dir = Path(pki_dir) if pki_dir is not None else None
        self.extra = frozenset(extra)
        self.refresh_s = float(refresh_s)
        self.clock = clock
        self.refused = 0
        self._lock = threading.Lock()
        self._known: frozenset[str] = frozenset()
        self._at = -float("inf")
        self.refresh()

    def refresh(self) -> frozenset[str]:
        known = set(self.extra)
        if self.store is not None:
            try:
                known.update(r["id"] for r in self.store.list_robots())
            except Exception as exc:  # noqa: BLE001 - keep the last list
                log.warning("robots from the store: %r", exc)
                known.update(self._known)
        if self.pki_dir is not None:
            from server.live.transport import pki
            try:
                known.update(i.name for i in pki.identities(self.pki_dir)
                             if i.kind in pki.ROBOT_KINDS)
            except pki.PkiError as exc:
                log.warning("robots from the identities: %s", exc)
        with self._lock:
            self._known = frozenset(known)
            self._at = self.clock()
        return self._known

    def robots(self) -> frozenset[str]:
        return self._known

    def __contains__(self, robot_id: object) -> bool:
        if robot_id in self._known:
            return True
        if self.clock() - self._at >= self.refresh_s and robot_id in self.refresh():
            return True
        self.refused += 1
        return False
