"""The worker's link to the sessions store, on a thread of its own (off the 2 kHz path).

The processing thread never waits on the database. It hands this thread frames to record
(:meth:`StoreLink.record`), events, and "robot gone / back" notices. This thread:

- polls ``store.live_session_for_robot`` for every known robot every ``poll_s`` (0.5 s)
  and tells the worker (``on_session(robot_id, LiveSession | None)``) when a session
  starts, stops or changes;
- holds one :class:`sessions.recorder.Recorder` per live session and appends what the
  processing thread sent, batched per robot (one ``append`` per drain, not per frame);
- marks a session interrupted when its robot disappears (``store.mark_interrupted``) and
  resumed when it comes back (``store.mark_resumed``);
- writes events (gaps, restarts, stalls, alerts), at most :data:`EVENTS_PER_S` a second
  per session, counting the ones it leaves out;
- for a handover between workers (server/live/failover/membership.py): releases a robot (flush,
  close its recorder, forget it) and, taking one over, reports the last stored seq of its
  session (``on_taken``); it also sets ``live`` again an interrupted session of a robot it
  estimates once more (``store.resumable_session``: no estimating worker, robot or
  recorder gone, recently).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.errors import ProfileError
from estimation.profile import Profile
from server.live import wire

log = logging.getLogger("talus.worker.store")

EVENTS_PER_S = 5.0
#: Items queued for the store thread beyond which frames to record are dropped (and
#: counted) rather than letting memory grow while the database is unavailable.
MAX_QUEUED = 200_000
#: Keys of a live session's ``params`` that are for the worker, not the estimator.
ACTIVE_LIMIT_KEYS = ("active_torque_limit_nm", "max_active_torque_nm")
#: The session param with the subject's largest K_v, N m/rad (controller_watch alerts).
KV_LIMIT_KEYS = ("max_kv_nm_per_rad",)


@dataclass(frozen=True)
class LiveSession:
    """What the worker needs of a live session."""

    id: int
    estimator: str
    params: dict[str, float]
    profile: Profile | None
    profile_version: int | None = None
    active_torque_limit_nm: float | None = None
    kv_limit_nm_per_rad: float | None = None

    @classmethod
    def from_store(cls, info: dict[str, Any]) -> LiveSession:
        params = dict(info.get("params") or {})
        limit = None
        for name in ACTIVE_LIMIT_KEYS:
            if name in params:
                limit = float(params.pop(name))
        kv_limit = None
        for name in KV_LIMIT_KEYS:
            if name in params:
                kv_limit = float(params.pop(name))
        profile = None
        if info.get("profile"):
            try:
                profile = Profile.from_dict(info["profile"])
            except ProfileError as exc:
                log.error("session %s: stored profile refused (%s); using the worker's",
                          info.get("id"), exc)
        return cls(id=int(info["id"]), estimator=str(info["estimator"]), params=params,
                    profile=profile, profile_version=info.get("profile_version"),
                    active_torque_limit_nm=limit, kv_limit_nm_per_rad=kv_limit)


@dataclass
class _Robot:
    session: LiveSession | None = None
    recorder: Any = None
    interrupted_id: int | None = None
    gone: bool = False
    last_t_s: float | None = None
    pending: list = field(default_factory=list)   # (session_id, samples, estimates)
    event_tokens: float = EVENTS_PER_S
    event_time: float = 0.0
    events_dropped: int = 0
    committed: int = 0


class StoreLink:
    """See the module docstring. ``on_session`` is called from this thread."""

    def __init__(self, store, on_session: Callable[[str, LiveSession | None], None], *,
                 poll_s: float = 0.5, recorder_factory: Callable | None = None,
                 on_looked_up: Callable[[str], None] | None = None,
                 on_taken: Callable[[str, tuple[int, float] | None], None] | None = None):
        self.store = store
        self.on_session = on_session
        self.on_looked_up = on_looked_up
        self.on_taken = on_taken
        self.poll_s = float(poll_s)
        self._recorder_factory = recorder_factory or self._default_recorder
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._robots: dict[str, _Robot] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="talus-store", daemon=True)
        self.errors = 0
        self.dropped_samples = 0
        self.samples_committed = 0
        self._last_error_log = -1e9

    def _default_recorder(self, session_id: int):
        from sessions.recorder import Recorder
        return Recorder(self.store, session_id)

    # -- called from the processing thread (cheap) ----------------------------------------
    def start(self) -> None:
        self._thread.start()

    def add_robot(self, robot_id: str) -> None:
        self._q.put(("robot", robot_id))

    def record(self, robot_id: str, session_id: int, samples: np.ndarray,
               estimates: np.ndarray, first_seq: int) -> None:
        if self._q.qsize() >= MAX_QUEUED:      # the store is not keeping up: shed, count
            self.dropped_samples += len(samples)
            return
        self._q.put(("rec", robot_id, session_id, first_seq, samples, estimates))

    def event(self, robot_id: str, kind: str, t_s: float | None, payload: dict) -> None:
        self._q.put(("event", robot_id, kind, t_s, payload))

    def controller_state(self, robot_id: str, session_id: int, state, start_seq: int,
                         t_start_s: float, new_phase: bool) -> None:
        """A controller state of the robot from sample ``start_seq`` (at ``t_start_s``):
        a ``controller`` event, and with ``new_phase`` a phase of the session."""
        self._q.put(("ctl", robot_id, session_id, state, start_seq, t_start_s, new_phase))

    def robot_gone(self, robot_id: str, last_t_s: float | None, reason: str) -> None:
        self._q.put(("gone", robot_id, last_t_s, reason))

    def robot_back(self, robot_id: str) -> None:
        self._q.put(("back", robot_id))

    def take_over(self, robot_id: str) -> None:
        """A robot gained from another worker: look up its session, then ``on_taken``."""
        self._q.put(("take", robot_id))

    def release(self, robot_id: str, done: Callable[[], None]) -> None:
        """A robot handed to another worker: flush and close its recording, then ``done()``."""
        self._q.put(("release", robot_id, done))

    def stop(self, timeout: float = 5.0) -> None:
        self._q.put(("stop",))
        self._thread.join(timeout)

    def sync(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far has been handled (tests, benchmarks)."""
        done = threading.Event()
        self._q.put(("sync", done))
        return done.wait(timeout)

    # -- the thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        next_poll = 0.0
        while True:
            now = time.monotonic()
            if now >= next_poll:
                self._guard(self._poll)
                next_poll = time.monotonic() + self.poll_s
            try:
                item = self._q.get(timeout=max(0.0, min(0.05, next_poll - time.monotonic())))
            except queue.Empty:
                self._guard(self._flush_pending)
                continue
            items = [item]
            while len(items) < 10000:   # drain, so appends are batched per robot
                try:
                    items.append(self._q.get_nowait())
                except queue.Empty:
                    break
            for it in items:
                if it[0] == "stop":
                    self._guard(self._flush_pending)
                    self._close_all()
                    return
                self._guard(self._handle, it)
            self._guard(self._flush_pending)

    def _guard(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as exc:   # the store thread must not die: count, log, carry on
            self.errors += 1
            now = time.monotonic()
            if now - self._last_error_log >= 5.0:
                self._last_error_log = now
                log.error("store link: %s failed (%d errors so far): %r",
                          getattr(fn, "__name__", fn), self.errors, exc)

    def _handle(self, item) -> None:
        tag = item[0]
        if tag == "robot":
            rid = item[1]
            robot = self._robots.setdefault(rid, _Robot())
            try:
                self._poll_robot(rid, robot, first=True)   # at once: a session may wait
            finally:
                if self.on_looked_up is not None:
                    self.on_looked_up(rid)
        elif tag == "take":
            rid = item[1]
            robot = self._robots.setdefault(rid, _Robot())
            stored = None
            try:
                self._poll_robot(rid, robot, first=True)
                if robot.session is not None:
                    stored = self.store.last_recorded(robot.session.id)
            finally:
                if self.on_taken is not None:
                    self.on_taken(rid, stored)
        elif tag == "release":
            robot = self._robots.pop(item[1], None)
            try:
                if robot is not None:
                    self._flush_robot(robot)
                    if robot.recorder is not None:
                        robot.recorder.close()
            finally:
                item[2]()
        elif tag == "rec":
            _, rid, sid, first_seq, samples, estimates = item
            robot = self._robots.setdefault(rid, _Robot())
            robot.pending.append((sid, first_seq, samples, estimates))
        elif tag == "event":
            _, rid, kind, t_s, payload = item
            self._event(rid, kind, t_s, payload)
        elif tag == "ctl":
            self._controller_state(*item[1:])
        elif tag == "gone":
            self._gone(item[1], item[2], item[3])
        elif tag == "back":
            self._back(item[1])
        elif tag == "sync":
            self._flush_pending()
            for robot in self._robots.values():
                if robot.recorder is not None:
                    robot.recorder.flush()
            item[1].set()

    # -- sessions ---------------------------------------------------------------------------
    def _poll(self) -> None:
        for rid, robot in self._robots.items():
            self._poll_robot(rid, robot)

    def _poll_robot(self, rid: str, robot: _Robot, first: bool = False) -> None:
        info = self.store.live_session_for_robot(rid)
        current = robot.session
        if info is None:
            if robot.interrupted_id is None and not robot.gone \
                    and (first or current is not None) and self._resume(rid, robot):
                return                     # interrupted by someone else: estimated again
            if current is not None and robot.interrupted_id is None:
                self._end(rid, robot)      # stopped by the API
            return
        if current is not None and current.id == info["id"]:
            return
        if robot.interrupted_id == info["id"]:
            return                         # our own resume in flight
        if current is not None:
            self._end(rid, robot)
        self._begin(rid, robot, LiveSession.from_store(info))

    def _resume(self, rid: str, robot: _Robot) -> bool:
        """Set the robot's recently interrupted session live again (we estimate it)."""
        from sessions.errors import Conflict
        found = self.store.resumable_session(rid)
        current = robot.session
        if found is None or (current is not None and found["id"] != current.id):
            return False
        try:
            info = self.store.mark_resumed(found["id"])
        except Conflict:
            return False
        log.warning("robot %s: session %s live again (was interrupted: %s)", rid,
                    found["id"], found["reason"])
        if current is None:
            self._begin(rid, robot, LiveSession.from_store(info))
        return True

    def _begin(self, rid: str, robot: _Robot, session: LiveSession) -> None:
        robot.session = session
        robot.interrupted_id = None
        robot.recorder = self._recorder_factory(session.id)
        log.info("robot %s: live session %s (%s)", rid, session.id, session.estimator)
        self.on_session(rid, session)

    def _end(self, rid: str, robot: _Robot) -> None:
        self._flush_robot(robot)
        if robot.recorder is not None:
            robot.recorder.close()
        log.info("robot %s: session %s ended", rid, robot.session.id if robot.session else None)
        robot.session = None
        robot.recorder = None
        robot.interrupted_id = None
        self.on_session(rid, None)

    def _gone(self, rid: str, last_t_s: float | None, reason: str) -> None:
        robot = self._robots.setdefault(rid, _Robot())
        robot.gone = True
        if robot.session is None or robot.interrupted_id is not None:
            return
        self._flush_robot(robot)
        if robot.recorder is not None:
            robot.recorder.close()
            robot.recorder = None
        self.store.mark_interrupted(robot.session.id, last_t_s, reason=reason)
        robot.interrupted_id = robot.session.id
        log.warning("robot %s: session %s interrupted (%s)", rid, robot.session.id, reason)

    def _back(self, rid: str) -> None:
        robot = self._robots.setdefault(rid, _Robot())
        robot.gone = False
        if robot.interrupted_id is None:
            return
        sid = robot.interrupted_id
        info = self.store.session_info(sid)
        if info["status"] != "interrupted":     # stopped meanwhile, or resumed by someone
            robot.interrupted_id = None
            if info["status"] != "live":
                robot.session = None
                self.on_session(rid, None)
            return
        self.store.mark_resumed(sid)
        robot.recorder = self._recorder_factory(sid)
        robot.interrupted_id = None
        log.warning("robot %s: session %s resumed", rid, sid)

    # -- recording -----------------------------------------------------------------------
    def _flush_pending(self) -> None:
        for robot in self._robots.values():
            if robot.pending:
                self._flush_robot(robot)

    def _flush_robot(self, robot: _Robot) -> None:
        pending, robot.pending = robot.pending, []
        if not pending or robot.recorder is None or robot.session is None \
                or robot.interrupted_id is not None:
            return
        sid = robot.session.id
        rows = [p for p in pending if p[0] == sid]
        if not rows:
            return
        samples = np.concatenate([p[2] for p in rows])
        # kind-5 records (no proven band) as kind 6's, so a mix of the two concatenates
        estimates = np.concatenate([wire.upgrade_estimates(p[3])
                                    if p[3].dtype == wire.ESTIMATE_V2_DTYPE else p[3]
                                    for p in rows])
        seq = np.concatenate([np.arange(p[1], p[1] + len(p[2]), dtype=np.int64) for p in rows])
        robot.last_t_s = float(samples["t_s"][-1])
        est = {name: estimates[name] for name in estimates.dtype.names
               if name not in ("t_s", "flags")}
        if "flags" in estimates.dtype.names:     # a kind-5 or 6 record: bit 0 is "held"
            est["held"] = wire.held_flags(estimates).astype(np.float64)
        live = robot.recorder.append(
            seq, {name: samples[name] for name in samples.dtype.names}, est)
        robot.committed += len(seq)
        self.samples_committed += len(seq)
        if not live:   # stopped: the next poll sees no live session
            log.info("session %s no longer takes data", sid)

    def _event(self, rid: str, kind: str, t_s: float | None, payload: dict) -> None:
        robot = self._robots.get(rid)
        if robot is None or robot.session is None:
            return
        now = time.monotonic()
        robot.event_tokens = min(EVENTS_PER_S, robot.event_tokens
                                 + (now - robot.event_time) * EVENTS_PER_S)
        robot.event_time = now
        if robot.event_tokens < 1.0:
            robot.events_dropped += 1
            return
        robot.event_tokens -= 1.0
        if robot.events_dropped:
            payload = {**payload, "events_dropped_before": robot.events_dropped}
            robot.events_dropped = 0
        self.store.add_event(robot.session.id, kind, t_s, payload)

    def _controller_state(self, rid: str, sid: int, state, start_seq: int, t_start_s: float,
                          new_phase: bool) -> None:
        """Store a robot's controller state: the samples before it first, so the
        phase it closes has its metrics from all of them."""
        robot = self._robots.get(rid)
        if robot is None or robot.session is None or robot.session.id != sid \
                or robot.interrupted_id is not None:
            return
        self._flush_robot(robot)
        if robot.recorder is not None:
            robot.recorder.flush()
        if new_phase:
            phases = self.store.get_session(sid, compute_stale=False)["phases"]
            last = phases[-1] if phases else None
            control = (state.mode, state.kv_nm_per_rad, state.bv_nm_s_per_rad)
            if last is not None and (last["mode"], last["k_v"], last["b_v"]) == control:
                new_phase = False        # e.g. a worker that took the robot over
        # the event first: the phase computes the closed phase's metrics, which may fail
        self.store.add_event(sid, "controller", t_start_s, {
            "seq": int(start_seq), "state_seq": int(state.seq), "mode": state.mode,
            "k_v_nm_per_rad": state.kv_nm_per_rad, "b_v_nm_s_per_rad": state.bv_nm_s_per_rad,
            "protocol": state.protocol, "phase": state.phase, "new_phase": bool(new_phase)})
        if new_phase:
            self.store.add_phase(sid, state.mode, t_start_s, state.kv_nm_per_rad,
                                 state.bv_nm_s_per_rad)

    def _close_all(self) -> None:
        for robot in self._robots.values():
            if robot.recorder is not None:
                try:
                    robot.recorder.close()
                except Exception:
                    log.exception("closing a recorder")
                robot.recorder = None
