"""Nothing left live by accident: a live session whose robot no worker estimates for more
than :data:`AFTER_S` (2 s) is marked ``interrupted`` (reason ``no estimating worker``).

Any process with the store and Zenoh runs an :class:`EstimationWatch`: ``talus serve``
(the API process) and every worker, so whichever notices first marks it (marking twice is
harmless: only a ``live`` session changes). A robot counts as estimated while a live worker
(a token in ``talus/workers/*``, :class:`server.live.failover.membership.Membership`) publishes its
status on ``talus/robots/{id}/status`` (about once a second)::

    covered_until(robot) = t_last_status + STALE_S          (a worker that hangs)
                         = min(that, t_worker_left)          (its token went: crash, SIGKILL)
    interrupted when      now - covered_until > AFTER_S

A session no worker has reported on since the watch started is covered from then (plus
``STALE_S``); a session whose robot the watch has never seen (no token, no status) is left
alone: it waits for its robot. The worker that takes the robot over sets the session ``live`` again
(:mod:`server.live.store_link`, ``store.resumable_session``). ``on_notice(robot_id, text)``
tells the live page what happened.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable

from server.live.failover.membership import Membership

log = logging.getLogger("talus.watch")

AFTER_S = 2.0
#: A worker's robot status older than this no longer counts (1 s period, with margin).
STALE_S = 2.5
POLL_S = 0.5


class EstimationWatch:
    """See the module docstring. :meth:`check` is the pure step; :meth:`start` a thread."""

    def __init__(self, store, membership: Membership, *, after_s: float = AFTER_S,
                 stale_s: float = STALE_S, poll_s: float = POLL_S,
                 on_notice: Callable[[str, str], None] | None = None):
        from sessions.store.handover import NO_WORKER_REASON
        self.reason = NO_WORKER_REASON
        self.store = store
        self.membership = membership
        self.after_s = float(after_s)
        self.stale_s = float(stale_s)
        self.poll_s = float(poll_s)
        self.on_notice = on_notice
        self.last: dict[str, tuple[float, str]] = {}     # robot -> (t, worker id)
        self.first_seen: dict[int, float] = {}           # session id -> t
        self.marked: dict[str, int] = {}                 # robot -> session we interrupted
        self.alive: set[str] = set()                     # robots with a liveliness token
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subs: list = []

    # -- inputs -------------------------------------------------------------------------
    def on_status(self, robot_id: str, payload: bytes, now: float | None = None) -> None:
        try:
            body = json.loads(payload)
        except ValueError:
            return
        wid = body.get("worker_id") if isinstance(body, dict) else None
        if not isinstance(wid, str):
            return
        now = time.monotonic() if now is None else now
        with self._lock:
            self.last[robot_id] = (now, wid)
            sid = self.marked.pop(robot_id, None)
        if sid is not None and self.on_notice is not None:
            self.on_notice(robot_id, f"estimation back (worker {wid}); session {sid} "
                                     "goes live again")

    def covered_until(self, robot_id: str, since: float) -> float:
        with self._lock:
            t, wid = self.last.get(robot_id, (None, None))
        if t is None:
            return since + self.stale_s
        until = t + self.stale_s
        if wid not in self.membership.workers:
            until = min(until, self.membership.left_at.get(wid, t))
        return until

    # -- the step ---------------------------------------------------------------------------
    def check(self, now: float | None = None) -> list[int]:
        """Mark the live sessions no worker has estimated for ``after_s``; their ids."""
        now = time.monotonic() if now is None else now
        live = self.store.list_sessions(status="live", limit=1000)
        ids = {s["id"] for s in live}
        for sid in list(self.first_seen):
            if sid not in ids:
                del self.first_seen[sid]
        out = []
        for s in live:
            since = self.first_seen.setdefault(s["id"], now)
            if s["robot_id"] not in self.alive and s["robot_id"] not in self.last:
                continue
            until = self.covered_until(s["robot_id"], since)
            if now - until <= self.after_s:
                continue
            self.store.mark_interrupted(s["id"], None, reason=self.reason)
            out.append(s["id"])
            with self._lock:
                self.marked[s["robot_id"]] = s["id"]
            msg = (f"no estimating worker for {now - until:.1f} s: session {s['id']} "
                   "interrupted")
            log.warning("robot %s: %s", s["robot_id"], msg)
            if self.on_notice is not None:
                self.on_notice(s["robot_id"], msg)
        return out

    # -- on Zenoh, in a thread ------------------------------------------------------------
    def attach(self, session) -> EstimationWatch:
        def on_sample(sample) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) == 4:
                self.on_status(parts[2], sample.payload.to_bytes())
        self._subs.append(session.declare_subscriber("talus/robots/*/status", on_sample))
        import zenoh
        put = zenoh.SampleKind.PUT

        def on_alive(sample) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) == 4:
                (self.alive.add if sample.kind == put else self.alive.discard)(parts[2])
        self._subs.append(session.liveliness().declare_subscriber("talus/robots/*/alive",
                                                                  on_alive, history=True))
        return self

    def start(self) -> EstimationWatch:
        self._thread = threading.Thread(target=self._run, name="talus-watch", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        errors = 0
        while not self._stop.wait(self.poll_s):
            try:
                self.check()
            except Exception as exc:   # the store away: try again, say so now and then
                errors += 1
                if errors in (1, 10) or errors % 100 == 0:
                    log.error("estimation watch: %r (%d errors)", exc, errors)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []
