"""The per-process hub of the live feed: one Zenoh subscription set, a ring buffer per robot.

:class:`LiveHub` subscribes to every robot's keys (``talus/robots/{robot_id}/...``, listed
in :mod:`server.dashboard.live_feed`), decodes their frames (:func:`decode_frame`) and keeps
the last ``RING_S`` seconds of each robot in a :class:`RobotFeed`; :func:`live_hub` is the
app's hub, opened on first use. The browser side (decimated frames, the websocket) is
:mod:`server.dashboard.live_feed`; :mod:`server.dashboard.quota` asks the hub whether a
robot is known, which is why the hub lives here and not there.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import FastAPI

from estimation.intervals import Z95
from estimation.model import SAMPLE_TIME_S
from server.dashboard import estimation_alarm
from server.dashboard.estimation_alarm import EstimationState
from server.dashboard.live_metrics import PhaseMetric
from server.dashboard.ring import Ring
from server.live import wire
from sessions.ids import ROBOT_ID_RE

log = logging.getLogger("talus.live")

KEY_PREFIX = "talus/robots"
RING_S = 30.0          # seconds kept per robot
RATE_HZ = 1.0 / SAMPLE_TIME_S   # 2 kHz

__all__ = ["E", "KEY_PREFIX", "LiveHub", "RATE_HZ", "RING_S", "RobotFeed", "S", "V2_HOLD_S",
           "decode_frame", "live_hub"]

#: Column of each wire field in the rings' plain float rows (the wire's record order; the
#: estimate rows are kind 6's floats, the proven band NaN where a frame has none, then
#: ``held`` as 0/1, NaN unknown).
S = {name: i for i, name in enumerate(wire.SAMPLE_DTYPE.names)}
E = {name: i for i, name in enumerate(wire.ESTIMATE_V3_FIELDS + ("held",))}
#: After a kind-5 or kind-6 frame, kind-2 frames of the same robot are ignored this long (s).
V2_HOLD_S = 2.0


def decode_frame(payload: bytes, kind: int) -> tuple[int, np.ndarray]:
    """``(first_seq, rows)`` of a frame of ``kind`` (1 samples, 2 estimates, 5 or 6
    estimates with intervals: either of the two is taken for the other, as both come on
    ``estimates2``) as a plain ``(count, n_fields)`` float array (columns :data:`S`,
    :data:`E`: a kind-2 frame gets the interval ``tau -+ 1.96 std``, no proven band and
    ``held`` NaN; a kind-5 frame no proven band); :mod:`server.live.wire` checks it
    (FrameError)."""
    if kind == 1:
        frame = wire.decode_samples(payload)
        rec = frame.records
        return frame.first_seq, rec.view("<f8").reshape(len(rec), len(rec.dtype.names))
    if kind in wire.INTERVAL_KINDS:
        frame = wire.decode_interval_estimates(payload)
        rec = frame.records
        rows = np.empty((len(rec), len(E)))
        rows[:, :-1] = rec.view("<f8").reshape(len(rec), len(rec.dtype.names))[:, :-1]
        rows[:, -1] = wire.held_flags(rec)
        return frame.first_seq, rows
    frame = wire.decode_estimates(payload)
    rec = frame.records
    rows = np.full((len(rec), len(E)), np.nan)
    rows[:, :len(rec.dtype.names)] = rec.view("<f8").reshape(len(rec), len(rec.dtype.names))
    half = Z95 * rows[:, E["tau_ankle_std_nm"]]
    rows[:, E["tau_ankle_lo_nm"]] = rows[:, E["tau_ankle_nm"]] - half
    rows[:, E["tau_ankle_hi_nm"]] = rows[:, E["tau_ankle_nm"]] + half
    return frame.first_seq, rows


@dataclass
class RobotFeed:
    """What the hub knows of one robot."""

    robot_id: str
    samples: Ring = field(default_factory=lambda: Ring(int(RING_S * RATE_HZ), len(S)))
    estimates: Ring = field(default_factory=lambda: Ring(int(RING_S * RATE_HZ), len(E)))
    alive: bool = False
    expected_seq: int | None = None
    gaps: int = 0
    rejected: int = 0
    status: dict = field(default_factory=dict)
    alerts: deque = field(default_factory=lambda: deque(maxlen=50))
    alert_serial: int = 0
    phases: list = field(default_factory=list)
    #: False after a recording stopped: the phases' running figures stay as they were.
    phases_running: bool = True
    notice: dict = field(default_factory=dict)   # what the stack says happened (LiveHub.notify)
    v2_until: float = -math.inf     # monotonic time until which kind-2 frames are ignored
    #: whether estimates follow the samples (:mod:`server.dashboard.estimation_alarm`)
    est: EstimationState = field(default_factory=EstimationState)
    _rate: deque = field(default_factory=lambda: deque(maxlen=64))
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add_samples(self, first_seq: int, rows: np.ndarray) -> None:
        with self.lock:
            if self.expected_seq is not None and first_seq > self.expected_seq:
                self.gaps += first_seq - self.expected_seq
            self.expected_seq = first_seq + rows.shape[0]
            self.samples.extend(rows)
            now = time.monotonic()
            self._rate.append((now, self.samples.n))
            self.est.last_sample_mono = now

    def add_estimates(self, rows: np.ndarray) -> None:
        with self.lock:
            self.estimates.extend(rows)
            self.est.last_estimate_mono = time.monotonic()
            self.est.last_estimate_wall = time.time()
            if self.est.ok is None:
                self.est.ok = True
            if not self.phases or not self.phases_running:
                return
            # Per-phase RMS error of the estimate against tau_ext (load cell / truth).
            ph = self.phases[-1]
            s = self.samples.last(min(self.samples.n, 4 * rows.shape[0] + 64))
            if s.shape[0] == 0:
                return
            t_s = s[:, S["t_s"]]
            idx = np.searchsorted(t_s, rows[:, E["t_s"]])
            ok = idx < s.shape[0]
            idx, est = idx[ok], rows[ok]
            match = np.abs(t_s[idx] - est[:, E["t_s"]]) < 0.25 / RATE_HZ
            match &= est[:, E["t_s"]] >= ph.t_start
            matched = s[idx[match]]
            ph.error.add(est[match, E["tau_ankle_nm"]], matched[:, S["tau_robot_nm"]],
                         matched[:, S["tau_ext_nm"]])
            ph.add_interval(est[match, E["held"]], est[match, E["tau_ankle_lo_nm"]],
                            est[match, E["tau_ankle_hi_nm"]], matched[:, S["tau_ext_nm"]])

    def add_alert(self, alert: dict) -> None:
        with self.lock:
            self.alert_serial += 1
            alert = {"serial": self.alert_serial, "received": time.time(), **alert}
            self.alerts.append(alert)

    def mark_phase(self, name: str) -> None:
        with self.lock:
            t = self.newest_t_s() or 0.0
            self.phases.append(PhaseMetric(name=name, t_start=t))
            self.phases_running = True
            del self.phases[:-12]

    def recording(self, state: str) -> None:
        """A recording starts or stops.

        Start: the phase list starts afresh with the phase the robot is in (the last one
        marked, unless a recording stopped since), its figures from now: that phase is
        the recording's first. Stop: the running figures freeze."""
        with self.lock:
            if state == "start":
                last = self.phases[-1] if self.phases and self.phases_running else None
                t = self.newest_t_s() or 0.0
                self.phases = [PhaseMetric(name=last.name, t_start=t)] if last else []
                self.phases_running = True
            elif state == "stop":
                self.phases_running = False

    def rate_hz(self) -> float:
        with self.lock:
            if len(self._rate) < 2:
                return 0.0
            now = time.monotonic()
            t1, n1 = self._rate[-1]
            if now - t1 > 1.0:
                return 0.0
            t0, n0 = self._rate[0]
            return (n1 - n0) / (t1 - t0) if t1 > t0 else 0.0

    def state(self) -> dict:
        rate = self.rate_hz()
        with self.lock:
            last_t = self.newest_t_s()
            return {"alive": self.alive, "rate_hz": round(rate, 1), "gaps": self.gaps,
                    "rejected": self.rejected, "last_t_s": last_t, "status": self.status,
                    "phases": [p.as_dict() for p in self.phases], "notice": self.notice,
                    "estimation": self.est.as_dict()}

    def newest_t_s(self) -> float | None:
        """The newest sample's time (the lock held), None before the first."""
        if not self.samples.n:
            return None
        return float(self.samples.buf[(self.samples.n - 1) % self.samples.capacity, S["t_s"]])


