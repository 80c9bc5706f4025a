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

Workers share the robots by membership (:mod:`server.live.failover.membership`): a worker takes only
the robots it owns by rendezvous hashing over the live workers' tokens, keeps a short ring
of the others' frames, and hands robots over when the set of workers changes.

The transport (:class:`ZenohTransport`) is a small interface, so unit tests can drive a
:class:`Worker` with a fake one and no network. One robot's state and its per-frame path
(the hot path) are :class:`server.live.frames.pipeline.RobotPipeline`.
"""

from __future__ import annotations

import gc
import logging
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile
from server.live import wire
from server.live.failover.membership import Membership, Sharing, describe
from server.live.frames.intake import WakingQueue
from server.live.frames.pipeline import RobotPipeline
from server.live.robot.controller import ALL_CONTROLLER
from server.live.store_link import LiveSession, StoreLink
from server.live.transport import reliable
from server.live.transport._runtime import RateLimitedLog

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

_SAMPLES, _ALIVE, _SESSION, _STOP, _CALL, _LOOKED_UP, _MEMBERS, _RELEASED, _TAKEN = range(9)
_CONTROLLER = 100     # a controller state message (server.live.frames.controller_watch)


_CACHED_SUFFIXES = tuple("/" + k.rsplit("/", 1)[1] for k in (wire.ESTIMATES_KEY,
                                                             wire.ESTIMATES2_KEY))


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
        if key.endswith(_CACHED_SUFFIXES):   # estimates: recoverable (transport/reliable.py)
            # kind 6 only while someone subscribes to it (its values go to the store anyway)
            return reliable.CachedPublisher(self.session, key, priority=prio,
                                            when_matched=key.endswith(_CACHED_SUFFIXES[1]))
        return self.session.declare_publisher(key, congestion_control=z.CongestionControl.BLOCK,
                                              express=True, priority=prio)

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        def on_sample(sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        if key == wire.ALL_SAMPLES:   # recovers what an outage cut off, in order
            self._keep.append(reliable.advanced_subscriber(self.session, key, on_sample))
            return
        self._keep.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> None:
        put = self._zenoh.SampleKind.PUT

        def on_token(sample) -> None:
            callback(str(sample.key_expr), sample.kind == put)
        self._keep.append(self.session.liveliness().declare_subscriber(key, on_token,
                                                                       history=True))

    def intake(self, worker):
        """The samples subscription as a FIFO drained by ``worker``'s processing thread."""
        from server.live.frames.intake import Intake
        intake = Intake(worker, self.session, samples_tag=_SAMPLES)
        self._keep.append(intake.subscriber)
        return intake


