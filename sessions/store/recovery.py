"""Recovery after a crash: live sessions whose recorder died become ``interrupted``.

:func:`sessions.store.open_store` runs :meth:`RecoveryMixin.recover` when it opens the
store; the recorder (:mod:`sessions.recorder`) writes the pid, host and heartbeat it
reads. The transition itself is ``mark_interrupted`` of the composed
:class:`~sessions.store.Store` (:mod:`sessions.store.lifecycle`).
"""

from __future__ import annotations

import os
import socket
from datetime import timedelta

import sqlalchemy as sa

from sessions.models import Session, utcnow
from sessions.store.base import StoreBase

#: A live session whose recorder has not committed for this long is interrupted by recover().
STALE_AFTER_S = 30.0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RecoveryMixin(StoreBase):
    """Finding the sessions a dead recorder left live."""

    def recover(self, stale_after_s: float = STALE_AFTER_S) -> list[int]:
        """Mark live sessions whose recorder died as ``interrupted``; return their ids.

        A recorder on this host whose process is gone is dead at once; any other
        recorder is dead when it has not committed for ``stale_after_s``. Live sessions
        that no recorder has claimed yet are left alone.
        """
        host = socket.gethostname()
        now = utcnow()
        dead: list[tuple[int, float | None]] = []
        with self.read() as s:
            for sess in s.scalars(sa.select(Session).where(Session.status == "live",
                                                           Session.recorder_pid.is_not(None))):
                gone = sess.recorder_host == host and not _pid_alive(sess.recorder_pid)
                beat = sess.recorder_heartbeat_at
                stale = beat is not None and now - beat > timedelta(seconds=stale_after_s)
                if gone or stale:
                    dead.append((sess.id, sess.last_sample_t_s))
        for sid, last in dead:
            self.mark_interrupted(sid, last, reason="recorder stopped")
        return [sid for sid, _ in dead]