class LiveHub:
    """One Zenoh subscription set per process, fanned out to every browser."""

    #: Seconds between two sweeps of the feeds of robots no longer admitted.
    PRUNE_S = 10.0

    def __init__(self, zenoh_session=None, admit=None):
        self.session = zenoh_session
        #: The robots Zenoh messages may make a feed for (``robot_id in admit``; a
        #: :class:`server.live.roster.Roster`), None: any. A made-up robot id costs nothing.
        self.admit = admit
        self._pruned_at = time.monotonic()
        self.feeds: dict[str, RobotFeed] = {}
        self._lock = threading.Lock()
        self._subs: list = []
        self._loops: set = set()
        #: live worker tokens (``talus/workers/*``); None until the first one is seen
        self.workers: set[str] | None = None
        #: ``fn(robot_id, alert)`` for each estimation-lost transition (the stack records
        #: it as a session event)
        self.on_estimation: list = []
        self._stop = threading.Event()
        self._watch: threading.Thread | None = None

    # -- Zenoh side ---------------------------------------------------------------
    def start(self) -> LiveHub:
        if self.session is None:
            return self
        s = self.session
        self._subs = [
            s.declare_subscriber(f"{KEY_PREFIX}/*/samples", self._on_samples),
            s.declare_subscriber(f"{KEY_PREFIX}/*/estimates", self._on_estimates),
            s.declare_subscriber(f"{KEY_PREFIX}/*/estimates2", self._on_estimates2),
            s.declare_subscriber(f"{KEY_PREFIX}/*/alerts", self._on_alert),
            s.declare_subscriber(f"{KEY_PREFIX}/*/status", self._on_status),
            s.liveliness().declare_subscriber(f"{KEY_PREFIX}/*/alive", self._on_alive,
                                              history=True),
            s.liveliness().declare_subscriber("talus/workers/*", self._on_worker,
                                              history=True),
        ]
        self._watch = threading.Thread(target=self._watch_estimation, daemon=True,
                                       name="talus-estimation-alarm")
        self._watch.start()
        return self

    def check_estimation(self, now_mono: float | None = None) -> list[tuple[str, dict]]:
        """Raise or clear each robot's estimation-lost alarm (see
        :mod:`server.dashboard.estimation_alarm`); returns the transitions."""
        now_mono = time.monotonic() if now_mono is None else now_mono
        workers_left = None if self.workers is None else bool(self.workers)
        out = []
        for rid, f in list(self.feeds.items()):
            with f.lock:
                alert = estimation_alarm.check(f.est, now_mono, workers_left, f.newest_t_s())
            if alert is None:
                continue
            f.add_alert(alert)
            out.append((rid, alert))
            for fn in self.on_estimation:
                try:
                    fn(rid, alert)
                except Exception as exc:  # noqa: BLE001 - recording it must not stop the alarm
                    log.warning("robot %s: estimation event not recorded: %r", rid, exc)
        return out

    def _watch_estimation(self) -> None:
        while not self._stop.wait(estimation_alarm.POLL_S):
            self.check_estimation()

    def stop(self) -> None:
        self._stop.set()
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []

    def feed(self, robot_id: str) -> RobotFeed:
        with self._lock:
            f = self.feeds.get(robot_id)
            if f is None:
                f = self.feeds[robot_id] = RobotFeed(robot_id)
            return f

    def notify(self, robot_id: str, message: str) -> None:
        """A status message for the robot's live page (a worker restarted, a session
        interrupted); it shows in the frames' ``st.notice`` until the next one."""
        f = self.feed(robot_id)
        with f.lock:
            f.notice = {"message": message, "wall_time": round(time.time(), 3)}

    def known(self, robot_id: str) -> bool:
        """Whether this robot has been heard of on Zenoh (data, status or liveliness)."""
        f = self.feeds.get(robot_id)
        return f is not None and bool(f.alive or f.samples.n or f.estimates.n or f.status
                                      or f.alerts)

    def drop_if_unused(self, robot_id: str) -> None:
        """Free the feed a browser made for a robot that has sent nothing."""
        with self._lock:
            f = self.feeds.get(robot_id)
            if f is not None and not self.known(robot_id):
                del self.feeds[robot_id]

    def prune(self) -> list[str]:
        """Free the feeds of robots no longer admitted (the roster forgot them)."""
        self._pruned_at = time.monotonic()
        if self.admit is None:
            return []
        refresh = getattr(self.admit, "refresh", None)
        if refresh is not None:
            refresh()
        with self._lock:
            gone = [rid for rid in self.feeds if rid not in self.admit]
            for rid in gone:
                del self.feeds[rid]
        return gone

    def _admitted(self, robot_id: str) -> bool:
        if self.admit is None:
            return True
        if time.monotonic() - self._pruned_at > self.PRUNE_S:
            self.prune()
        return robot_id in self.feeds or robot_id in self.admit

    def robots(self) -> list[dict]:
        return [{"robot_id": rid, **{k: v for k, v in f.state().items()
                                      if k in ("alive", "rate_hz")}}
                for rid, f in sorted(self.feeds.items())]

    @staticmethod
    def _robot_of(sample) -> str | None:
        parts = str(sample.key_expr).split("/")
        rid = parts[2] if len(parts) >= 4 else None
        return rid if rid and ROBOT_ID_RE.fullmatch(rid) else None

    def ingest(self, robot_id: str, channel: str, payload: bytes) -> None:
        """Take one payload of ``channel`` for a robot (Zenoh callback, tests, bench)."""
        f = self.feed(robot_id)
        try:
            if channel == "samples":
                f.add_samples(*decode_frame(payload, 1))
            elif channel == "estimates":
                if time.monotonic() >= f.v2_until:
                    f.add_estimates(decode_frame(payload, wire.KIND_ESTIMATES)[1])
            elif channel == "estimates2":
                rows = decode_frame(payload, wire.KIND_ESTIMATES_V3)[1]
                f.v2_until = time.monotonic() + V2_HOLD_S
                f.add_estimates(rows)
            elif channel == "alerts":
                alert = json.loads(payload)
                f.add_alert(alert if isinstance(alert, dict) else {"message": str(alert)})
            elif channel == "status":
                status = json.loads(payload)
                if isinstance(status, dict):
                    with f.lock:
                        f.status = status
        except ValueError as exc:  # wire.FrameError, bad JSON
            with f.lock:
                f.rejected += 1
            log.debug("robot %s: %s frame rejected: %s", robot_id, channel, exc)

    def _on(self, channel: str, sample) -> None:
        rid = self._robot_of(sample)
        if rid is not None and self._admitted(rid):
            self.ingest(rid, channel, sample.payload.to_bytes())

    def _on_samples(self, sample) -> None:
        self._on("samples", sample)

    def _on_estimates(self, sample) -> None:
        self._on("estimates", sample)

    def _on_estimates2(self, sample) -> None:
        self._on("estimates2", sample)

    def _on_alert(self, sample) -> None:
        self._on("alerts", sample)

    def _on_status(self, sample) -> None:
        self._on("status", sample)

    def _on_alive(self, sample) -> None:
        rid = self._robot_of(sample)
        if rid is None or not self._admitted(rid):
            return
        import zenoh
        self.feed(rid).alive = sample.kind == zenoh.SampleKind.PUT

    def _on_worker(self, sample) -> None:
        import zenoh
        parts = str(sample.key_expr).split("/")
        if len(parts) != 3:
            return
        workers = set(self.workers or ())
        (workers.add if sample.kind == zenoh.SampleKind.PUT else workers.discard)(parts[2])
        self.workers = workers


_hub_lock = threading.Lock()


def live_hub(app: FastAPI):
    """The app's :class:`LiveHub`, opened on first use.

    ``server.cli.stack`` (or a test) may set ``app.state.talus_live_hub`` beforehand; else a
    Zenoh session is opened from the settings' Zenoh options.
    """
    with _hub_lock:
        hub = getattr(app.state, "talus_live_hub", None)
        if hub is None:
            hub = LiveHub(_open_zenoh(app.state.talus_web_settings),
                          admit=getattr(app.state, "talus_robot_roster", None)).start()
            store = getattr(app.state, "store", None)
            if store is not None:
                hub.on_estimation.append(estimation_alarm.session_recorder(store))
            app.state.talus_live_hub = hub
        return hub


def _open_zenoh(settings: Any):
    """The API process's Zenoh session, from TALUS_ZENOH_MODE/CONNECT/LISTEN/CONFIG."""
    from server.live.transport import zenoh_config
    return zenoh_config.open_from_env("live feed")


