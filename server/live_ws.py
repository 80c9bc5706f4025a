"""Live streaming from Zenoh to the browser: ``/ws/live/{robot_id}``.

The hub subscribes once per process to every robot's keys::

    talus/robots/{robot_id}/samples     sample frames (kind 1), 2 kHz
    talus/robots/{robot_id}/estimates   estimate frames (kind 2), from the worker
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
     "e": {"t": [...], "tau": [...], "lo": [...], "hi": [...], "pas": [...], "act": [...]},
     "st": {"alive": bool, "rate_hz": float, "gaps": int, "rejected": int, ...}}

Each zig-zag pair ``a_i, b_i`` is drawn at ``t_i`` and ``t_i + w/2``. ``lo/hi`` are the
bucket's extremes of ``tau - 2 std`` and ``tau + 2 std`` (the confidence band).
Alerts go out as ``{"type": "alert", ...}`` as soon as they arrive; the client sends
``{"type": "phase", "name": "active-1"}`` when the therapist marks a phase so the
per-phase RMS metrics follow it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from server import wire

log = logging.getLogger("talus.live")

ROBOT_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
KEY_PREFIX = "talus/robots"
RING_S = 30.0          # seconds kept per robot
RATE_HZ = 2000.0
BUCKET_S = 0.010       # decimation interval (about one pixel column of a 10 s plot)
TICK_S = 0.020         # 50 frames per second to each browser

def decode_frame(payload: bytes, kind: int) -> tuple[int, np.ndarray]:
    """``(first_seq, rows)`` of a frame of ``kind`` (1 samples, 2 estimates) as a plain
    ``(count, n_fields)`` float array; :mod:`server.wire` checks it (FrameError)."""
    frame = wire.decode_samples(payload) if kind == 1 else wire.decode_estimates(payload)
    rec = frame.records
    return frame.first_seq, rec.view("<f8").reshape(len(rec), len(rec.dtype.names))


class Ring:
    """A fixed-size ring of float64 rows with a monotonic write counter ``n``."""

    def __init__(self, capacity: int, width: int):
        self.buf = np.full((capacity, width), np.nan)
        self.capacity = capacity
        self.n = 0

    def extend(self, rows: np.ndarray) -> None:
        rows = rows[-self.capacity:]
        k = rows.shape[0]
        i = self.n % self.capacity
        first = min(k, self.capacity - i)
        self.buf[i:i + first] = rows[:first]
        if first < k:
            self.buf[:k - first] = rows[first:]
        self.n += k

    def since(self, n0: int) -> tuple[int, np.ndarray]:
        """Rows written after counter ``n0`` (at most the ring), and the new counter."""
        n0 = max(n0, self.n - self.capacity)
        k = self.n - n0
        if k <= 0:
            return self.n, self.buf[:0]
        i = n0 % self.capacity
        if i + k <= self.capacity:
            out = self.buf[i:i + k].copy()
        else:
            out = np.concatenate([self.buf[i:], self.buf[:k - (self.capacity - i)]])
        return self.n, out

    def last(self, k: int) -> np.ndarray:
        return self.since(self.n - k)[1]


@dataclass
class PhaseMetric:
    name: str
    t_start: float
    sq_err: float = 0.0     # sum (tau_hat - tau_ext)^2 where tau_ext is known
    n_ref: int = 0
    sq_hat: float = 0.0     # sum tau_hat^2
    sq_robot: float = 0.0   # sum tau_robot^2
    count: int = 0

    def as_dict(self) -> dict:
        """RMSE against the load cell (eq. 4.13) and e (eq. 5.1) so far in the phase."""
        rmse = math.sqrt(self.sq_err / self.n_ref) if self.n_ref else None
        e = None
        if self.count and self.sq_robot > 0:
            rms_hat = math.sqrt(self.sq_hat / self.count)
            rms_robot = math.sqrt(self.sq_robot / self.count)
            e = abs((rms_hat - rms_robot) / rms_robot) * 100.0
        return {"name": self.name, "t_start": self.t_start, "n": self.count,
                "rmse_nm": rmse, "e_percent": e}


@dataclass
class RobotFeed:
    """What the hub knows of one robot."""

    robot_id: str
    samples: Ring = field(default_factory=lambda: Ring(int(RING_S * RATE_HZ), 6))
    estimates: Ring = field(default_factory=lambda: Ring(int(RING_S * RATE_HZ), 5))
    alive: bool = False
    expected_seq: int | None = None
    gaps: int = 0
    rejected: int = 0
    status: dict = field(default_factory=dict)
    alerts: deque = field(default_factory=lambda: deque(maxlen=50))
    alert_serial: int = 0
    phases: list = field(default_factory=list)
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
            idx = np.searchsorted(s[:, 0], rows[:, 0])
            ok = idx < s.shape[0]
            idx, est = idx[ok], rows[ok]
            match = np.abs(s[idx, 0] - est[:, 0]) < 0.25 / RATE_HZ
            ref = s[idx[match], 5]
            robot = s[idx[match], 3]
            tau = est[match, 1]
            ok = np.isfinite(tau) & np.isfinite(robot) & (est[match, 0] >= ph.t_start)
            fin = ok & np.isfinite(ref)
            ph.sq_err += float(np.sum((tau[fin] - ref[fin]) ** 2))
            ph.n_ref += int(fin.sum())
            ph.sq_hat += float(np.sum(tau[ok] ** 2))
            ph.sq_robot += float(np.sum(robot[ok] ** 2))
            ph.count += int(ok.sum())

    def add_alert(self, alert: dict) -> None:
        with self.lock:
            self.alert_serial += 1
            alert = {"serial": self.alert_serial, "received": time.time(), **alert}
            self.alerts.append(alert)

    def mark_phase(self, name: str) -> None:
        with self.lock:
            t = float(self.samples.buf[(self.samples.n - 1) % self.samples.capacity, 0]) \
                if self.samples.n else 0.0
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
            last_t = (float(self.samples.buf[(self.samples.n - 1) % self.samples.capacity, 0])
                      if self.samples.n else None)
            return {"alive": self.alive, "rate_hz": round(rate, 1), "gaps": self.gaps,
                    "rejected": self.rejected, "last_t_s": last_t, "status": self.status,
                    "phases": [p.as_dict() for p in self.phases]}


def decimate(t: np.ndarray, cols: np.ndarray, width_s: float, t_end: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min/max per ``width_s`` bucket, for buckets that end at or before ``t_end``.

    Returns ``(starts, first, second)``: for each bucket and column, the extreme that
    occurred first and the other one, so a zig-zag through them keeps every spike.
    """
    if t.size == 0:
        return np.empty(0), np.empty((0, cols.shape[1])), np.empty((0, cols.shape[1]))
    b = np.floor(t / width_s).astype(np.int64)
    keep = (b + 1) * width_s <= t_end + 1e-12
    t, cols, b = t[keep], cols[keep], b[keep]
    if t.size == 0:
        return np.empty(0), np.empty((0, cols.shape[1])), np.empty((0, cols.shape[1]))
    starts = np.concatenate([[0], np.flatnonzero(np.diff(b)) + 1])
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(cols, starts, axis=0)
        hi = np.fmax.reduceat(cols, starts, axis=0)
    head = cols[starts]
    lo_first = np.abs(head - lo) <= np.abs(head - hi)
    first = np.where(lo_first, lo, hi)
    second = np.where(lo_first, hi, lo)
    return b[starts] * width_s, first, second


