"""The worker's per-frame work in a few compiled calls (to hold its cost near a bare Zenoh echo's).

A kind-1 frame used to cost the worker about 40 numpy and Python calls between its bytes
and the two estimate payloads (decode, three column copies, the estimator's ``process``
with its checks and output objects, the interval tracker's, the kind-2/kind-6 fill, the
alert comparisons): ~77 us for a one-sample frame, where the numerics take ~3 us.
A :class:`FramePath` does the same in five numba calls and no numpy call on the frame:

1. :meth:`FramePath.scan`: the header (``struct``) and, compiled, the finite check of the
   required fields and the columns ``t, theta, theta_dot, tau_robot`` in one array that
   also holds every output row of the frame;
2. the estimator's own kernel, the very function ``Estimator._run`` calls
   (``kernel(theta, theta_dot, tau_robot, c, *kernel_state, *outputs)``, state in place);
3. its :class:`estimation.intervals.IntervalTracker`'s compiled loop with the proven band
   (:func:`estimation.intervals.interval_run_band`, state in place), as
   ``Estimator.process`` runs it;
4. the kind-2 and kind-6 records straight into the payloads
   (:func:`server.live.frames.intervals_adapter.fill_payloads`: the split and its bands, the
   interval and the proven band);
5. the extremes of the alert signals (:meth:`server.live.frames.alerts.AlertChecker.quiet`), so
   a frame inside every limit walks no sample.

Each compiled function calls only functions of its own file, so numba's on-disk cache
(invalidated per file) never keeps an old copy of another module's arithmetic: steps 2
and 3 are called from Python, the single sources of their numerics. The payloads are the
same bytes as the readable path's (:meth:`IntervalSource.frames` after
``Estimator.process``; tests/server/live/frames/test_compiled_path.py compares them frame by
frame). :func:`for_estimator` gives a path only for an :class:`estimation.base.Estimator`
that runs its compiled kernel and intervals unchanged (no subclass override of
``process``/``_run``) and whose output's point and std are kernel outputs (or no std:
NaN); anything else (a test's fake estimator, ``compiled=False``) keeps the readable
path, and so do frames of kinds 3 and 4, malformed frames (``scan`` says None; the
readable decode names the fault) and the ``--conformal`` recalibration.
"""

from __future__ import annotations

import logging
import struct

import numpy as np
from numba import njit

from estimation.base import Estimator
from estimation.intervals import N_OUT, Z95, IntervalTracker, interval_run_band
from estimation.model import SAMPLE_TIME_S
from server.live import wire
from server.live.frames import fused as _fused
from server.live.frames.intervals_adapter import fill_payloads

log = logging.getLogger("talus.worker")

_HEAD = struct.Struct("<BBHIQ")
_SAMPLE_SIZE = wire.SAMPLE_DTYPE.itemsize                     # 48
_N_FIELDS = len(wire.SAMPLE_FIELDS)                           # float64 per sample record
_N_REQUIRED = len(wire.REQUIRED_SAMPLE_FIELDS)
_HEAD_F8 = wire.HEADER_SIZE // 8                              # the header in float64 slots
_V1_SIZE = wire.ESTIMATE_DTYPE.itemsize
_V3_SIZE = wire.ESTIMATE_V3_DTYPE.itemsize
#: 8-byte words per kind-6 record (its float fields, then the flags).
_V3_WORDS = _V3_SIZE // 8
#: The tracker's outputs per sample: tau, lo, hi, held, min, max (one row each).
TRACKER_ROWS = N_OUT
_SEQ_END = 2 ** 64
#: Alert signals whose extremes :meth:`FramePath.frames` gives, in the order of its stats
#: (three values each: max and min ignoring NaN, 1.0 if any NaN).
STAT_CHANNELS = ("theta", "abs_tau_robot", "abs_tau_active")


@njit(cache=True, nogil=True)
def _columns(payload, n_fields, n_required, n_rows, nan_row):
    """``(-1, cols)``: rows ``t, theta, theta_dot, tau_robot`` of the records, then
    ``n_rows - 4`` rows to fill (row ``nan_row`` NaN, if >= 0); ``(i, empty)`` if record
    ``i`` holds a non-finite required field."""
    f = np.frombuffer(payload, np.uint8).view(np.float64)
    n = (f.size - 2) // n_fields
    for i in range(n):
        r = 2 + n_fields * i
        for j in range(n_required):
            if not np.isfinite(f[r + j]):
                return i, np.empty((0, 0))
    cols = np.empty((n_rows, n))
    for i in range(n):
        r = 2 + n_fields * i
        for j in range(4):
            cols[j, i] = f[r + j]
    if nan_row >= 0:
        cols[nan_row, :] = np.nan
    return -1, cols


