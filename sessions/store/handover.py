"""What a worker taking over a robot asks of the store: where the recording stopped, and
whether an interrupted session of the robot should go live again.

Workers share robots by membership (server/live/failover/membership.py). A worker that gains a
robot whose previous worker died reads the last recorded seq of the robot's live session
(:meth:`HandoverMixin.last_recorded`) and continues the recording from the next one. A
session that was ``interrupted`` because no worker estimated its robot (or because its
robot or recorder went away) goes ``live`` again when a worker estimates the robot once
more (:meth:`HandoverMixin.resumable_session`), if that happened recently: an old
interruption stays for the therapist to look at.
"""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import sqlalchemy as sa

from sessions.models import Chunk, Event, Session, utcnow
from sessions.store.base import StoreBase

#: The reason of an interruption marked because no worker estimated the robot.
NO_WORKER_REASON = "no estimating worker"
#: Interruptions a worker undoes by itself when it estimates the robot again.
AUTO_RESUME_REASONS = (NO_WORKER_REASON, "robot gone", "recorder stopped")
#: ... if the interruption is at most this old.
AUTO_RESUME_WITHIN_S = 600.0


class HandoverMixin(StoreBase):
    """Reads for a handover of a robot between workers."""

    def last_recorded(self, session_id: int) -> tuple[int, float] | None:
        """``(seq, record time t_s)`` of the session's last stored sample, or None."""
        with self.read() as s:
            r = s.execute(sa.select(Chunk.seq1, Chunk.t1_s)
                          .where(Chunk.session_id == session_id)
                          .order_by(Chunk.t0_s.desc(), Chunk.id.desc()).limit(1)).first()
        return None if r is None else (int(r.seq1), float(r.t1_s))

    def resumable_session(self, robot_id: str,
                          within_s: float = AUTO_RESUME_WITHIN_S) -> dict[str, Any] | None:
        """The robot's latest session if it is ``interrupted`` for one of
        :data:`AUTO_RESUME_REASONS`, at most ``within_s`` ago; else None."""
        with self.read() as s:
            sess = s.scalar(sa.select(Session).where(Session.robot_id == robot_id)
                            .order_by(Session.id.desc()).limit(1))
            if sess is None or sess.status != "interrupted":
                return None
            ev = s.scalar(sa.select(Event).where(Event.session_id == sess.id,
                                                 Event.kind == "interrupted")
                          .order_by(Event.id.desc()).limit(1))
            if ev is None or (ev.payload or {}).get("reason") not in AUTO_RESUME_REASONS:
                return None
            created = ev.created_at
            if created.tzinfo is None and utcnow().tzinfo is not None:
                created = created.replace(tzinfo=utcnow().tzinfo)
            if utcnow() - created > timedelta(seconds=within_s):
                return None
            return {"id": sess.id, "reason": ev.payload.get("reason")}
