"""The clinic overview's feed: ``/ws/overview``, one tile's worth of state per robot.

Every :data:`TICK_S` (50 frames per second) the browser gets, for every robot the service
knows (seen on Zenoh by the live hub, registered in the store, or with a controller)::

    {"type": "o", "w": 0.1, "robots": [
      {"id": "sim-1", "link": "streaming", "alive": true, "rate_hz": 2000.0,
       "subject": "SIM-01", "session_id": 12,
       "controller": {"mode": "active-2", "k_v_nm_per_rad": 60.0, "b_v_nm_s_per_rad": 5.0,
                      "protocol": null, "phase": "active-2", "seq": 48000,
                      "accepts_commands": true} | null,
       "alerts": [{"kind": "active_torque", "message": "...", "t_s": 12.3}],
       "s": {"t": [bucket starts], "a": [zig-zag of tau_active], "lo": [...], "hi": [...]}}]}

``s`` holds only the buckets (:data:`SPARK_BUCKET_S`) completed since the last frame (the
first frame: the last :data:`SPARK_S` seconds): the active torque estimate (min/max per
bucket, as the live plots) and its band ``tau_active +/- 2 std`` (the ankle torque's std:
the passive part is a function of the measured angle). ``alerts`` are the open ones: the
last message of each kind said ``raised``. ``link`` is the worker's state of the robot
(``streaming``, ``stalled``, ``gone``, ``waiting``) or, without a worker, ``alive`` /
``offline`` from the liveliness token.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import APIRouter, WebSocket

from server.dashboard.cookie_auth import ws_guard
from server.dashboard.live_feed import E, live_hub
from server.dashboard.ring import decimate, interleave

TICK_S = 0.020
SPARK_S = 10.0
SPARK_BUCKET_S = 0.100
SUBJECT_REFRESH_S = 2.0
_CONTROLLER_KEYS = ("mode", "k_v_nm_per_rad", "b_v_nm_s_per_rad", "protocol", "phase", "seq",
                    "accepts_commands")


@dataclass
class _SparkCursor:
    n_e: int = 0
    t_e: float = -math.inf


@dataclass
class _Cursors:
    by_robot: dict[str, _SparkCursor] = field(default_factory=dict)


def open_alerts(alerts) -> list[dict[str, Any]]:
    """The alerts whose kind's last message says ``raised`` (oldest first)."""
    last: dict[str, dict] = {}
    for a in alerts:
        kind = a.get("kind")
        if isinstance(kind, str):
            last[kind] = a
    return [{"kind": k, "message": a.get("message", ""), "t_s": a.get("t_s"),
             "serial": a.get("serial"), "priority": a.get("priority")}
            for k, a in last.items() if a.get("state") == "raised"]


def spark(feed, cur: _SparkCursor, first: bool) -> dict[str, list] | None:
    """The active-torque buckets completed since ``cur`` (see the module docstring)."""
    with feed.lock:
        if first:
            cur.n_e = max(0, feed.estimates.n - int(SPARK_S * 2000))
        n_e, rows = feed.estimates.since(cur.n_e)
    if rows.shape[0] == 0:
        cur.n_e = n_e
        return None
    t = rows[:, E["t_s"]]
    new = t >= cur.t_e
    rows, t = rows[new], t[new]
    if t.size == 0:
        cur.n_e = n_e
        return None
    t_end = math.floor((t[-1] + 1e-9) / SPARK_BUCKET_S) * SPARK_BUCKET_S
    std = rows[:, E["tau_ankle_std_nm"]]
    std = np.where(np.isfinite(std), std, 0.0)
    act = rows[:, E["tau_active_nm"]]
    data = np.column_stack([act, act - 2 * std, act + 2 * std])
    starts, a, b = decimate(t, data, SPARK_BUCKET_S, t_end)
    cur.t_e = t_end
    cur.n_e = n_e - int(np.sum(t >= t_end))          # the open bucket is read again
    if starts.size == 0:
        return None

    def rounded(x: np.ndarray) -> list:
        return [None if not math.isfinite(v) else round(v, 3) for v in x.tolist()]
    return {"t": [round(v, 3) for v in starts.tolist()], "a": interleave(a, b, 0),
            "lo": rounded(np.fmin(a[:, 1], b[:, 1])), "hi": rounded(np.fmax(a[:, 2], b[:, 2]))}


def _link(feed) -> str:
    state = (feed.status or {}).get("state") if feed is not None else None
    if isinstance(state, str) and state:
        return state
    return "alive" if feed is not None and feed.alive else "offline"


