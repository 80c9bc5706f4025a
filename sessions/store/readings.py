"""The recorded samples of a session: the recorder that writes them, and the reads.

Samples are stored as compressed chunks (:mod:`sessions.chunks`); the reads, the batch
iteration for streaming exports and the min/max decimation for plots are in
:mod:`sessions.samples`, and these methods give them a connection and the phase labels.
:meth:`progress` (a subject's sessions with their metrics) calls ``get_subject`` and
``get_session`` of the composed :class:`~sessions.store.Store`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import sqlalchemy as sa

from sessions import samples
from sessions.errors import NotFound
from sessions.models import Chunk, Session
from sessions.store.base import StoreBase


class ReadingsMixin(StoreBase):
    """The recorder and the sample reads."""

    def recorder(self, session_id: int, **kwargs):
        from sessions.recorder import Recorder
        return Recorder(self, session_id, **kwargs)

    def read_samples(self, session_id: int, t0: float | None = None,
                     t1: float | None = None) -> dict[str, np.ndarray]:
        """All stored samples in ``[t0, t1]`` (``seq``, ``t_s``, channels) plus ``phase``."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            data = samples.read(conn, session_id, t0, t1)
            data["phase"] = samples.phase_labels(data["t_s"], samples.phase_table(conn, session_id))
        return data

    def iter_samples(self, session_id: int, t0: float | None = None, t1: float | None = None
                     ) -> Iterator[dict[str, np.ndarray]]:
        """Like :meth:`read_samples` in batches of about a minute (for streaming exports),
        with the phase as ``phase_code`` (index into ``phase_names``, -1 for none)."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            phases = samples.phase_table(conn, session_id)
            names = [p[1] for p in phases]
            for batch in samples.iter_batches(conn, session_id, t0, t1):
                # phase as codes into names (-1: none); exports.format_rows reads these
                batch["phase_code"] = samples.phase_index(batch["t_s"], phases)
                batch["phase_names"] = names
                yield batch

    def decimated_samples(self, session_id: int, max_points: int, t0: float | None = None,
                          t1: float | None = None) -> dict[str, np.ndarray]:
        """At most ``max_points`` rows over ``[t0, t1]`` keeping every channel's min and max
        per bucket (see :mod:`sessions.samples`), read batch by batch; plus ``phase`` and
        ``decimated`` (a bool: False when the range had at most ``max_points`` samples)."""
        with self.engine.connect() as conn:
            self._check_session(conn, session_id)
            q = sa.select(sa.func.coalesce(sa.func.sum(Chunk.n), 0)).where(
                Chunk.session_id == session_id)
            if t1 is not None:
                q = q.where(Chunk.t0_s <= t1)
            if t0 is not None:
                q = q.where(Chunk.t1_s >= t0)
            n_total = int(conn.scalar(q))
            data: dict[str, Any] = samples.decimate_stream(
                samples.iter_batches(conn, session_id, t0, t1), n_total, max_points)
            data["decimated"] = n_total > max_points
            data["phase"] = samples.phase_labels(data["t_s"], samples.phase_table(conn,
                                                                                  session_id))
        return data

    def phases(self, session_id: int) -> list[tuple[int, str, float, float]]:
        """``(index, mode, t_start_s, t_end_s)`` per phase (see sessions.samples)."""
        with self.engine.connect() as conn:
            return samples.phase_table(conn, session_id)

    @staticmethod
    def _check_session(conn: sa.Connection, session_id: int) -> None:
        if conn.scalar(sa.select(Session.id).where(Session.id == session_id)) is None:
            raise NotFound(f"no session {session_id}")

    def storage_bytes(self, session_id: int) -> int:
        with self.read() as s:
            return int(s.scalar(sa.select(sa.func.coalesce(sa.func.sum(
                sa.func.length(Chunk.data)), 0)).where(Chunk.session_id == session_id)))

    def progress(self, subject_id: int) -> list[dict[str, Any]]:
        """Every session of a subject, oldest first, with phases, events and metrics."""
        self.get_subject(subject_id)
        with self.read() as s:
            ids = s.scalars(sa.select(Session.id).where(Session.subject_id == subject_id)
                            .order_by(Session.started_at, Session.id)).all()
        return [self.get_session(i) for i in ids]