@njit(cache=True, nogil=True)
def _extremes(x, use_abs, stats, j):
    """``stats[j:j+3]`` = max and min of ``x`` (or ``|x|``) ignoring NaN, 1.0 if any NaN."""
    hi = -np.inf
    lo = np.inf
    nan = 0.0
    for i in range(x.size):
        v = abs(x[i]) if use_abs else x[i]
        if v != v:
            nan = 1.0
            continue
        hi = max(hi, v)
        lo = min(lo, v)
    stats[j] = hi
    stats[j + 1] = lo
    stats[j + 2] = nan


@njit(cache=True, nogil=True)
def _alert_extremes(theta, tau_robot, v2, stats):
    """The alert signals' extremes (:data:`STAT_CHANNELS`) of a frame and its kind-6
    payload ``v2`` (its ``tau_active_nm``)."""
    m2 = np.frombuffer(v2, np.uint8).view(np.float64)[2:].reshape((theta.size, _V3_WORDS))
    _extremes(theta, False, stats, 0)
    _extremes(tau_robot, True, stats, 3)
    _extremes(m2[:, 3], True, stats, 6)


@njit(cache=True, nogil=True)
def _quiet(stats, bounds):
    """Whether the alerts would walk no sample of a frame whose signals have the extremes
    ``stats`` (:func:`_alert_extremes`): per channel, the min at or above ``bounds[j]``,
    the max at or below ``bounds[j + 1]``, and no NaN unless ``bounds[j + 2]`` allows it
    (:attr:`server.live.frames.alerts.AlertChecker.bounds`, the same verdict as its ``quiet``)."""
    for j in range(0, stats.size, 3):
        if stats[j] > bounds[j + 1] or stats[j + 1] < bounds[j]:
            return False
        if stats[j + 2] != 0.0 and bounds[j + 2] == 0.0:
            return False
    return True


def _header(payload) -> tuple[int, int] | None:
    """``(first_seq, count)`` of a well-formed kind-1 header and length, else None."""
    if type(payload) is not bytes or len(payload) < wire.HEADER_SIZE:
        return None
    version, kind, count, flags, first_seq = _HEAD.unpack_from(payload)
    if (version != wire.VERSION or kind != wire.KIND_SAMPLES or flags != 0
            or not 1 <= count <= wire.MAX_COUNT
            or len(payload) != wire.HEADER_SIZE + count * _SAMPLE_SIZE
            or first_seq + count > _SEQ_END):
        return None
    return first_seq, count


def _output_layout(est: Estimator) -> tuple[int, int] | None:
    """Which kernel outputs are the point and the std (-1: none, NaN), or None."""
    dummies = tuple(np.full(1, float(i)) for i in range(est.n_outputs))
    out = est._output(*dummies)
    tau = [i for i, d in enumerate(dummies) if out.tau_ankle_nm is d]
    std = [i for i, d in enumerate(dummies) if out.tau_ankle_std_nm is d]
    if len(tau) != 1:
        return None
    if std:
        return tau[0], std[0]
    s = np.asarray(out.tau_ankle_std_nm)
    return (tau[0], -1) if s.shape == (1,) and np.isnan(s).all() else None


def for_estimator(est) -> FramePath | None:
    """A :class:`FramePath` for ``est``, or None where the readable path must run."""
    if not isinstance(est, Estimator) or not est.compiled or est.intervals is None:
        return None
    cls = type(est)
    if cls.process is not Estimator.process or cls._run is not Estimator._run:
        return None
    iv = est.intervals
    if type(iv) is not IntervalTracker or not iv.compiled or est.n_outputs < 1:
        return None
    try:
        layout = _output_layout(est)
    except Exception:   # noqa: BLE001 - an estimator we cannot read: the readable path
        return None
    return None if layout is None else FramePath(est, *layout)


