"""Estimation lost: a high-priority alarm from the live feed's own liveliness.

The worker publishes an estimate frame with every sample frame it handles (one per 10 ms
at 2 kHz, 20 samples a frame). The API process's hub (:mod:`server.dashboard.hub`) sees
both streams arrive, so it knows, without any timeout of the worker's status, when the
robot still sends samples but no estimate follows::

    lost  when  samples arrived in the last FRESH_S
                and (no estimate for LOST_AFTER_S   or   no worker token left)
    back  when  an estimate arrives again

``LOST_AFTER_S`` is 0.5 s: fifty missed frames, far above the worker's usual jitter (a
few frames under load), and well inside the 1 s the therapist may wait to learn that the
readouts have stopped. The worker tokens (``talus/workers/*``, the liveliness tokens of
:mod:`server.live.failover.membership`) vanish as soon as Zenoh sees a worker's connection close
(a crash, SIGKILL), which raises the alarm earlier still when the last worker goes.

Only a robot whose estimates the hub has seen is watched: a robot with no worker at all
(a bench feed, a robot with no estimation configured) has nothing to lose. The alarm goes
out as an alert of kind :data:`KIND` (``raised`` with "Estimation stopped", ``cleared``
with "Estimation back"), and :func:`check` returns the transitions so that the stack can
record them as session events (the review page and the report draw them on the time
line).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

KIND = "estimation_lost"
LOST_AFTER_S = 0.5
#: Samples older than this: the robot itself is silent (the robot link alarm's business).
FRESH_S = 0.5
POLL_S = 0.05

LOST_MESSAGE = ("Estimation stopped: no ankle-torque estimate since {since}. The readouts "
                "are frozen and the robot keeps running; the estimation worker restarts "
                "by itself. If it is not back within a minute, stop the robot.")
BACK_MESSAGE = "Estimation back after {gap:.1f} s without estimates."


@dataclass
class EstimationState:
    """What the hub knows of one robot's estimates (on its :class:`RobotFeed`)."""

    last_estimate_mono: float = -1.0    # monotonic time of the last estimate frame (<0: none)
    last_estimate_wall: float | None = None
    last_sample_mono: float = -1.0
    ok: bool | None = None               # None until the first estimate
    lost_wall: float | None = None
    lost_t_s: float | None = None        # the robot's sample time when it was lost

    def as_dict(self, now_wall: float | None = None) -> dict:
        now_wall = time.time() if now_wall is None else now_wall
        age = (None if self.last_estimate_wall is None
               else round(max(0.0, now_wall - self.last_estimate_wall), 1))
        return {"ok": self.ok, "lost_wall": self.lost_wall, "lost_t_s": self.lost_t_s,
                "last_wall": self.last_estimate_wall, "age_s": age}


def check(est: EstimationState, now_mono: float, workers_left: bool | None,
          t_s: float | None, now_wall: float | None = None) -> dict | None:
    """One step for one robot: the alert to send (``raised`` or ``cleared``) or None.

    ``workers_left``: whether any worker token is present (None: the hub does not know);
    ``t_s``: the robot's last sample time, where the interruption starts on the time line.
    """
    now_wall = time.time() if now_wall is None else now_wall
    if est.ok is None:
        return None
    if est.ok:
        samples_flow = now_mono - est.last_sample_mono <= FRESH_S
        silent = now_mono - est.last_estimate_mono > LOST_AFTER_S
        if samples_flow and (silent or workers_left is False):
            est.ok = False
            est.lost_wall = est.last_estimate_wall or now_wall
            est.lost_t_s = t_s
            since = time.strftime("%H:%M:%S", time.localtime(est.lost_wall))
            return {"kind": KIND, "state": "raised", "priority": "high", "t_s": t_s,
                    "message": LOST_MESSAGE.format(since=since)}
        return None
    if now_mono - est.last_estimate_mono <= LOST_AFTER_S and est.last_estimate_wall and \
            est.lost_wall is not None and est.last_estimate_wall > est.lost_wall:
        gap = est.last_estimate_wall - est.lost_wall
        est.ok = True
        alert = {"kind": KIND, "state": "cleared", "priority": "high", "t_s": t_s,
                 "gap_s": round(gap, 1), "since_t_s": est.lost_t_s,
                 "message": BACK_MESSAGE.format(gap=gap)}
        est.lost_wall = est.lost_t_s = None
        return alert
    return None


def session_recorder(store):
    """``fn(robot_id, alert)`` for :attr:`LiveHub.on_estimation`: each transition becomes
    an event of the robot's live session (``estimation_lost`` at the robot's sample time
    where the estimates stopped, ``estimation_back`` where they resumed, with the gap), so
    the review page and the report show the interruption on the session's time line. The
    session is the one live when the estimates stopped: the estimation watch may mark it
    ``interrupted`` meanwhile (2 s), and the event of their return still belongs to it."""
    lost_in: dict[str, int] = {}

    def record(robot_id: str, alert: dict) -> None:
        if alert.get("state") == "raised":
            sess = store.live_session_for_robot(robot_id)
            if sess is None:
                lost_in.pop(robot_id, None)
                return
            lost_in[robot_id] = int(sess["id"])
            store.add_event(sess["id"], "estimation_lost", alert.get("t_s"),
                            {"message": alert.get("message", ""), "priority": "high"})
            return
        sid = lost_in.pop(robot_id, None)
        if sid is not None:
            store.add_event(sid, "estimation_back", alert.get("t_s"),
                            {"gap_s": alert.get("gap_s"), "since_t_s": alert.get("since_t_s"),
                             "message": alert.get("message", "")})

    return record
