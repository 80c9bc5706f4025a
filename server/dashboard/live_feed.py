"""Live streaming from Zenoh to the browser: ``/ws/live/{robot_id}``.

The hub (:mod:`server.dashboard.hub`) subscribes once per process to every robot's keys::

    talus/robots/{robot_id}/samples     sample frames (kind 1), 2 kHz
    talus/robots/{robot_id}/estimates   estimate frames (kind 2), from the worker
    talus/robots/{robot_id}/estimates2  estimate frames with intervals (kind 6, or 5)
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
           "plo": [...], "phi": [...], "alo": [...], "ahi": [...], "held": [...],
           "min": [...], "max": [...]},
     "st": {"alive": bool, "rate_hz": float, "gaps": int, "rejected": int, ...}}

Each zig-zag pair ``a_i, b_i`` is drawn at ``t_i`` and ``t_i + w/2``. The bands are one
value per bucket: ``lo`` the minimum of the 95 % interval's lower edge, ``hi`` the
maximum of its upper edge (``plo/phi``, ``alo/ahi``: the passive and active parts'),
``min/max`` the same of the proven band (what the robot's data prove while the joint is
held; the interval while it moves; None where the worker sent none: kind 5 or kind 2), and
``held`` the share of the bucket's samples held by friction (0 to 1, None unknown). They
come from the kind-6 frames (kind 5 from an older worker); a robot whose worker sends only
kind 2 gets ``tau -+ 1.96 std`` and no held flag. Once a robot has sent kind 5 or 6 its
kind-2 frames are ignored for :data:`V2_HOLD_S`, so the two never mix.
Alerts go out as ``{"type": "alert", ...}`` as soon as they arrive; the client sends
``{"type": "phase", "name": "active-1"}`` when the therapist marks a phase so the
per-phase RMS metrics follow it, ``{"type": "recording", "state": "start"}`` when a
recording starts (the phase list starts afresh: a phase highlighted before Start is then
the recording's first, shown once) and ``{"type": "recording", "state": "stop"}``
when it stops (the running figures stop: the page shows the stored ones).

The socket's user is checked again every :data:`RECHECK_S` seconds and before every
message is acted on: an account disabled, logged out (its tokens revoked), given another
role or whose token expired closes the socket (code 1008) at once, wherever that
happened (any API process: the check reads the store), so no stream outlives the right
to see it and no phase is marked after it.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass

import numpy as np
from fastapi import APIRouter, WebSocket
from starlette.concurrency import run_in_threadpool

from server.auth.security import POLICY
from server.dashboard.cookie_auth import cookie_user, ws_guard
from server.dashboard.hub import (
    KEY_PREFIX,
    RATE_HZ,
    RING_S,
    V2_HOLD_S,
    E,
    LiveHub,
    RobotFeed,
    S,
    decode_frame,
    live_hub,
)
from server.dashboard.quota import QuotaExceeded, may_see, quota
from server.dashboard.ring import Ring, bucket_mean, decimate, interleave, rounded
from sessions.ids import ROBOT_ID_RE

# E, S, KEY_PREFIX, RATE_HZ, RING_S, V2_HOLD_S and decode_frame live in server.dashboard.hub
# and stay importable from here.
__all__ = ["BUCKET_S", "E", "KEY_PREFIX", "RATE_HZ", "RING_S", "S", "V2_HOLD_S", "LiveHub",
           "Ring", "RobotFeed", "build_frame", "decimate", "decode_frame", "live_hub", "router",
           "stream"]

BUCKET_S = 0.010       # decimation interval (about one pixel column of a 10 s plot)
TICK_S = 0.020         # 50 frames per second to each browser
#: how often an open socket's user is checked again (a store read; a message is acted on
#: only after its own check)
RECHECK_S = 0.5
#: the close reason a browser gets when its user may no longer stream
ENDED = "the session ended or the account changed: log in again"


#: The sample columns the browser plots, in the frame's order (theta, theta_ref, tau_robot).
_SAMPLE_COLS = [S["theta_rad"], S["theta_ref_rad"], S["tau_robot_nm"]]


#: The estimate columns the browser gets, and their names in the frame.
_ESTIMATE_NAMES = ("tau", "lo", "hi", "pas", "act", "plo", "phi", "alo", "ahi", "held",
                   "min", "max")
_ESTIMATE_COLS = [E[c] for c in ("tau_ankle_nm", "tau_ankle_lo_nm", "tau_ankle_hi_nm",
                                 "tau_passive_nm", "tau_active_nm", "tau_passive_lo_nm",
                                 "tau_passive_hi_nm", "tau_active_lo_nm", "tau_active_hi_nm",
                                 "held", "tau_ankle_min_nm", "tau_ankle_max_nm")]
#: Band edges: one envelope value per bucket (the lower edges' minimum, the upper's maximum).
_LOWER_EDGES = ("lo", "plo", "alo", "min")
_BAND_NAMES = _LOWER_EDGES + ("hi", "phi", "ahi", "max")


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
                pick = np.fmin if name in _LOWER_EDGES else np.fmax
                block[name] = rounded(pick(a[:, j], b[:, j]), 4)
            elif key == "e" and name == "held":         # the share of held samples
                block[name] = rounded(bucket_mean(t, data[:, j], BUCKET_S, t_end), 3)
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


async def stream(websocket, hub: LiveHub, robot_id: str, may_mark: bool = True,
                 on_refused=None, recheck=None) -> None:
    """Serve one accepted WebSocket until the browser goes away.

    ``may_mark``: whether this user's role may mark phases (``session:run``); a phase
    message from anyone else is dropped, answered ``{"type": "error", ...}``, and
    reported to ``on_refused(message)`` (the audit log). ``recheck``: an async callable
    that is False once the user may no longer stream (then the socket is closed with
    code 1008); awaited every :data:`RECHECK_S` and before each message is acted on."""
    feed = hub.feed(robot_id)
    cur = _Cursor()
    await websocket.send_text(json.dumps({"type": "hello", "robot_id": robot_id,
                                          "bucket_s": BUCKET_S, "tick_s": TICK_S,
                                          "alerts": list(feed.alerts)[-10:]}))
    with feed.lock:
        cur.alert_serial = feed.alerts[-1]["serial"] if feed.alerts else 0

    async def allowed() -> bool:
        return recheck is None or bool(await recheck())

    async def reader() -> bool:
        """Until the browser goes away (None) or its user may no longer stream (False)."""
        while True:
            msg = await websocket.receive_text()
            try:
                data = json.loads(msg)
            except ValueError:
                continue
            if isinstance(data, dict) and data.get("type") in ("phase", "recording"):
                if not await allowed():
                    return False
                if not may_mark:  # roles hold on every message
                    if on_refused is not None:
                        on_refused(data)
                    await websocket.send_text(json.dumps({
                        "type": "error", "detail": "your role may not mark phases"}))
                    continue
                if data["type"] == "recording":
                    feed.recording(str(data.get("state", "")))
                    continue
                name = str(data.get("name", ""))[:32]
                if name:
                    feed.mark_phase(name)

    read_task = asyncio.create_task(reader())
    first = True
    try:
        next_t = next_check = time.monotonic()
        while not read_task.done():
            if recheck is not None and time.monotonic() >= next_check:
                next_check = time.monotonic() + RECHECK_S
                if not await allowed():
                    break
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
        ended = not read_task.done() or read_task.exception() is None
        if ended:   # the user may no longer stream (a gone browser raises in the reader)
            await websocket.close(code=1008, reason=ENDED)
    finally:
        read_task.cancel()


# --- the live hub (one per app) and the WebSocket route ---------------------------------

@dataclass(frozen=True)
class _Who:
    """The cookie's user, as :func:`sessions.audit.record` names who did something."""

    id: int
    username: str | None