def robot_ids(hub, client, store_robots: list[str]) -> list[str]:
    ids = set(hub.feeds) | set(store_robots)
    if client is not None:
        ids |= set(client.states())
    return sorted(ids)


def tiles(hub, client, subjects: dict[str, dict], cursors: _Cursors, ids: list[str]
          ) -> list[dict[str, Any]]:
    """One tile per robot id (see the module docstring)."""
    out = []
    states = client.states() if client is not None else {}
    for rid in ids:
        feed = hub.feeds.get(rid)
        cur = cursors.by_robot.get(rid)
        first = cur is None
        if first:
            cur = cursors.by_robot[rid] = _SparkCursor()
        ctl = states.get(rid)
        who = subjects.get(rid) or {}
        tile: dict[str, Any] = {
            "id": rid, "link": _link(feed), "alive": bool(feed and feed.alive),
            "rate_hz": round(feed.rate_hz(), 1) if feed is not None else 0.0,
            "subject": who.get("code"), "session_id": who.get("session_id"),
            "controller": {k: ctl.get(k) for k in _CONTROLLER_KEYS} if ctl else None,
            "alerts": [],
        }
        if feed is not None:
            with feed.lock:
                alerts = list(feed.alerts)
            tile["alerts"] = open_alerts(alerts)
            # the worker's profile check: a robot that no longer fits its profile
            pc = (feed.status or {}).get("profile_check")
            if isinstance(pc, dict):
                tile["profile"] = {"ok": bool(pc.get("ok")), "summary": str(pc.get("summary",
                                                                                  ""))[:300]}
        if feed is not None:
            s = spark(feed, cur, first)
            if s is not None:
                tile["s"] = s
        out.append(tile)
    return out


def live_subjects(store) -> tuple[dict[str, dict], list[str]]:
    """``{robot_id: {code, session_id}}`` of the live sessions, and the registered robots."""
    if store is None:
        return {}, []
    out: dict[str, dict] = {}
    codes: dict[int, str] = {}
    for sess in store.list_sessions(status="live", limit=1000):
        sid = sess["subject_id"]
        if sid not in codes:
            try:
                codes[sid] = store.get_subject(sid)["code"]
            except Exception:  # noqa: BLE001 - a subject removed meanwhile
                codes[sid] = ""
        out[sess["robot_id"]] = {"code": codes[sid], "session_id": sess["id"]}
    return out, [r["id"] for r in store.list_robots()]


async def stream(websocket, app) -> None:
    """Serve one accepted overview WebSocket until the browser goes away."""
    from server.live.robot.command_client import client_for_app
    hub = live_hub(app)
    try:
        client = client_for_app(app)
    except Exception:  # noqa: BLE001 - no Zenoh for controllers: tiles without them
        client = None
    store = getattr(app.state, "store", None)
    cursors = _Cursors()
    subjects: dict[str, dict] = {}
    registered: list[str] = []
    next_lookup = 0.0

    async def reader() -> None:
        while True:
            await websocket.receive_text()          # nothing to read; notices the close
    read_task = asyncio.create_task(reader())
    try:
        next_t = time.monotonic()
        while not read_task.done():
            now = time.monotonic()
            if now >= next_lookup:
                next_lookup = now + SUBJECT_REFRESH_S
                try:
                    subjects, registered = await asyncio.to_thread(live_subjects, store)
                except Exception:  # noqa: BLE001 - the store is away: keep the last ones
                    pass
            frame = {"type": "o", "sent": time.time(), "w": SPARK_BUCKET_S,
                     "robots": tiles(hub, client, subjects, cursors,
                                     robot_ids(hub, client, registered))}
            await websocket.send_text(json.dumps(frame, separators=(",", ":")))
            next_t += TICK_S
            delay = next_t - time.monotonic()
            if delay < -1.0:
                next_t = time.monotonic()
            await asyncio.sleep(max(0.0, delay))
    finally:
        read_task.cancel()


def router() -> APIRouter:
    """``/ws/overview``: the cookie is checked (and the Origin) before the upgrade."""
    r = APIRouter(include_in_schema=False)

    @r.websocket("/ws/overview")
    async def overview_ws(websocket: WebSocket):
        if await ws_guard(websocket) is None:
            return
        await websocket.accept()
        try:
            await stream(websocket, websocket.app)
        except Exception:  # noqa: BLE001 - a browser going away ends its stream only
            pass

    return r