class Worker:
    """See the module docstring. ``run()`` is the processing loop; ``start()`` a thread for it."""

    def __init__(self, transport, *, estimator: str = DEFAULT_ESTIMATOR,
                 profile: Profile | None = None, params: Mapping[str, Any] | None = None,
                 store=None, geometry: wire.RobotGeometry | None = None,
                 stall_s: float = STALL_S, status_period_s: float = STATUS_PERIOD_S,
                 estimator_factory: Callable | None = None, poll_s: float = 0.5,
                 max_robots: int = MAX_ROBOTS, worker_id: str | None = None,
                 membership: Membership | None = None, online_id: bool = True,
                 online_id_active: bool = False, online_id_split: bool = False,
                 online_id_estimator: bool = False, conformal: bool = False,
                 admit=None):
        self.transport = transport
        #: Robots this worker keeps state for (``robot_id in admit``, a
        #: :class:`server.live.roster.Roster`; ``--known-robots-only``); None: any.
        self.admit = admit
        self._admitted_keys: set[str] = set()
        self.rejected_unknown = 0
        #: Recalibrate the intervals online against a load cell (``--conformal``).
        self.conformal = bool(conformal)
        #: Track K and B per robot (server/live/frames/online_id.py; ``--no-online-id``).
        self.online_id = bool(online_id)
        #: ... through active phases too; the tracked K in the split (both off by default).
        self.online_id_active = bool(online_id_active)
        self.online_id_split = bool(online_id_split) and self.online_id
        #: The tracked I and B in the estimator (``--online-id-estimator``, off by default).
        self.online_id_estimator = bool(online_id_estimator) and self.online_id
        self.estimator_name = estimator
        self.profile = profile or Profile.from_dict(DEFAULT_PROFILE)
        self.params = dict(params or {})
        self.geometry = geometry
        self.stall_s = float(stall_s)
        self.dt_s = SAMPLE_TIME_S
        self.status_period_s = float(status_period_s)
        self.max_robots = int(max_robots)
        self.worker_id = (re.sub(r"[^A-Za-z0-9_-]", "-", worker_id)[:64] if worker_id
                          else _default_id())
        self.estimator_factory = estimator_factory or _make_estimator
        self.estimator_factory(self.estimator_name, self.profile, self.params)  # fail early
        self.robots: dict[str, RobotPipeline] = {}
        self._by_key: dict[str, RobotPipeline] = {}
        self.rejected_total = 0
        self.rejected_keys = 0
        self.rlog = RateLimitedLog(log)
        self._q: queue.SimpleQueue = WakingQueue()   # wakes the intake (frames/intake.py)
        self.intake = None
        self.tick_s = TICK_S
        self._next_tick = time.monotonic() + TICK_S
        self._next_status = time.monotonic() + self.status_period_s
        # Membership (server/live/failover/membership.py): which robots are ours, handovers.
        self.sharing = Sharing(self, membership, members_tag=_MEMBERS,
                               released_tag=_RELEASED) if membership is not None else None
        self._thread: threading.Thread | None = None
        self.store_link = StoreLink(store, self._on_session, poll_s=poll_s,
                                    on_looked_up=self._on_looked_up,
                                    on_taken=self._on_taken) \
            if store is not None else None
        self._pub_status = None

    # -- inputs (any thread) -----------------------------------------------------------------
    def admits_key(self, key: str) -> bool:
        """Whether a message on ``key`` may make or reach per-robot state (``admit``)."""
        if self.admit is None or key in self._admitted_keys:
            return True
        try:
            robot_id = wire.robot_id_from_key(key)
        except wire.FrameError:
            return True             # refused by name further on
        if robot_id in self.admit:
            self._admitted_keys.add(key)
            return True
        self.rejected_unknown += 1
        self.rejected_total += 1
        self.rlog.warning("unknown_robot", "robot %s ignored: neither the store nor an "
                          "identity knows it", robot_id)
        return False

    def on_samples(self, key: str, payload: bytes) -> None:
        if not self.admits_key(key):
            return
        if self.sharing is None:
            self._q.put((_SAMPLES, key, payload, time.monotonic()))
        else:   # ours: queued; another worker's: kept in a ring for a handover
            self.sharing.on_samples(key, payload, time.monotonic(),
                                    lambda t: self._q.put((_SAMPLES, key, payload, t)))

    def on_alive(self, key: str, alive: bool) -> None:
        if not self.admits_key(key):
            return
        if self.sharing is None:
            self._q.put((_ALIVE, key, alive, time.monotonic()))
        else:
            self.sharing.on_alive(key, alive,
                                  lambda: self._q.put((_ALIVE, key, alive, time.monotonic())))

    def on_controller(self, key: str, payload: bytes) -> None:
        """A robot's controller state: for the robot's owner only."""
        if not self.admits_key(key):
            return
        sharing = self.sharing
        if sharing is not None:
            rid = sharing.robot_of(key)
            with sharing.lock:
                if rid is not None and not sharing.membership.owns(rid):
                    return
        self._q.put((_CONTROLLER, key, payload, time.monotonic()))

    def _on_session(self, robot_id: str, session: LiveSession | None) -> None:
        self._q.put((_SESSION, robot_id, session, time.monotonic()))

    def _on_looked_up(self, robot_id: str) -> None:
        self._q.put((_LOOKED_UP, robot_id, None, time.monotonic()))

    def _on_taken(self, robot_id: str, stored: tuple[int, float] | None) -> None:
        self._q.put((_TAKEN, robot_id, stored, time.monotonic()))

    def call(self, fn: Callable[[], Any]) -> None:
        """Run ``fn`` on the processing thread (tests, benchmarks)."""
        self._q.put((_CALL, None, fn, time.monotonic()))

    def queue_depth(self) -> int:
        return self._q.qsize()

    # -- lifecycle -----------------------------------------------------------------------------
    def subscribe(self) -> None:
        self._pub_status = self.transport.publisher(
            wire.WORKER_STATUS_KEY.format(worker_id=self.worker_id), priority="low")
        make_intake = getattr(self.transport, "intake", None)
        if make_intake is not None:    # on Zenoh: a FIFO drained by the processing thread
            self.intake = make_intake(self)
        else:
            self.transport.subscribe(wire.ALL_SAMPLES, self.on_samples)
        self.transport.subscribe_liveliness(wire.ALL_ALIVE, self.on_alive)
        self.transport.subscribe(ALL_CONTROLLER, self.on_controller)
        if self.sharing is not None:
            self.sharing.subscribe(self.transport)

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
        """The queue loop; on Zenoh it hands over to the intake (server/live/frames/intake.py) as
        soon as ``subscribe`` made one."""
        get = self._q.get
        while True:
            if self.intake is not None:
                return self.intake.run()
            try:
                tag, key, value, t_rx = get(timeout=TICK_S)
            except queue.Empty:
                tag, key, value = -1, None, None
            now = time.monotonic()
            if not self._handle_item(tag, key, value, now):
                return
            self._maybe_tick(now)

    def _handle_item(self, tag: int, key, value, now: float) -> bool:
        """One queued item (a sample frame, liveliness, ...); False for stop."""
        if tag == _SAMPLES:
            robot = self._by_key.get(key)
            if robot is None:
                robot = self._robot_for_key(key)
            if robot is not None:
                robot.handle(value, now)
        else:
            return self._handle_control(tag, key, value, now)
        return True

    def _handle_control(self, tag: int, key, value, now: float) -> bool:
        if tag == -1:
            pass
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
        elif tag == _CONTROLLER:
            robot = self._robot_for_key(key)
            if robot is not None:
                robot.controller.on_message(value)
        elif tag == _CALL:
            value()
        elif tag == _MEMBERS:          # membership: key = old set, value = new set
            self.sharing.apply(key, value, now)
        elif tag == _RELEASED:
            self.sharing.released(key, value, now)
        elif tag == _TAKEN:
            self.sharing.taken(key, value, now)
        elif tag == _STOP:
            for robot in self.robots.values():   # tokens that went: the store hears it now
                robot.flush_gone()
            return False
        return True

    def _maybe_tick(self, now: float) -> None:
        """Every ``tick_s``: robots' stall checks, membership; every status period: status."""
        if now < self._next_tick:
            return
        self._next_tick = now + self.tick_s
        for robot in self.robots.values():
            robot.tick(now)
        if self.sharing is not None:
            self.sharing.tick(now)
        if now >= self._next_status:
            self._next_status = now + self.status_period_s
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
            **describe(self.sharing),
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


