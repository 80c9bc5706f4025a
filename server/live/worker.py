"""The estimation worker: samples in, estimates out, one estimator state per robot, at 2 kHz.

::

    Zenoh rx threads                 processing thread                    store thread
    talus/robots/*/samples  --put--> SimpleQueue --> decode (numpy view)   (StoreLink)
    talus/robots/*/alive    --put-->             --> SequenceTracker        recorder.append
                                                 --> estimator.process       events, polls
                                                 --> put estimates/alerts   interrupted/resumed
                                                 --> record(...) ---------->

Zenoh callbacks only push ``(tag, key, bytes, t_rx)`` onto a queue. One processing thread
handles every robot in arrival order. Per frame it decodes with numpy, calls the
estimator once, encodes the estimate frame and publishes it, then checks the alert limits
and hands the frame to the store thread. Nothing on this path logs per sample or talks to
the database. The same thread publishes each robot's status once a second and calls a
robot ``stalled`` when it has sent no samples for ``stall_s`` (150 ms). A robot is
``gone`` when its liveliness token goes.

The transport (:class:`ZenohTransport`) is a small interface, so unit tests can drive a
:class:`Worker` with a fake one and no network.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import re
import socket
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from estimation.model import passive_active_split
from estimation.profile import Profile
from server import wire
from server.live.alerts import AlertChecker
from server.live.sequence import GAP, OVERLAP, RESTART, SequenceTracker
from server.live.store_link import LiveSession, StoreLink

log = logging.getLogger("talus.worker")

#: The worker's profile when neither ``--profile`` nor a live session gives one: the
#: thesis's mock-up + Anklebot (sec. 4.1, fig. 15; friction eq. 3.7-3.11).
DEFAULT_PROFILE = {
    "inertia_kg_m2": 0.0281, "damping_nm_s_per_rad": 0.761, "stiffness_nm_per_rad": 1.2,
    "gravity": {"mass_kg": 0.272, "com_distance_m": 0.047},
    "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                 "stick_velocity_rad_s": 0.05},
    "provenance": {"source": "thesis mock-up + Anklebot (sec. 4.1)"},
}
DEFAULT_ESTIMATOR = "kalman"
STALL_S = 0.150
STATUS_PERIOD_S = 1.0
TICK_S = 0.02
MAX_ROBOTS = 256

_SAMPLES, _ALIVE, _SESSION, _STOP, _CALL, _LOOKED_UP = range(6)
#: A new robot's first frames wait this long at most for its live-session lookup, so a
#: session started before the robot is recorded (and estimated as it says) from sample 0.
LOOKUP_HOLD_S = 1.0


class RateLimitedLog:
    """At most one line per key every ``period_s``, saying how many were left out."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0):
        self.logger = logger
        self.period_s = period_s
        self._last: dict[Any, float] = {}
        self._suppressed: Counter = Counter()

    def warning(self, key: Any, msg: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.period_s:
            self._suppressed[key] += 1
            return
        more = self._suppressed.pop(key, 0)
        self._last[key] = now
        self.logger.warning(msg + (f" (+{more} similar)" if more else ""), *args)


class ZenohTransport:
    """Publishers and subscriptions on a Zenoh session."""

    def __init__(self, session):
        import zenoh
        self._zenoh = zenoh
        self.session = session
        self._keep: list = []

    def publisher(self, key: str, *, priority: str = "data"):
        z = self._zenoh
        prio = {"data": z.Priority.DATA, "high": z.Priority.INTERACTIVE_HIGH,
                "low": z.Priority.DATA_LOW}[priority]
        return self.session.declare_publisher(key, congestion_control=z.CongestionControl.BLOCK,
                                              express=True, priority=prio)

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        def on_sample(sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._keep.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> None:
        put = self._zenoh.SampleKind.PUT

        def on_token(sample) -> None:
            callback(str(sample.key_expr), sample.kind == put)
        self._keep.append(self.session.liveliness().declare_subscriber(key, on_token,
                                                                       history=True))


class RobotPipeline:
    """One robot's state in the worker: tracker, estimator, alerts, counters."""

    def __init__(self, robot_id: str, worker: Worker):
        self.robot_id = robot_id
        self.worker = worker
        t = worker.transport
        self.pub_estimates = t.publisher(wire.key(wire.ESTIMATES_KEY, robot_id))
        self.pub_alerts = t.publisher(wire.key(wire.ALERTS_KEY, robot_id), priority="high")
        self.pub_status = t.publisher(wire.key(wire.STATUS_KEY, robot_id), priority="low")
        self.tracker = SequenceTracker()
        self.alerts = AlertChecker(robot_id)
        self.session: LiveSession | None = None
        self.record_offset_s = 0.0
        self.estimator = None
        self.estimator_name = ""
        self.stiffness_nm_per_rad = 0.0
        self._config: tuple | None = None
        self.configure(None)
        self.samples = 0
        self.frames = 0
        self.rejected: Counter = Counter()
        self.errors = 0
        self.alive = False
        self.state = "waiting"       # waiting | streaming | stalled | gone
        self.last_rx = time.monotonic()
        self.last_t_s: float | None = None
        self._rate_samples = 0
        self._rate_time = time.monotonic()
        self.samples_per_s = 0.0
        self._held: list[tuple[bytes, float]] | None = None
        self._hold_until = 0.0

    def hold_until_looked_up(self, now: float) -> None:
        """Buffer frames until the store has said whether this robot has a live session."""
        self._held = []
        self._hold_until = now + LOOKUP_HOLD_S

    def release(self) -> None:
        """Process the frames held while the session lookup was under way, in order."""
        held, self._held = self._held, None
        for payload, t_rx in held or ():
            self.handle(payload, t_rx)

    # -- configuration ---------------------------------------------------------------------
    def configure(self, session: LiveSession | None) -> None:
        """Pick the estimator and profile of ``session`` (or the worker's defaults)."""
        w = self.worker
        if (session.id if session else None) != (self.session.id if self.session else None):
            self.record_offset_s = 0.0
        self.session = session
        name = session.estimator if session else w.estimator_name
        params = session.params if session else w.params
        profile = (session.profile if session and session.profile else w.profile)
        self.alerts.session_id = session.id if session else None
        self.alerts.set_active_limit(session.active_torque_limit_nm if session else None)
        config = (name, tuple(sorted(params.items())), profile)
        if config == self._config:
            return
        try:
            est = w.estimator_factory(name, profile, params)
        except Exception as exc:
            log.error("robot %s: cannot make estimator %r (%s); keeping %r", self.robot_id,
                      name, exc, self.estimator_name)
            if self.estimator is not None:
                return
            name, profile = w.estimator_name, w.profile
            est = w.estimator_factory(name, profile, w.params)
        self.estimator, self.estimator_name, self._config = est, name, config
        self.stiffness_nm_per_rad = profile.stiffness_nm_per_rad

    # -- the hot path ------------------------------------------------------------------------
    def handle(self, payload: bytes, now: float) -> None:
        if self._held is not None:
            if now < self._hold_until:
                self._held.append((payload, now))
                return
            self.release()
        w = self.worker
        try:
            frame = wire.decode_samples(payload, w.geometry)
        except wire.FrameError as exc:
            self.rejected[exc.reason] += 1
            w.rejected_total += 1
            w.rlog.warning((self.robot_id, exc.reason), "robot %s: frame rejected: %s",
                           self.robot_id, exc)
            return
        self.last_rx = now
        if self.state != "streaming" and (self.alive or self.state != "gone"):
            self._set_state("streaming", now)
        verdict = self.tracker.accept(frame.first_seq, frame.count)
        if not verdict.process:
            return
        records = frame.records[verdict.skip:] if verdict.skip else frame.records
        first_seq = frame.first_seq + verdict.skip
        t_s = records["t_s"]
        if verdict.kind == RESTART:
            self.estimator.reset()
            if self.last_t_s is not None and self.session is not None:
                # Keep the session's time axis increasing across a publisher restart.
                self.record_offset_s = self.last_t_s + self.record_offset_s \
                    + w.dt_s - float(t_s[0])
            self._event("restart", float(t_s[0]) + self.record_offset_s,
                        {"seq": first_seq, "record_time_offset_s": self.record_offset_s})
        elif verdict.kind == GAP:
            self._event("gap", float(t_s[0]), {"first_missing_seq": verdict.first_missing,
                                                "missing": verdict.missing})
        elif verdict.kind == OVERLAP:
            w.rlog.warning((self.robot_id, "overlap"), "robot %s: overlapping frame at seq %d",
                           self.robot_id, frame.first_seq)
        # One transposed copy gives the estimator contiguous columns.
        cols = records.view("<f8").reshape(len(records), 6)[:, 1:4].T.copy()
        theta = cols[0]
        try:
            out = self.estimator.process(theta, cols[1], cols[2])
        except Exception as exc:
            self.errors += 1
            w.rlog.warning((self.robot_id, "estimator"), "robot %s: estimator failed: %r",
                           self.robot_id, exc)
            return
        tau_passive, tau_active = passive_active_split(out.tau_ankle_nm, theta,
                                                       self.stiffness_nm_per_rad)
        payload_out = wire.encode_estimates(first_seq, t_s, out.tau_ankle_nm, tau_passive,
                                            tau_active, out.tau_ankle_std_nm)
        self.pub_estimates.put(payload_out)
        for msg in self.alerts.check(first_seq, t_s, theta, cols[2], tau_active):
            self.pub_alerts.put(msg)
            if self.session is not None:
                body = wire.decode_json(msg)
                self._event("alert", body["t_s"], body)
        n = len(records)
        self.samples += n
        self.frames += 1
        self._rate_samples += n
        self.last_t_s = float(t_s[-1])
        if self.session is not None and w.store_link is not None:
            estimates = np.frombuffer(payload_out, wire.ESTIMATE_DTYPE, offset=wire.HEADER_SIZE)
            if self.record_offset_s:
                records = records.copy()
                records["t_s"] += self.record_offset_s
            w.store_link.record(self.robot_id, self.session.id, records, estimates, first_seq)

    # -- state, status ----------------------------------------------------------------------
    def _event(self, kind: str, t_s: float | None, payload: dict) -> None:
        if self.session is not None and self.worker.store_link is not None:
            self.worker.store_link.event(self.robot_id, kind, t_s, payload)

    def _set_state(self, state: str, now: float) -> None:
        old, self.state = self.state, state
        if old == state:
            return
        if state == "stalled":
            silent = now - self.last_rx
            log.warning("robot %s: no samples for %.0f ms: stalled", self.robot_id,
                        silent * 1e3)
            self.pub_alerts.put(wire.alert_message(
                self.robot_id, "stalled", "raised", self.tracker.expected or 0,
                self.last_t_s if self.last_t_s is not None else math.nan, silent,
                self.worker.stall_s, "s", self.alerts.session_id,
                f"no samples for {silent * 1e3:.0f} ms"))
            self._event("stalled", self.last_t_s, {"silent_s": silent})
        elif old == "stalled" and state == "streaming":
            self.pub_alerts.put(wire.alert_message(
                self.robot_id, "stalled", "cleared", self.tracker.expected or 0,
                self.last_t_s if self.last_t_s is not None else math.nan, now - self.last_rx,
                self.worker.stall_s, "s", self.alerts.session_id, "samples again"))
            self._event("stall_ended", self.last_t_s, {})
        self.publish_status(now)

    def tick(self, now: float) -> None:
        if self._held is not None and now >= self._hold_until:
            self.release()   # the store is slow to answer: go on with the defaults
        if self.state == "streaming" and now - self.last_rx > self.worker.stall_s:
            self._set_state("stalled", now)

    def set_alive(self, alive: bool, now: float) -> None:
        if alive == self.alive:
            return
        self.alive = alive
        w = self.worker
        if not alive:
            log.warning("robot %s: liveliness token gone", self.robot_id)
            if w.store_link is not None:
                w.store_link.robot_gone(self.robot_id, self.last_t_s, "robot gone")
            self._set_state("gone", now)
        else:
            log.info("robot %s: alive", self.robot_id)
            if self.state == "gone":
                self.tracker.expect_restart()
            if w.store_link is not None:
                w.store_link.robot_back(self.robot_id)
            if self.state == "gone":
                self._set_state("waiting", now)
            else:
                self.publish_status(now)

    def status(self, now: float) -> dict[str, Any]:
        elapsed = now - self._rate_time
        if elapsed >= 0.5:
            self.samples_per_s = self._rate_samples / elapsed
            self._rate_samples = 0
            self._rate_time = now
        return {"state": self.state, "alive": self.alive,
                "samples_per_s": round(self.samples_per_s, 1), "samples": self.samples,
                "frames": self.frames, **self.tracker.counters(),
                "rejected": dict(self.rejected), "estimator_errors": self.errors,
                "estimator": self.estimator_name,
                "session_id": self.session.id if self.session else None,
                "recording": self.session is not None and self.worker.store_link is not None,
                "alerts_active": self.alerts.active_kinds(),
                "queue_depth": self.worker.queue_depth(), "worker_id": self.worker.worker_id,
                "wall_time": round(time.time(), 3)}

    def publish_status(self, now: float) -> None:
        self.pub_status.put(wire.status_message(self.robot_id, **self.status(now)))


class Worker:
    """See the module docstring. ``run()`` is the processing loop; ``start()`` a thread for it."""

    def __init__(self, transport, *, estimator: str = DEFAULT_ESTIMATOR,
                 profile: Profile | None = None, params: Mapping[str, Any] | None = None,
                 store=None, geometry: wire.RobotGeometry | None = None,
                 stall_s: float = STALL_S, status_period_s: float = STATUS_PERIOD_S,
                 estimator_factory: Callable | None = None, poll_s: float = 0.5,
                 max_robots: int = MAX_ROBOTS, worker_id: str | None = None,
                 shard: tuple[int, int] | None = None):
        self.transport = transport
        self.estimator_name = estimator
        self.profile = profile or Profile.from_dict(DEFAULT_PROFILE)
        self.params = dict(params or {})
        self.geometry = geometry
        self.stall_s = float(stall_s)
        self.dt_s = 0.0005
        self.status_period_s = float(status_period_s)
        self.max_robots = int(max_robots)
        self.worker_id = re.sub(r"[^A-Za-z0-9_-]", "-",
                                worker_id or f"{socket.gethostname()}-{os.getpid()}")[:64]
        self.estimator_factory = estimator_factory or _make_estimator
        self.estimator_factory(self.estimator_name, self.profile, self.params)  # fail early
        self.robots: dict[str, RobotPipeline] = {}
        self._by_key: dict[str, RobotPipeline] = {}
        self.rejected_total = 0
        self.rejected_keys = 0
        if shard is not None and not (shard[1] >= 1 and 0 <= shard[0] < shard[1]):
            raise ValueError(f"shard must be K/N with 0 <= K < N, got {shard!r}")
        self.shard = shard if shard is not None and shard[1] > 1 else None
        self._owned: dict[str, bool] = {}
        self.rlog = RateLimitedLog(log)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.store_link = StoreLink(store, self._on_session, poll_s=poll_s,
                                    on_looked_up=self._on_looked_up) \
            if store is not None else None
        self._pub_status = None

    # -- inputs (any thread) -----------------------------------------------------------------
    def owns(self, key: str) -> bool:
        """Whether this worker's shard holds the robot of ``key`` (``crc32(id) % N == K``)."""
        own = self._owned.get(key)
        if own is None:
            parts = key.split("/")
            rid = parts[2] if len(parts) > 2 else ""
            own = zlib.crc32(rid.encode()) % self.shard[1] == self.shard[0]
            if len(self._owned) < 100_000:
                self._owned[key] = own
        return own

    def on_samples(self, key: str, payload: bytes) -> None:
        if self.shard is None or self.owns(key):
            self._q.put((_SAMPLES, key, payload, time.monotonic()))

    def on_alive(self, key: str, alive: bool) -> None:
        if self.shard is None or self.owns(key):
            self._q.put((_ALIVE, key, alive, time.monotonic()))

    def _on_session(self, robot_id: str, session: LiveSession | None) -> None:
        self._q.put((_SESSION, robot_id, session, time.monotonic()))

    def _on_looked_up(self, robot_id: str) -> None:
        self._q.put((_LOOKED_UP, robot_id, None, time.monotonic()))

    def call(self, fn: Callable[[], Any]) -> None:
        """Run ``fn`` on the processing thread (tests, benchmarks)."""
        self._q.put((_CALL, None, fn, time.monotonic()))

    def queue_depth(self) -> int:
        return self._q.qsize()

    # -- lifecycle -----------------------------------------------------------------------------
    def subscribe(self) -> None:
        self._pub_status = self.transport.publisher(
            wire.WORKER_STATUS_KEY.format(worker_id=self.worker_id), priority="low")
        self.transport.subscribe(wire.ALL_SAMPLES, self.on_samples)
        self.transport.subscribe_liveliness(wire.ALL_ALIVE, self.on_alive)

    def start(self) -> Worker:
        if self.store_link is not None:
            self.store_link.start()
        self._thread = threading.Thread(target=self.run, name="talus-worker", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._q.put((_STOP, None, None, 0.0))
        if self._thread is not None:
            self._thread.join(timeout)
        if self.store_link is not None:
            self.store_link.stop(timeout)

    # -- the processing loop --------------------------------------------------------------------
    def run(self) -> None:
        get = self._q.get
        next_tick = time.monotonic() + TICK_S
        next_status = time.monotonic() + self.status_period_s
        by_key = self._by_key
        while True:
            try:
                tag, key, value, t_rx = get(timeout=TICK_S)
            except queue.Empty:
                tag = -1
            now = time.monotonic()
            if tag == _SAMPLES:
                robot = by_key.get(key)
                if robot is None:
                    robot = self._robot_for_key(key)
                if robot is not None:
                    robot.handle(value, now)
            elif tag == _ALIVE:
                robot = self._robot_for_key(key)
                if robot is not None:
                    robot.set_alive(value, now)
            elif tag == _SESSION:
                robot = self.robots.get(key)
                if robot is not None:
                    robot.configure(value)
                    robot.publish_status(now)
            elif tag == _LOOKED_UP:
                robot = self.robots.get(key)
                if robot is not None:
                    robot.release()
            elif tag == _CALL:
                value()
            elif tag == _STOP:
                return
            if now >= next_tick:
                next_tick = now + TICK_S
                for robot in self.robots.values():
                    robot.tick(now)
                if now >= next_status:
                    next_status = now + self.status_period_s
                    for robot in self.robots.values():
                        robot.publish_status(now)
                    self.publish_status()

    def publish_status(self) -> None:
        """``talus/workers/{worker_id}/status``: what no single robot's status can show."""
        if self._pub_status is None:
            return
        self._pub_status.put(wire.status_message(
            None, worker_id=self.worker_id, robots=sorted(self.robots),
            rejected_total=self.rejected_total, rejected_bad_key=self.rejected_keys,
            queue_depth=self.queue_depth(), recording=self.store_link is not None,
            shard=f"{self.shard[0]}/{self.shard[1]}" if self.shard else None,
            store_errors=self.store_link.errors if self.store_link else 0,
            store_dropped_samples=self.store_link.dropped_samples if self.store_link else 0,
            wall_time=round(time.time(), 3)))

    def _robot_for_key(self, key: str) -> RobotPipeline | None:
        robot = self._by_key.get(key)
        if robot is not None:
            return robot
        try:
            robot_id = wire.robot_id_from_key(key)
        except wire.FrameError as exc:
            self.rejected_keys += 1
            self.rejected_total += 1
            self.rlog.warning("key", "sample on a bad key: %s", exc)
            return None
        robot = self.robots.get(robot_id)
        if robot is None:
            if len(self.robots) >= self.max_robots:
                self.rlog.warning("max_robots", "ignoring robot %s: already %d robots",
                                  robot_id, self.max_robots)
                return None
            robot = RobotPipeline(robot_id, self)
            self.robots[robot_id] = robot
            if self.store_link is not None:
                robot.hold_until_looked_up(time.monotonic())
                self.store_link.add_robot(robot_id)
            log.info("robot %s: new (estimator %s)", robot_id, robot.estimator_name)
        self._by_key[key] = robot
        return robot


def _make_estimator(name: str, profile: Profile, params: Mapping[str, Any]):
    from estimation.estimators import make_estimator
    return make_estimator(name, profile, dt_s=0.0005, params=dict(params or {}) or None)


def warm_up(estimator: str, profile: Profile, params: Mapping[str, Any] | None = None) -> None:
    """Compile the estimator kernels before the first sample arrives."""
    from estimation.estimators import ESTIMATOR_NAMES
    for name in ESTIMATOR_NAMES:
        est = _make_estimator(name, profile, params if name == estimator else {})
        est.process(np.zeros(2), np.zeros(2), np.zeros(2))


def run_worker(session, *, stop: threading.Event, ready: Callable[[], None] | None = None,
               **kwargs: Any) -> Worker:
    """Run a worker on an open Zenoh session until ``stop`` is set."""
    worker = Worker(ZenohTransport(session), **kwargs)
    warm_up(worker.estimator_name, worker.profile, worker.params)
    worker.start()
    worker.subscribe()
    if ready is not None:
        ready()
    while not stop.wait(0.2):
        pass
    worker.stop()
    return worker
