"""Live streaming from Zenoh to the browser: ``/ws/live/{robot_id}``.

The hub subscribes once per process to every robot's keys::

    talus/robots/{robot_id}/samples     sample frames (kind 1), 2 kHz
    talus/robots/{robot_id}/estimates   estimate frames (kind 2), from the worker
    talus/robots/{robot_id}/estimates2  estimate frames with intervals (kind 5)
    talus/robots/{robot_id}/alerts      JSON, safety alerts
    talus/robots/{robot_id}/status      JSON, the worker's and driver's state
    talus/robots/{robot_id}/alive       liveliness token

and keeps the last ``RING_S`` seconds of each robot in ring buffers. Each browser
connection gets decimated frames about every ``TICK_S`` seconds (>= 30 fps): the
samples of each ``BUCKET_S`` interval are reduced to their minimum and maximum (in the
order they occurred) so that a spike shorter than a pixel still shows on the plot.

Frame sent to the browser (compact JSON, one per tick)::

    {"type": "d", "w": BUCKET_S,
     "s": {"t": [bucket starts], "theta": [a0, b0, a1, b1, ...], "theta_ref": [...],
           "tau_robot": [...]},
     "e": {"t": [...], "tau": [...], "lo": [...], "hi": [...], "pas": [...], "act": [...],
           "plo": [...], "phi": [...], "alo": [...], "ahi": [...], "held": [...]},
     "st": {"alive": bool, "rate_hz": float, "gaps": int, "rejected": int, ...}}

Each zig-zag pair ``a_i, b_i`` is drawn at ``t_i`` and ``t_i + w/2``. The bands are one
value per bucket: ``lo`` the minimum of the 95 % interval's lower edge, ``hi`` the
maximum of its upper edge (``plo/phi``, ``alo/ahi``: the passive and active parts'), and
``held`` the share of the bucket's samples held by friction (0 to 1, None unknown). They
come from the kind-5 frames; a robot whose worker sends only kind 2 gets
``tau -+ 1.96 std`` and no held flag. Once a robot has sent kind 5 its kind-2 frames
are ignored for :data:`V2_HOLD_S`, so the two never mix.
Alerts go out as ``{"type": "alert", ...}`` as soon as they arrive; the client sends
``{"type": "phase", "name": "active-1"}`` when the therapist marks a phase so the
per-phase RMS metrics follow it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import APIRouter, FastAPI, WebSocket

from estimation.intervals import Z95
from estimation.metrics import RunningError
from estimation.model import SAMPLE_TIME_S
from server.dashboard.cookie_auth import ws_guard
from server.dashboard.ring import Ring, decimate, interleave
from server.live import wire
from sessions.ids import ROBOT_ID_RE

log = logging.getLogger("talus.live")

KEY_PREFIX = "talus/robots"
RING_S = 30.0          # seconds kept per robot
RATE_HZ = 1.0 / SAMPLE_TIME_S   # 2 kHz

__all__ = ["BUCKET_S", "LiveHub", "Ring", "RobotFeed", "build_frame", "decimate", "live_hub",
           "router", "stream"]

#: Column of each wire field in the rings' plain float rows (the wire's record order; the
#: estimate rows are kind 5's floats then ``held`` as 0/1, NaN unknown).
S = {name: i for i, name in enumerate(wire.SAMPLE_DTYPE.names)}
E = {name: i for i, name in enumerate(wire.ESTIMATE_V2_FIELDS + ("held",))}
#: After a kind-5 frame, kind-2 frames of the same robot are ignored this long (s).
V2_HOLD_S = 2.0
BUCKET_S = 0.010       # decimation interval (about one pixel column of a 10 s plot)
TICK_S = 0.020         # 50 frames per second to each browser


def decode_frame(payload: bytes, kind: int) -> tuple[int, np.ndarray]:
    """``(first_seq, rows)`` of a frame of ``kind`` (1 samples, 2 or 5 estimates) as a plain
    ``(count, n_fields)`` float array (columns :data:`S`, :data:`E`: a kind-2 frame gets
    the interval ``tau -+ 1.96 std`` and ``held`` NaN); :mod:`server.live.wire` checks it
    (FrameError)."""
    if kind == 1:
        frame = wire.decode_samples(payload)
        rec = frame.records
        return frame.first_seq, rec.view("<f8").reshape(len(rec), len(rec.dtype.names))
    if kind == wire.KIND_ESTIMATES_V2:
        frame = wire.decode_estimates_v2(payload)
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
class PhaseMetric:
    """One marked phase's running figures (:class:`estimation.metrics.RunningError`)."""

    name: str
    t_start: float
    error: RunningError = field(default_factory=RunningError)

    def as_dict(self) -> dict:
        """RMSE against the load cell (eq. 4.13) and e (eq. 5.1) so far in the phase."""
        return {"name": self.name, "t_start": self.t_start, "n": self.error.count,
                "rmse_nm": self.error.rmse_nm(), "e_percent": self.error.e_percent()}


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
    v2_until: float = -math.inf     # monotonic time until which kind-2 frames are ignored
    _rate: deque = field(default_factory=lambda: deque(maxlen=64))
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add_samples(self, first_seq: int, rows: np.ndarray) -> None:
        with self.lock:
            if self.expected_seq is not None and first_seq > self.expected_seq:
                self.gaps += first_seq - self.expected_seq
            self.expected_seq = first_seq + rows.shape[0]
            self.samples.extend(rows)
            self._rate.append((time.monotonic(), self.samples.n))

    def add_estimates(self, rows: np.ndarray) -> None:
        with self.lock:
            self.estimates.extend(rows)
            if not self.phases:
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

    def add_alert(self, alert: dict) -> None:
        with self.lock:
            self.alert_serial += 1
            alert = {"serial": self.alert_serial, "received": time.time(), **alert}
            self.alerts.append(alert)

    def mark_phase(self, name: str) -> None:
        with self.lock:
            t = float(self.samples.buf[(self.samples.n - 1) % self.samples.capacity,
                                       S["t_s"]]) if self.samples.n else 0.0
            self.phases.append(PhaseMetric(name=name, t_start=t))
            del self.phases[:-12]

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
            last_t = (float(self.samples.buf[(self.samples.n - 1) % self.samples.capacity,
                                             S["t_s"]]) if self.samples.n else None)
            return {"alive": self.alive, "rate_hz": round(rate, 1), "gaps": self.gaps,
                    "rejected": self.rejected, "last_t_s": last_t, "status": self.status,
                    "phases": [p.as_dict() for p in self.phases]}