class FramePath:
    """One robot's compiled per-frame path for its estimator (module docstring).

    A frame's columns are one array (:func:`_columns`): ``t, theta, theta_dot,
    tau_robot``, the estimator kernel's ``n_outputs`` outputs, the tracker's ``tau, lo,
    hi, held, min, max`` (:data:`TRACKER_ROWS`), then a NaN row for an estimator without
    std."""

    def __init__(self, est: Estimator, tau_index: int, std_index: int):
        self.est = est
        self.n_out = est.n_outputs
        self.tau_row = 4 + tau_index
        self.n_rows = 4 + self.n_out + TRACKER_ROWS + (std_index < 0)
        self.std_row = 4 + std_index if std_index >= 0 else self.n_rows - 1
        self.nan_row = -1 if std_index >= 0 else self.n_rows - 1
        self.stats = np.empty(3 * len(STAT_CHANNELS))
        #: The five steps in one compiled call (server/live/frames/fused.py), or None.
        self.fused = _fused.step_for(est.kernel_name, len(est.kernel_state), self.n_out,
                                     tau_index, self.std_row, self.n_rows, self.nan_row)
        self.rejected = 0     # frames the fused step handed back (non-finite, refused)

    def step(self, payload: bytes, first_seq: int, count: int, k: float, k_se: float,
             bounds: np.ndarray) -> tuple[int, bytearray, bytearray]:
        """A well-formed kind-1 frame (:func:`_header` said ``(first_seq, count)``) from
        its first sample, in one call (:attr:`fused`, which must be there): ``(rc,
        kind-2 payload, kind-6 payload)``, ``rc`` :data:`server.live.frames.fused.QUIET` or
        ``WALK`` (the alerts, limits ``bounds``, must walk the frame), or ``BAD`` /
        ``REFUSED`` with every state unchanged. The same bytes as :meth:`scan` then
        :meth:`frames`."""
        v1 = bytearray(wire.HEADER_SIZE + count * _V1_SIZE)
        v2 = bytearray(wire.HEADER_SIZE + count * _V3_SIZE)
        _HEAD.pack_into(v1, 0, wire.VERSION, wire.KIND_ESTIMATES, count, 0, first_seq)
        _HEAD.pack_into(v2, 0, wire.VERSION, wire.KIND_ESTIMATES_V3, count, 0, first_seq)
        est = self.est
        iv = est.intervals
        rc = self.fused(payload, est.c, *est.kernel_state, iv.c, iv.s, k, k_se, Z95, v1, v2,
                        self.stats, bounds)
        if rc <= _fused.WALK:
            est.samples_seen += count
        else:
            self.rejected += 1
        return rc, v1, v2

    def scan(self, payload) -> tuple[int, int, np.ndarray] | None:
        """``(first_seq, count, columns)`` of a well-formed kind-1 frame whose required
        fields are all finite (what :func:`server.live.wire.decode_samples` accepts of
        kind 1), else None (the readable decode then says what is wrong)."""
        head = _header(payload)
        if head is None:
            return None
        bad, cols = _columns(payload, _N_FIELDS, _N_REQUIRED, self.n_rows, self.nan_row)
        return None if bad >= 0 else (head[0], head[1], cols)

    def frames(self, cols: np.ndarray, skip: int, first_seq: int, k: float, k_se: float
               ) -> tuple[bytes, bytes, np.ndarray, np.ndarray] | None:
        """``(kind-2 payload, kind-6 payload, kind-6 records, alert stats)`` of a frame's
        columns (:meth:`scan`) from sample ``skip`` on (``first_seq`` is that sample's
        seq), as :meth:`IntervalSource.frames` after ``Estimator.process``; None if the
        kernel refused a sample (state unchanged)."""
        if skip:
            cols = cols[:, skip:].copy()
        n = cols.shape[1]
        rows = tuple(cols)
        est = self.est
        iv = est.intervals
        t, theta, theta_dot, tau_robot = rows[:4]
        if est._kernel(theta, theta_dot, tau_robot, est.c, *est.kernel_state,
                       *rows[4:4 + self.n_out]) >= 0:
            return None
        tau, lo, hi, held, mn, mx = rows[4 + self.n_out:4 + self.n_out + TRACKER_ROWS]
        interval_run_band(theta, theta_dot, tau_robot, rows[self.tau_row], iv.c, iv.s, tau,
                          lo, hi, held, mn, mx)
        est.samples_seen += n
        v1 = bytearray(wire.HEADER_SIZE + n * _V1_SIZE)
        v2 = bytearray(wire.HEADER_SIZE + n * _V3_SIZE)
        _HEAD.pack_into(v1, 0, wire.VERSION, wire.KIND_ESTIMATES, n, 0, first_seq)
        _HEAD.pack_into(v2, 0, wire.VERSION, wire.KIND_ESTIMATES_V3, n, 0, first_seq)
        fill_payloads(t, tau, rows[self.std_row], lo, hi, held, mn, mx, theta, k, k_se, Z95,
                      v1, v2)
        _alert_extremes(theta, tau_robot, v2, self.stats)
        p2 = bytes(v2)
        return (bytes(v1), p2, np.frombuffer(p2, wire.ESTIMATE_V3_DTYPE,
                                             offset=wire.HEADER_SIZE), self.stats)


def warm_up(est) -> None:
    """Compile ``est``'s path before the first frame (a copy's state: ``est`` untouched)."""
    path = for_estimator(est)
    if path is None:
        return
    payload = wire.encode_samples(0, [0.0, SAMPLE_TIME_S], 0.0, 0.0, 0.0)
    saved = [a.copy() for a in est.kernel_state], est.intervals.s.copy(), est.samples_seen
    try:
        path.frames(path.scan(payload)[2], 1, 1, 1.0, 0.1)
        if path.fused is not None:
            path.step(payload, 0, 2, 1.0, 0.1, np.zeros(3 * len(STAT_CHANNELS)))
    finally:
        for a, b in zip(est.kernel_state, saved[0], strict=True):
            a[...] = b
        est.intervals.s[...] = saved[1]
        est.samples_seen = saved[2]