def _default_id() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "-", f"{socket.gethostname()}-{os.getpid()}")[:64]


def _make_estimator(name: str, profile: Profile, params: Mapping[str, Any]):
    from estimation.estimators import make_estimator
    return make_estimator(name, profile, dt_s=SAMPLE_TIME_S, params=dict(params or {}) or None)


def warm_up(estimator: str, profile: Profile, params: Mapping[str, Any] | None = None) -> None:
    """Compile the estimator kernels before the first sample arrives."""
    from estimation.estimators import ESTIMATOR_NAMES
    from server.live.frames import frame_path  # and the compiled per-frame path of each
    for name in ESTIMATOR_NAMES:
        est = _make_estimator(name, profile, params if name == estimator else {})
        est.process(np.zeros(2), np.zeros(2), np.zeros(2))
        frame_path.warm_up(est)
    from server.live.frames.intervals_adapter import IntervalSource  # its tracker kernel too
    IntervalSource(profile, SAMPLE_TIME_S).process(est.process(*np.zeros((3, 2))),
                                                   *np.zeros((3, 2)))


def run_worker(session, *, stop: threading.Event, ready: Callable[[], None] | None = None,
               **kwargs: Any) -> Worker:
    """Run a worker on an open Zenoh session until ``stop`` is set."""
    membership = Membership(kwargs.pop("worker_id", None) or _default_id())
    worker = Worker(ZenohTransport(session), worker_id=membership.worker_id,
                    membership=membership, **kwargs)
    warm_up(worker.estimator_name, worker.profile, worker.params)
    # The 200,000 objects of numpy, numba and the compiled kernels made a full collection
    # take 0.2-1 s, a stall of every robot's estimates; frozen, they are never scanned.
    gc.freeze()
    worker.start()
    worker.subscribe()
    membership.attach(session)      # after subscribing: the ring already fills
    watch = None
    if worker.store_link is not None:   # sessions left with no estimating worker
        from server.live.failover.watch import EstimationWatch
        watch = EstimationWatch(worker.store_link.store, membership).attach(session).start()
    if ready is not None:
        ready()
    while not stop.wait(0.2):
        pass
    if watch is not None:
        watch.stop()
    worker.call(worker.sharing.leave_all)   # hand the robots over, then stop
    worker.stop()               # recordings flushed and releases sent, then the token goes
    membership.close()
    return worker