class LiveHub:
    """One Zenoh subscription set per process, fanned out to every browser."""

    def __init__(self, zenoh_session=None):
        self.session = zenoh_session
        self.feeds: dict[str, RobotFeed] = {}
        self._lock = threading.Lock()
        self._subs: list = []
        self._loops: set = set()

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
        ]
        return self

    def stop(self) -> None:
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
                rows = decode_frame(payload, wire.KIND_ESTIMATES_V2)[1]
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
        if rid is not None:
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
        if rid is None:
            return
        import zenoh
        self.feed(rid).alive = sample.kind == zenoh.SampleKind.PUT


#: The sample columns the browser plots, in the frame's order (theta, theta_ref, tau_robot).
_SAMPLE_COLS = [S["theta_rad"], S["theta_ref_rad"], S["tau_robot_nm"]]


#: The estimate columns the browser gets, and their names in the frame.
_ESTIMATE_NAMES = ("tau", "lo", "hi", "pas", "act", "plo", "phi", "alo", "ahi", "held")
_ESTIMATE_COLS = [E[c] for c in ("tau_ankle_nm", "tau_ankle_lo_nm", "tau_ankle_hi_nm",
                                 "tau_passive_nm", "tau_active_nm", "tau_passive_lo_nm",
                                 "tau_passive_hi_nm", "tau_active_lo_nm", "tau_active_hi_nm",
                                 "held")]
_BAND_NAMES = ("lo", "hi", "plo", "phi", "alo", "ahi")


def _rounded(x: np.ndarray, digits: int) -> list:
    return [None if not math.isfinite(v) else round(v, digits) for v in x.tolist()]


def _bucket_mean(t: np.ndarray, x: np.ndarray, width_s: float, t_end: float) -> np.ndarray:
    """The mean of ``x`` per bucket, for the buckets :func:`server.dashboard.ring.decimate`
    keeps (those ending by ``t_end``); NaN values are left out, NaN for a bucket of none."""
    b = np.floor(t / width_s).astype(np.int64)
    keep = (b + 1) * width_s <= t_end + 1e-12
    b, x = b[keep], x[keep]
    if b.size == 0:
        return np.empty(0)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(b)) + 1])
    known = np.isfinite(x)
    total = np.add.reduceat(np.where(known, x, 0.0), starts)
    count = np.add.reduceat(known.astype(np.float64), starts)
    return np.where(count > 0, total / np.maximum(count, 1.0), np.nan)


@dataclass
class _Cursor:
    n_s: int = 0
    n_e: int = 0
    t_s: float = -math.inf
    t_e: float = -math.inf
    alert_serial: int = 0


