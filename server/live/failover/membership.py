"""Workers share the robots by membership on Zenoh: one live worker per robot, handovers.

Each worker declares the liveliness token ``talus/workers/{worker_id}``; every worker (and
any observer, e.g. :mod:`server.live.failover.watch`) subscribes to ``talus/workers/*``
with history, so all see the same set of live workers. A robot belongs to the worker of highest
rendezvous score (highest random weight hashing)::

    owner(robot) = argmax_w  H(w + "/" + robot)        H = first 8 bytes of BLAKE2b

Every worker computes the same owner from the same set, with no coordinator. When a worker
joins, only the robots it now wins move to it (about 1/N of them); when one leaves, only its
robots move, each to its second-highest worker.

Handover (:class:`Sharing`, run by the worker's processing thread):

- frames of robots a worker does not own are kept in a ring of the last :data:`RING_S`
  seconds (no decoding: only the bytes and the arrival time), so a robot it gains can be
  continued from the last sample its previous owner handled;
- the **loser** (still alive: a worker joined) stops at the frame boundary where its view
  changed, flushes the robot's recording, and publishes on
  ``talus/workers/{worker_id}/released`` the robot's last handled seq;
- the **gainer** holds the robot's frames until it knows where to start: the loser's
  release (it waits at most :data:`RELEASE_WAIT_S`), or, when the previous owner is gone
  (its token disappeared: crash, SIGKILL), the last seq of the session stored in the
  database. It then replays the ring from there: frames the previous owner handled only
  warm the estimator; the others are estimated and recorded. Estimates are published for
  the frames after the release seq (graceful) or for frames that arrived after the
  previous owner's token went (a crash: what it may already have published is not
  published twice). The session gets a ``handover`` event with the seqs and the gap.

Long because the membership and the worker's side of it (routing, rings, handover) share one
lock and one set of states, and are read best side by side.

Split brain (a partition where two workers cannot see each other but both see a robot):
each side owns the robot and both estimate it until the partition heals; then the sets
agree again and the loser releases it as above. See docs/deployment.md.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from estimation.model import SAMPLE_TIME_S
from server.live import wire

log = logging.getLogger("talus.worker.membership")

WORKER_TOKEN_KEY = "talus/workers/{worker_id}"
ALL_WORKER_TOKENS = "talus/workers/*"
RELEASED_KEY = "talus/workers/{worker_id}/released"
ALL_RELEASED = "talus/workers/*/released"
#: Seconds of frames kept per robot a worker does not own (to continue it on a handover).
RING_S = 3.0
#: ... and at most this much sample time, whatever the arrival times (a robot's publisher
#: cache recovered by a new worker's subscriber arrives in one burst: keep it whole).
RING_MAX_S = 40.0
#: How long a gainer waits for the release of a previous owner that is still alive.
RELEASE_WAIT_S = 0.5
#: How long the initial liveliness query may take before a worker takes robots anyway.
JOIN_QUERY_S = 1.0
#: After the query, joins are gathered this long before a worker takes robots, so workers
#: started together agree on the set before any of them takes a robot.
JOIN_SETTLE_S = 0.3
_HEADER = struct.Struct("<BBHIQ")   # version, kind, count, flags, first_seq (wire.py)


def score(worker_id: str, robot_id: str) -> int:
    """The rendezvous weight of ``robot_id`` on ``worker_id`` (same in every process)."""
    digest = hashlib.blake2b(f"{worker_id}/{robot_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(robot_id: str, workers: Iterable[str]) -> str | None:
    """The worker of highest :func:`score` for ``robot_id`` (ties by id), None if none."""
    best, best_key = None, None
    for w in workers:
        k = (score(w, robot_id), w)
        if best_key is None or k > best_key:
            best, best_key = w, k
    return best


def frame_seqs(payload: bytes) -> tuple[int, int]:
    """``(first_seq, end_seq)`` of a binary frame from its header (no checks: see wire)."""
    if len(payload) < _HEADER.size:
        return -1, -1
    _, _, count, _, first = _HEADER.unpack_from(payload)
    return first, first + count


class Membership:
    """The set of live workers as this process sees it (thread-safe).

    ``worker_id`` None: an observer, which declares no token. ``on_change(old, new)`` is
    called with the lock held, from Zenoh's thread, each time the set changes (and once
    when the initial query has answered: ``ready`` turns True).
    """

    def __init__(self, worker_id: str | None = None,
                 on_change: Callable[[frozenset, frozenset], None] | None = None):
        self.worker_id = worker_id
        self.on_change = on_change
        self.lock = threading.RLock()
        self.workers: frozenset[str] = frozenset([worker_id] if worker_id else [])
        self.ready = False
        self.leaving = False            # a worker stopping: owns nothing any more
        self.left_at: dict[str, float] = {}    # worker id -> monotonic time it left
        self._cache: dict[str, str | None] = {}
        self._keep: list = []

    def owner(self, robot_id: str) -> str | None:
        o = self._cache.get(robot_id, "")
        if o == "":
            o = owner(robot_id, self.workers)
            if len(self._cache) < 100_000:
                self._cache[robot_id] = o
        return o

    def owns(self, robot_id: str) -> bool:
        return (self.ready and not self.leaving and self.worker_id is not None
                and self.owner(robot_id) == self.worker_id)

    def _set(self, workers: frozenset, ready: bool | None = None) -> None:
        with self.lock:
            if self.worker_id:
                workers = workers | {self.worker_id}
            became_ready = ready and not self.ready
            if workers == self.workers and not became_ready:
                return
            old = self.workers if self.ready else frozenset()
            now = time.monotonic()
            for w in self.workers - workers:
                self.left_at[w] = now
            self.workers = frozenset(workers)
            self._cache = {}
            if ready:
                self.ready = True
            if self.ready and self.on_change is not None:
                self.on_change(old, self.workers)

    def join(self, worker_id: str) -> None:
        self._set(self.workers | {worker_id})

    def leave(self, worker_id: str) -> None:
        if worker_id != self.worker_id:
            self._set(self.workers - {worker_id})

    # -- on Zenoh ------------------------------------------------------------------------
    def attach(self, session) -> Membership:
        """Declare our token, follow ``talus/workers/*``, and query the current set."""
        import zenoh
        put = zenoh.SampleKind.PUT
        ll = session.liveliness()
        if self.worker_id:
            self._keep.append(ll.declare_token(WORKER_TOKEN_KEY.format(worker_id=self.worker_id)))

        def on_token(sample) -> None:
            wid = _worker_of(str(sample.key_expr))
            if wid is None:
                return
            if sample.kind == put:
                self.join(wid)
            else:
                self.leave(wid)
        self._keep.append(ll.declare_subscriber(ALL_WORKER_TOKENS, on_token, history=True))
        seen = set()
        try:
            for reply in ll.get(ALL_WORKER_TOKENS, timeout=JOIN_QUERY_S):
                ok = getattr(reply, "ok", None)
                wid = _worker_of(str(ok.key_expr)) if ok is not None else None
                if wid:
                    seen.add(wid)
        except Exception as exc:  # noqa: BLE001 - a failed query: the subscriber still works
            log.warning("liveliness query of %s failed: %r", ALL_WORKER_TOKENS, exc)
        if self.worker_id:
            time.sleep(JOIN_SETTLE_S)
        self._set(self.workers | seen, ready=True)
        log.info("workers: %s", ", ".join(sorted(self.workers)) or "none")
        return self

    def close(self) -> None:
        for item in reversed(self._keep):
            try:
                item.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._keep = []


def _worker_of(key: str) -> str | None:
    parts = key.split("/")
    return parts[2] if len(parts) == 3 and parts[:2] == ["talus", "workers"] else None


# -- the worker's side ---------------------------------------------------------------------

@dataclass
class Handover:
    """A robot this worker has just gained, held until it knows where to start."""

    previous: str | None            # the previous owner, if any
    previous_alive: bool            # still in the set: wait for its release
    t_flip: float                   # monotonic time our view changed
    deadline: float                 # stop waiting for the release
    frames: list = field(default_factory=list)   # (payload, t_rx) from the ring
    release: dict | None = None     # the previous owner's release message
    looked_up: bool = False         # the store has answered (or there is no store)
    stored: tuple[int, float] | None = None      # (last seq, its record time) in the store


class Sharing:
    """A worker's membership glue: routes frames (own / ring), gains and loses robots.

    Zenoh callbacks call :meth:`on_samples`, :meth:`on_alive`, :meth:`on_released`; the
    membership calls :meth:`on_members`. They queue items for the worker's processing
    thread, which calls :meth:`apply`, :meth:`released`, :meth:`taken` and :meth:`tick`.
    """

    def __init__(self, worker, membership: Membership, *, members_tag: int,
                 released_tag: int, ring_s: float = RING_S,
                 release_wait_s: float = RELEASE_WAIT_S):
        self.worker = worker
        self.membership = membership
        self.lock = membership.lock
        self.members_tag = members_tag
        self.released_tag = released_tag
        self.ring_s = float(ring_s)
        self.ring_samples = int(round(RING_MAX_S / SAMPLE_TIME_S))
        self.release_wait_s = float(release_wait_s)
        self.rings: dict[str, deque] = {}       # key -> deque[(payload, t_rx)]
        self.alive: dict[str, bool] = {}        # robot id -> liveliness
        self.releases: dict[str, tuple[dict, float]] = {}   # robot id -> (message, t)
        self.handovers = 0
        self._rid: dict[str, str | None] = {}
        self._owned: dict[str, bool] = {}   # keys found ours (owns_key); new at each change
        self._pub_released = None
        membership.on_change = self.on_members

    def robot_of(self, key: str) -> str | None:
        rid = self._rid.get(key, "")
        if rid == "":
            try:
                rid = wire.robot_id_from_key(key)
            except wire.FrameError:
                rid = None
            if len(self._rid) < 100_000:
                self._rid[key] = rid
        return rid

    def owns_key(self, key: str) -> bool:
        """True if ``key``'s robot was found ours under the set in force (lock-free: the dict
        is replaced at every change, as if read under the lock); False: ask :meth:`on_samples`."""
        return self._owned.get(key, False)

    def subscribe(self, transport) -> None:
        self._pub_released = transport.publisher(
            RELEASED_KEY.format(worker_id=self.worker.worker_id), priority="high")
        transport.subscribe(ALL_RELEASED, self.on_released)

    # -- Zenoh threads ---------------------------------------------------------------------
    def on_samples(self, key: str, payload: bytes, t_rx: float, put: Callable) -> None:
        rid = self.robot_of(key)
        with self.lock:
            if rid is None or self.membership.owns(rid):
                self._owned[key] = rid is not None
                put(t_rx)
                return
            ring = self.rings.get(key)
            if ring is None:
                if len(self.rings) >= 4 * self.worker.max_robots:
                    return
                ring = self.rings[key] = deque()
            ring.append((payload, t_rx))
            # by arrival time (a burst of recovered history, delivered at once, stays whole
            # until newer frames push it out), and at most RING_MAX_S of samples
            end = frame_seqs(payload)[1]
            while ring and (t_rx - ring[0][1] > self.ring_s
                            or end - frame_seqs(ring[0][0])[0] > self.ring_samples):
                ring.popleft()

    def on_alive(self, key: str, alive: bool, put: Callable) -> None:
        rid = self.robot_of(key)
        with self.lock:
            if rid is not None:
                self.alive[rid] = alive
            if rid is None or self.membership.owns(rid):
                put()

    def on_released(self, key: str, payload: bytes) -> None:
        try:
            msg = json.loads(payload)
        except ValueError:
            return
        if isinstance(msg, dict) and isinstance(msg.get("robot_id"), str):
            try:
                self.worker._q.put((self.released_tag, msg["robot_id"], msg, time.monotonic()))
            except Exception:  # noqa: BLE001 - our own release echoed while shutting down
                pass

    def on_members(self, old: frozenset, new: frozenset) -> None:
        """Called with the lock held: frames queued before this item are ours under
        ``old``, frames after it under ``new`` (the routing above reads the same lock)."""
        self._owned = {}
        self.worker._q.put((self.members_tag, old, new, time.monotonic()))

    # -- the processing thread -------------------------------------------------------------
    def apply(self, old: frozenset, new: frozenset, now: float) -> None:
        """Drop the robots we lost, hold the robots we gained (see the module docstring)."""
        w = self.worker
        me = w.worker_id
        log.info("workers now %s (were %s)", ", ".join(sorted(new)),
                 ", ".join(sorted(old)) or "none")
        if self.membership.leaving:
            return
        for rid in list(w.robots):
            if owner(rid, new) != me:
                self._lose(rid, owner(rid, new), now)
        with self.lock:
            keys = list(self.rings)
            # a robot that is alive but silent has no ring: it is gained all the same
            keys += [wire.key(wire.SAMPLES_KEY, r) for r, up in self.alive.items() if up]
        for key in dict.fromkeys(keys):
            rid = self.robot_of(key)
            if rid is None or rid in w.robots or owner(rid, new) != me:
                continue
            prev = owner(rid, old) if old else owner(rid, new - {me})
            self._gain(key, rid, prev, prev in new and prev != me, now)

    def leave_all(self) -> None:
        """A graceful stop (processing thread): hand every robot to its next owner before
        the token goes, so they continue from our last seq with nothing missing."""
        with self.lock:
            self.membership.leaving = True
            self._owned = {}
            rest = self.membership.workers - {self.worker.worker_id}
        now = time.monotonic()
        for rid in list(self.worker.robots):
            self._lose(rid, owner(rid, rest), now)

    def _lose(self, rid: str, to: str | None, now: float) -> None:
        w = self.worker
        robot = w.robots.pop(rid)
        robot.flush_gone()          # a token that went is the store's news before the release
        for k in [k for k, r in w._by_key.items() if r is robot]:
            del w._by_key[k]
        last_seq = robot.tracker.expected - 1 if robot.tracker.expected is not None else None
        last_t = None if robot.last_t_s is None else robot.last_t_s + robot.record_offset_s
        if last_seq is None and robot.handover is not None and robot.handover.release:
            got = robot.handover.release       # lost again before it started: pass it on
            last_seq, last_t = got.get("last_seq"), got.get("last_record_t_s")
        msg = {"robot_id": rid, "from": w.worker_id, "to": to, "last_seq": last_seq,
               "last_record_t_s": last_t,
               "session_id": robot.session.id if robot.session else None}
        log.info("robot %s: handed to %s after seq %s", rid, to, last_seq)
        for pub in (robot.pub_estimates, robot.pub_alerts, robot.pub_status):
            undeclare = getattr(pub, "undeclare", None)
            if undeclare is not None:
                try:
                    undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
        if w.store_link is not None:
            w.store_link.release(rid, lambda: self._publish_release(msg))
        else:
            self._publish_release(msg)

    def _publish_release(self, msg: dict) -> None:
        if self._pub_released is not None:
            self._pub_released.put(json.dumps(msg, separators=(",", ":")).encode())

    def _gain(self, key: str, rid: str, prev: str | None, prev_alive: bool,
              now: float) -> None:
        from server.live.frames.pipeline import RobotPipeline
        w = self.worker
        if len(w.robots) >= w.max_robots:
            return
        with self.lock:
            ring = self.rings.pop(key, None)
            alive = self.alive.get(rid, False)
        robot = RobotPipeline(rid, w)
        w.robots[rid] = robot
        w._by_key[key] = robot
        ho = Handover(previous=prev, previous_alive=prev_alive, t_flip=now,
                      deadline=now + (self.release_wait_s if prev_alive else 0.0),
                      frames=list(ring or ()), looked_up=w.store_link is None)
        got = self.releases.pop(rid, None)
        if got is not None and got[0].get("from") == prev:
            ho.release = got[0]
        robot.handover = ho
        robot._held = []                 # frames from the queue wait behind the ring's
        robot._hold_until = math.inf
        if alive:
            robot.set_alive(True, now)
        if w.store_link is not None:
            w.store_link.take_over(rid)
        log.info("robot %s: taken over from %s (%s), %d frames in the ring", rid, prev,
                 "alive" if prev_alive else "gone", len(ho.frames))
        self._maybe_start(robot, now)

    def released(self, rid: str, msg: dict, now: float) -> None:
        robot = self.worker.robots.get(rid)
        ho = getattr(robot, "handover", None) if robot is not None else None
        if ho is not None and ho.release is None and msg.get("from") == ho.previous:
            ho.release = msg
            self._maybe_start(robot, now)
        elif msg.get("to") == self.worker.worker_id:
            self.releases[rid] = (msg, now)
        for r, (_, t) in list(self.releases.items()):
            if now - t > 10.0:
                del self.releases[r]

    def taken(self, rid: str, stored: tuple[int, float] | None, now: float) -> None:
        robot = self.worker.robots.get(rid)
        ho = getattr(robot, "handover", None) if robot is not None else None
        if ho is None:
            if robot is not None and robot._held is not None:
                robot.release()
            return
        ho.looked_up, ho.stored = True, stored
        self._maybe_start(robot, now)

    def tick(self, now: float) -> None:
        for robot in list(self.worker.robots.values()):
            ho = getattr(robot, "handover", None)
            if ho is not None and now >= ho.deadline + 1.0 and not ho.looked_up:
                ho.looked_up = True      # the store is slow: go on without it
            if ho is not None:
                self._maybe_start(robot, now)

    def _maybe_start(self, robot, now: float) -> None:
        ho = robot.handover
        if not ho.looked_up or (ho.release is None and now < ho.deadline):
            return
        robot.handover = None
        queued, robot._held = robot._held or [], None
        if ho.release is not None and ho.release.get("last_seq") is not None:
            after = int(ho.release["last_seq"])
            rec_t = ho.release.get("last_record_t_s")
            publish_from = -math.inf
        else:
            after = ho.stored[0] if ho.stored else None
            rec_t = ho.stored[1] if ho.stored else None
            publish_from = ho.t_flip      # the dead owner may have published the rest
        self.replay(robot, ho, ho.frames + queued, after, rec_t, publish_from, now)

    def replay(self, robot, ho: Handover, frames: list, after: int | None,
               rec_t: float | None, publish_from: float, now: float) -> None:
        """Feed the held frames: warm the estimator up to ``after``, then estimate, record
        and (from ``publish_from``) publish; write the ``handover`` event."""
        self.handovers += 1
        first_new = None
        unpublished = 0
        for payload, t_rx in frames:
            first, end = frame_seqs(payload)
            if after is not None and end - 1 <= after:
                robot.handle(payload, t_rx, publish=False, record=False)
                continue
            if first_new is None:
                first_new = max(first, after + 1) if after is not None else first
                if after is not None:
                    robot.tracker.expected = after + 1
                    self._restore_offset(robot, payload, after, rec_t)
            publish = t_rx >= publish_from
            if not publish:
                unpublished += end - first
            robot.handle(payload, t_rx, publish=publish)
        missing = (first_new - after - 1) if first_new is not None and after is not None else None
        payload = {"from_worker": ho.previous, "to_worker": self.worker.worker_id,
                   "previous_alive": ho.previous_alive,
                   "last_seq_before": after, "first_seq_after": first_new,
                   "missing_samples": missing, "estimated_unpublished_samples": unpublished,
                   "wait_s": round(now - ho.t_flip, 4)}
        log.info("robot %s: handover %s", robot.robot_id, payload)
        t_ev = robot.last_t_s + robot.record_offset_s if robot.last_t_s is not None else rec_t
        robot._event("handover", t_ev, payload)

    @staticmethod
    def _restore_offset(robot, payload: bytes, after: int, rec_t: float | None) -> None:
        """The session's time axis: the stored record time of seq ``after`` continues."""
        if rec_t is None:
            return
        try:
            frame = wire.decode_samples(payload)
        except wire.FrameError:
            return
        t0 = float(frame.records["t_s"][0])
        t_after = t0 - (frame.first_seq - after) * robot.worker.dt_s
        offset = rec_t - t_after
        robot.record_offset_s = offset if abs(offset) > 1e-6 else 0.0


def describe(sharing: Sharing | None) -> dict[str, Any]:
    """Membership fields of the worker's status message."""
    if sharing is None:
        return {}
    m = sharing.membership
    return {"workers": sorted(m.workers), "handovers": sharing.handovers}
