"""The live feed's numerics: a fixed-size ring of rows per robot, and the min/max
decimation that turns 2 kHz samples into about one point pair per pixel column.

:func:`decimate` reduces the samples of each ``width_s`` bucket to their minimum and
maximum, in the order they occurred, so a zig-zag through them keeps every spike shorter
than a pixel (:mod:`server.dashboard.live_feed` draws ``a_i`` at ``t_i`` and ``b_i`` at
``t_i + w/2``).
"""

from __future__ import annotations

import math

import numpy as np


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


def interleave(first: np.ndarray, second: np.ndarray, j: int) -> list:
    out = np.empty(2 * first.shape[0])
    out[0::2] = first[:, j]
    out[1::2] = second[:, j]
    return [None if not math.isfinite(v) else round(v, 5) for v in out.tolist()]


def rounded(x: np.ndarray, digits: int) -> list:
    return [None if not math.isfinite(v) else round(v, digits) for v in x.tolist()]


def bucket_mean(t: np.ndarray, x: np.ndarray, width_s: float, t_end: float) -> np.ndarray:
    """The mean of ``x`` per bucket, for the buckets :func:`decimate`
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