def build_frame(feed: RobotFeed, cur: _Cursor, first: bool = False) -> dict | None:
    """The next decimated frame for one browser, advancing its cursor."""
    with feed.lock:
        if first:
            # Start with the last 10 s so the plot is full at once.
            cur.n_s = max(0, feed.samples.n - int(10 * RATE_HZ))
            cur.n_e = max(0, feed.estimates.n - int(10 * RATE_HZ))
        cur.n_s, s = feed.samples.since(cur.n_s)
        cur.n_e, e = feed.estimates.since(cur.n_e)
    frame: dict = {"type": "d", "w": BUCKET_S}
    # Keep the rows of the last incomplete bucket for the next tick.
    for key, rows, cols, names in (
        ("s", s, _SAMPLE_COLS, ("theta", "theta_ref", "tau_robot")),
        ("e", e, _ESTIMATE_COLS, _ESTIMATE_NAMES),
    ):
        if rows.shape[0] == 0:
            continue
        t = rows[:, 0]   # t_s: the first field of both record kinds
        prev = cur.t_s if key == "s" else cur.t_e
        new = t >= prev
        rows, t = rows[new], t[new]
        if t.size == 0:
            continue
        t_end = math.floor((t[-1] + 1e-9) / BUCKET_S) * BUCKET_S
        data = rows[:, cols]
        starts, a, b = decimate(t, data, BUCKET_S, t_end)
        if key == "s":
            cur.t_s = t_end
            ring_n = cur.n_s
        else:
            cur.t_e = t_end
            ring_n = cur.n_e
        # rows after t_end are re-read next tick
        tail = int(np.sum(t >= t_end))
        if key == "s":
            cur.n_s = ring_n - tail
        else:
            cur.n_e = ring_n - tail
        if starts.size == 0:
            continue
        block = {"t": [round(v, 4) for v in starts.tolist()]}
        for j, name in enumerate(names):
            if key == "e" and name in _BAND_NAMES:     # one envelope value per bucket
                pick = np.fmin if name in ("lo", "plo", "alo") else np.fmax
                block[name] = _rounded(pick(a[:, j], b[:, j]), 4)
            elif key == "e" and name == "held":         # the share of held samples
                block[name] = _rounded(_bucket_mean(t, data[:, j], BUCKET_S, t_end), 3)
            else:
                block[name] = interleave(a, b, j)
        frame[key] = block
    state = feed.state()
    frame["st"] = state
    return frame


def new_alerts(feed: RobotFeed, cur: _Cursor) -> list[dict]:
    with feed.lock:
        out = [a for a in feed.alerts if a["serial"] > cur.alert_serial]
        if feed.alerts:
            cur.alert_serial = feed.alerts[-1]["serial"]
    return out


async def stream(websocket, hub: LiveHub, robot_id: str) -> None:
    """Serve one accepted WebSocket until the browser goes away."""
    feed = hub.feed(robot_id)
    cur = _Cursor()
    await websocket.send_text(json.dumps({"type": "hello", "robot_id": robot_id,
                                          "bucket_s": BUCKET_S, "tick_s": TICK_S,
                                          "alerts": list(feed.alerts)[-10:]}))
    with feed.lock:
        cur.alert_serial = feed.alerts[-1]["serial"] if feed.alerts else 0

    async def reader() -> None:
        while True:
            msg = await websocket.receive_text()
            try:
                data = json.loads(msg)
            except ValueError:
                continue
            if isinstance(data, dict) and data.get("type") == "phase":
                name = str(data.get("name", ""))[:32]
                if name:
                    feed.mark_phase(name)

    read_task = asyncio.create_task(reader())
    first = True
    try:
        next_t = time.monotonic()
        while not read_task.done():
            for alert in new_alerts(feed, cur):
                await websocket.send_text(json.dumps({"type": "alert", **alert}))
            frame = build_frame(feed, cur, first=first)
            first = False
            frame["sent"] = time.time()
            await websocket.send_text(json.dumps(frame, separators=(",", ":")))
            next_t += TICK_S
            delay = next_t - time.monotonic()
            if delay < -1.0:
                next_t = time.monotonic()
            await asyncio.sleep(max(0.0, delay))
    finally:
        read_task.cancel()


# --- the live hub (one per app) and the WebSocket route ---------------------------------

_hub_lock = threading.Lock()


def live_hub(app: FastAPI):
    """The app's :class:`LiveHub`, opened on first use.

    ``server.cli.stack`` (or a test) may set ``app.state.talus_live_hub`` beforehand; else a
    Zenoh session is opened from the settings' Zenoh options.
    """
    with _hub_lock:
        hub = getattr(app.state, "talus_live_hub", None)
        if hub is None:
            hub = LiveHub(_open_zenoh(app.state.talus_web_settings)).start()
            app.state.talus_live_hub = hub
        return hub


def _open_zenoh(settings: Any):
    """The API process's Zenoh session, from TALUS_ZENOH_MODE/CONNECT/LISTEN."""
    import os

    from server.live import zenoh_config

    def env_list(name: str) -> list[str]:
        return [e.strip() for e in os.environ.get(name, "").split(",") if e.strip()]

    return zenoh_config.open_session(os.environ.get("TALUS_ZENOH_MODE", "peer"),
                                     env_list("TALUS_ZENOH_CONNECT"),
                                     env_list("TALUS_ZENOH_LISTEN"),
                                     config_file=os.environ.get("TALUS_ZENOH_CONFIG"))


def router() -> APIRouter:
    """``/ws/live/{robot_id}``: the cookie is checked (and the Origin) before the upgrade."""
    r = APIRouter(include_in_schema=False)

    @r.websocket("/ws/live/{robot_id}")
    async def live_ws(websocket: WebSocket, robot_id: str):
        if await ws_guard(websocket) is None:
            return
        if not ROBOT_ID_RE.fullmatch(robot_id):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        try:
            await stream(websocket, live_hub(websocket.app), robot_id)
        except Exception:  # noqa: BLE001 - a browser going away ends its stream only
            pass

    return r