def _interleave(first: np.ndarray, second: np.ndarray, j: int) -> list:
    out = np.empty(2 * first.shape[0])
    out[0::2] = first[:, j]
    out[1::2] = second[:, j]
    return [None if not math.isfinite(v) else round(v, 5) for v in out.tolist()]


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
        return rid if rid and ROBOT_ID_RE.match(rid) else None

    def ingest(self, robot_id: str, channel: str, payload: bytes) -> None:
        """Take one payload of ``channel`` for a robot (Zenoh callback, tests, bench)."""
        f = self.feed(robot_id)
        try:
            if channel == "samples":
                f.add_samples(*decode_frame(payload, 1))
            elif channel == "estimates":
                f.add_estimates(decode_frame(payload, 2)[1])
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
        ("s", s, (1, 4, 3), ("theta", "theta_ref", "tau_robot")),
        ("e", e, None, ("tau", "lo", "hi", "pas", "act")),
    ):
        if rows.shape[0] == 0:
            continue
        t = rows[:, 0]
        prev = cur.t_s if key == "s" else cur.t_e
        new = t >= prev
        rows, t = rows[new], t[new]
        if t.size == 0:
            continue
        t_end = math.floor((t[-1] + 1e-9) / BUCKET_S) * BUCKET_S
        if key == "s":
            data = rows[:, list(cols)]
        else:
            std = np.where(np.isfinite(rows[:, 4]), rows[:, 4], 0.0)
            data = np.column_stack([rows[:, 1], rows[:, 1] - 2 * std, rows[:, 1] + 2 * std,
                                    rows[:, 2], rows[:, 3]])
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
            if key == "e" and name in ("lo", "hi"):
                pick = np.fmin if name == "lo" else np.fmax
                block[name] = [None if not math.isfinite(v) else round(v, 4)
                               for v in pick(a[:, j], b[:, j]).tolist()]
            else:
                block[name] = _interleave(a, b, j)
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