def router() -> APIRouter:
    """``/ws/live/{robot_id}``: the cookie is checked (and the Origin) before the upgrade."""
    r = APIRouter(include_in_schema=False)

    @r.websocket("/ws/live/{robot_id}")
    async def live_ws(websocket: WebSocket, robot_id: str):
        user = await ws_guard(websocket)
        if user is None:
            return
        app = websocket.app
        # only a robot that exists and the role may see, within the caps
        if not ROBOT_ID_RE.fullmatch(robot_id) or not may_see(app, user, "live", robot_id):
            await websocket.close(code=1008)
            return
        settings = app.state.talus_web_settings
        try:
            lease = quota(app, "live", settings.live_streams_per_user,
                          settings.live_streams_total).lease(user["sub"])
        except QuotaExceeded:
            await websocket.close(code=1013)   # try again later
            return
        store = getattr(app.state, "store", None)
        who = _Who(int(user["sub"]), user.get("username"))
        if store is not None:
            store.audit(who, "stream", f"robot:{robot_id}", {"role": user.get("role")})

        def refused(message: dict) -> None:
            if store is not None:
                store.audit(who, "refused", f"robot:{robot_id}",
                            {"message": str(message.get("type"))[:16],
                             "role": user.get("role")})

        role = user.get("role")

        async def recheck() -> bool:
            """The cookie's token still valid, the account enabled, its role unchanged."""
            now = await run_in_threadpool(cookie_user, websocket)
            return now is not None and now.get("role") == role

        hub = live_hub(app)
        try:
            await websocket.accept()
            await stream(websocket, hub, robot_id, may_mark=role in POLICY["session:run"],
                         on_refused=refused, recheck=recheck)
        except Exception:  # noqa: BLE001 - a browser going away ends its stream only
            pass
        finally:
            lease.release()
            hub.drop_if_unused(robot_id)

    return r
