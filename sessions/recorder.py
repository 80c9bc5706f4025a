"""The recorder: appends one robot's 2 kHz stream (samples and estimates) to a session.

::

    rec = Recorder(store, session_id)          # or store.recorder(session_id)
    rec.append(seq, samples, estimates)        # arrays of equal length, any count per call
    rec.flush()                                # commit what is buffered (chunks <= 1 s)
    rec.close()                                # flush and release the session

``samples`` keys: ``t_s`` (required), ``theta_rad``, ``theta_dot_rad_s``,
``tau_robot_nm``, ``theta_ref_rad``, ``tau_ext_nm``; ``estimates`` keys:
``tau_ankle_nm``, ``tau_passive_nm``, ``tau_active_nm``, ``tau_ankle_std_nm`` and the
intervals ``tau_ankle_lo_nm``, ``tau_ankle_hi_nm``, ``held`` (1 held by friction, 0
moving), ``tau_passive_lo_nm``, ``tau_passive_hi_nm``, ``tau_active_lo_nm``,
``tau_active_hi_nm``, and the proven band ``tau_ankle_min_nm``, ``tau_ankle_max_nm``
(:data:`sessions.chunks.ESTIMATE_CHANNELS`). A missing channel is stored as NaN; an unknown
key is refused by name.

``append`` commits by itself once the buffer holds a second of data (2000 samples or
1 s of sample time) or a second of wall time has passed since the last commit, so a
crash loses at most about a second. Each commit writes the chunks, the session's
last sample time and sample count, and the recorder's heartbeat in one transaction.

The recorder claims the session with its host name and process id; after a crash
:meth:`Store.recover` (run by ``open_store``) sees the process gone and marks the
session ``interrupted`` with the time of its last committed sample.

Once the session has been stopped (status ``completed``), data still buffered is
accepted for a grace period of :data:`GRACE_S` (what was in flight when the therapist
pressed stop) and the session's metrics are marked for recomputation; after that
``append`` and ``flush`` return ``False`` and discard the data: the worker should
stop recording and poll for the next live session.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from typing import Any

import numpy as np
import sqlalchemy as sa

from sessions import chunks, partitions
from sessions.errors import Conflict, StoreError
from sessions.models import Chunk, Session, utcnow

#: Seconds after a stop during which in-flight samples are still stored.
GRACE_S = 3.0


class Recorder:
    """Buffer and commit one session's stream (thread-safe)."""

    def __init__(self, store, session_id: int, *, max_chunk_samples: int = chunks.MAX_CHUNK_SAMPLES,
                 flush_interval_s: float = 1.0):
        self.store = store
        self.session_id = int(session_id)
        self.max_chunk_samples = int(max_chunk_samples)
        self.flush_interval_s = float(flush_interval_s)
        self.samples_committed = 0
        self.samples_discarded = 0
        self._lock = threading.Lock()
        self._buf: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = []
        self._buffered = 0
        self._last_flush = time.monotonic()
        self._open = True
        self._live = True
        partitions.ensure_current(store.engine)   # a long-running worker crosses months
        with store.write() as s:
            sess = s.get(Session, self.session_id, with_for_update=True)
            if sess is None:
                raise StoreError(f"no session {self.session_id}")
            if sess.status == "completed":
                raise Conflict(f"session {self.session_id} is completed")
            sess.recorder_host = socket.gethostname()
            sess.recorder_pid = os.getpid()
            sess.recorder_heartbeat_at = utcnow()

    # -- the worker's API -----------------------------------------------------------------

    def append(self, seq: np.ndarray, samples: dict[str, np.ndarray],
               estimates: dict[str, np.ndarray] | None = None) -> bool:
        """Buffer samples; commit when a second of data or wall time has gathered.

        Returns False once the session is no longer accepting data (stopped)."""
        seq_a, t, cols = chunks.normalize(seq, samples, estimates or {})
        with self._lock:
            if not self._open:
                raise StoreError("recorder is closed")
            if seq_a.size:
                self._buf.append((seq_a, t, cols))
                self._buffered += seq_a.size
            span = self._span_s()
            due = (self._buffered >= self.max_chunk_samples or span >= 1.0
                   or time.monotonic() - self._last_flush >= self.flush_interval_s)
            if due and self._buffered:
                self._flush_locked()
            return self._live

    def flush(self) -> bool:
        """Commit everything buffered now. Returns False if the session stopped taking data."""
        with self._lock:
            if self._buffered:
                self._flush_locked()
            return self._live

    def close(self) -> None:
        """Flush and release the session (it stays live; the API stops it)."""
        with self._lock:
            if not self._open:
                return
            try:
                if self._buffered:
                    self._flush_locked()
            finally:
                self._open = False
                with self.store.write() as s:
                    sess = s.get(Session, self.session_id, with_for_update=True)
                    if sess is not None and sess.recorder_pid == os.getpid():
                        sess.recorder_pid = None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------

    def _span_s(self) -> float:
        if not self._buf:
            return 0.0
        return float(self._buf[-1][1][-1] - self._buf[0][1][0]) if self._buffered else 0.0

    def _take(self) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        seq = np.concatenate([b[0] for b in self._buf])
        t = np.concatenate([b[1] for b in self._buf])
        cols = {c: np.concatenate([b[2][c] for b in self._buf]) for c in chunks.CHANNELS}
        self._buf.clear()
        self._buffered = 0
        return seq, t, cols

    def _split(self, t: np.ndarray) -> list[tuple[int, int]]:
        """Chunk bounds: at most ``max_chunk_samples`` and under one second of sample time."""
        bounds = []
        start, n = 0, t.size
        while start < n:
            end = min(start + self.max_chunk_samples, n)
            over = np.searchsorted(t[start:end], t[start] + 1.0, side="left")
            end = start + max(int(over), 1)
            bounds.append((start, end))
            start = end
        return bounds

    def _flush_locked(self) -> None:
        seq, t, cols = self._take()
        rows = []
        for a, b in self._split(t):
            rows.append({"session_id": self.session_id, "seq0": int(seq[a]),
                         "seq1": int(seq[b - 1]), "n": b - a, "t0_s": float(t[a:b].min()),
                         "t1_s": float(t[a:b].max()), "codec": chunks.CODEC,
                         "data": chunks.encode(seq[a:b], t[a:b],
                                               {c: v[a:b] for c, v in cols.items()})})
        now = utcnow()
        try:
            self._commit(rows, seq, t, now)
        except BaseException:
            # keep the data for the next flush (e.g. the database was busy or away)
            self._buf.insert(0, (seq, t, cols))
            self._buffered += int(seq.size)
            raise

    def _commit(self, rows: list[dict[str, Any]], seq: np.ndarray, t: np.ndarray,
                now) -> None:
        with self.store.write() as s:
            sess = s.get(Session, self.session_id, with_for_update=True)
            if sess is None:
                raise StoreError(f"session {self.session_id} disappeared")
            if sess.status == "completed":
                ended = sess.ended_at or now
                if (now - ended).total_seconds() > GRACE_S:
                    self._live = False
                    self.samples_discarded += int(seq.size)
                    return
                sess.metrics_stale = True
            s.execute(sa.insert(Chunk), rows)
            tmax = float(t.max())
            tmin = float(t.min())
            sess.last_sample_t_s = max(sess.last_sample_t_s if sess.last_sample_t_s is not None
                                       else -math.inf, tmax)
            sess.first_sample_t_s = min(sess.first_sample_t_s if sess.first_sample_t_s
                                        is not None else math.inf, tmin)
            sess.n_samples = (sess.n_samples or 0) + int(seq.size)
            sess.recorder_heartbeat_at = now
            sess.recorder_host = socket.gethostname()
            sess.recorder_pid = os.getpid()
        self.samples_committed += int(seq.size)
        self._last_flush = time.monotonic()
