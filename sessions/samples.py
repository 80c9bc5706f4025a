"""Reading stored samples back: by time range, in batches, and decimated for plotting.

Decimation keeps spikes: the range is cut into ``max_points // 2`` buckets of equal
sample count, and each bucket yields two rows, the first at the bucket's first
sample time and the second at its last. For every channel independently the two
rows carry the bucket's minimum and maximum, in the order they occur, so a plot
through the rows passes through every extreme. The interval channels are bands, not
lines: both rows of a bucket carry the minimum of a lower edge (``*_lo_nm``, and the proven
band's ``tau_ankle_min_nm``) and the maximum of an upper edge (``*_hi_nm``,
``tau_ankle_max_nm``), so the band drawn holds every sample's interval, and ``held``
becomes the share of the bucket's samples held by friction (0 to 1).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence

import numpy as np
import sqlalchemy as sa

from sessions import chunks
from sessions.models import Chunk, Phase

COLUMNS = ("seq", "t_s") + chunks.CHANNELS
#: Band edges, decimated to the bucket's envelope: the minimum of a lower edge, the maximum
#: of an upper one (the 95 % intervals' and the proven band's).
_LOWER_EDGES = tuple(c for c in chunks.INTERVAL_CHANNELS if c.endswith("_lo_nm")) \
    + ("tau_ankle_min_nm",)
_UPPER_EDGES = tuple(c for c in chunks.INTERVAL_CHANNELS if c.endswith("_hi_nm")) \
    + ("tau_ankle_max_nm",)
_ENVELOPE = _LOWER_EDGES + _UPPER_EDGES
#: Chunks decoded per batch when streaming (about a minute of data at 2 kHz).
BATCH_CHUNKS = 60


def _empty() -> dict[str, np.ndarray]:
    out = {"seq": np.zeros(0, dtype=np.int64), "t_s": np.zeros(0)}
    out.update({c: np.zeros(0, dtype=np.float32) for c in chunks.CHANNELS})
    return out


def _concat(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if not parts:
        return _empty()
    return {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}


def iter_batches(conn: sa.Connection, session_id: int, t0: float | None = None,
                 t1: float | None = None, batch_chunks: int = BATCH_CHUNKS
                 ) -> Iterator[dict[str, np.ndarray]]:
    """Decoded samples of a session with ``t0 <= t_s <= t1``, in time order, batch by batch."""
    q = sa.select(Chunk.id, Chunk.n, Chunk.seq0, Chunk.t0_s).where(Chunk.session_id == session_id)
    if t1 is not None:
        q = q.where(Chunk.t0_s <= t1)
    if t0 is not None:
        q = q.where(Chunk.t1_s >= t0)
    index = conn.execute(q.order_by(Chunk.t0_s, Chunk.seq0)).all()
    for start in range(0, len(index), batch_chunks):
        ids = [r.id for r in index[start:start + batch_chunks]]
        rows = conn.execute(sa.select(Chunk.id, Chunk.n, Chunk.seq0, Chunk.codec, Chunk.data)
                            .where(Chunk.id.in_(ids))).all()
        by_id = {r.id: r for r in rows}
        parts = []
        for i in ids:
            r = by_id[i]
            part = chunks.decode(r.data, r.n, r.seq0, r.codec)
            if t0 is not None or t1 is not None:
                t = part["t_s"]
                keep = np.ones(t.size, dtype=bool)
                if t0 is not None:
                    keep &= t >= t0
                if t1 is not None:
                    keep &= t <= t1
                if not keep.all():
                    part = {k: v[keep] for k, v in part.items()}
            parts.append(part)
        batch = [_concat(parts)]
        del rows, by_id, parts, part     # nothing of it held here while the caller
        yield batch.pop()                # works on the batch


def read(conn: sa.Connection, session_id: int, t0: float | None = None,
         t1: float | None = None) -> dict[str, np.ndarray]:
    """All samples of a session in ``[t0, t1]`` as one dict of arrays (see :data:`COLUMNS`)."""
    return _concat(list(iter_batches(conn, session_id, t0, t1)))


def phase_table(conn: sa.Connection, session_id: int) -> list[tuple[int, str, float, float]]:
    """``(index, mode, t_start_s, t_end_s)`` of each phase; an open phase ends at +inf."""
    rows = conn.execute(sa.select(Phase.index, Phase.mode, Phase.t_start_s, Phase.t_end_s)
                        .where(Phase.session_id == session_id).order_by(Phase.index)).all()
    return [(r.index, r.mode, r.t_start_s, np.inf if r.t_end_s is None else r.t_end_s)
            for r in rows]


def phase_index(t_s: np.ndarray, phases: list[tuple[int, str, float, float]]) -> np.ndarray:
    """Position in ``phases`` of the phase holding each sample, -1 outside every phase.

    Phase ``k`` covers ``t_start <= t < t_end`` (the last phase includes its end);
    a later phase wins an overlap.
    """
    out = np.full(t_s.size, -1, dtype=np.int64)
    for k, (_, _, start, end) in enumerate(phases):
        inside = (t_s < end) if k < len(phases) - 1 else (t_s <= end)
        out[(t_s >= start) & inside] = k
    return out


def phase_labels(t_s: np.ndarray, phases: list[tuple[int, str, float, float]]) -> np.ndarray:
    """The mode name of the phase of each sample ("" outside every phase)."""
    names = np.array([p[1] for p in phases] + [""], dtype=object)
    return names[phase_index(t_s, phases)]


def decimate(data: dict[str, np.ndarray], max_points: int) -> dict[str, np.ndarray]:
    """At most ``max_points`` rows that keep each channel's min and max per bucket."""
    n = data["t_s"].size
    if max_points < 2:
        raise ValueError("max_points must be >= 2")
    if n <= max_points:
        return data
    return _decimate_fixed(data, bucket_size(n, max_points))


def bucket_size(n: int, max_points: int) -> int:
    """Samples per bucket so that ``n`` samples give at most ``max_points`` rows."""
    return max(1, -(-n // max(1, max_points // 2)))


def decimate_stream(batches: Iterator[dict[str, np.ndarray]], n_total: int,
                    max_points: int) -> dict[str, np.ndarray]:
    """:func:`decimate` over batches of an (estimated) ``n_total`` samples, in bounded
    memory: equal buckets run across batch boundaries."""
    if n_total <= max_points:
        return _concat([{k: b[k] for k in COLUMNS} for b in batches])
    size = bucket_size(n_total, max_points)
    parts: list[dict[str, np.ndarray]] = []
    carry: dict[str, np.ndarray] | None = None
    for batch in batches:
        b = {k: batch[k] for k in COLUMNS}
        if carry is not None:
            b = _concat([carry, b])
        whole = (b["t_s"].size // size) * size
        if whole:
            parts.append(_decimate_fixed({k: v[:whole] for k, v in b.items()}, size))
        carry = {k: v[whole:] for k, v in b.items()}
    if carry is not None and carry["t_s"].size:
        parts.append(_decimate_fixed(carry, size))
    out = _concat(parts)
    if out["t_s"].size > max_points:  # n_total was an underestimate
        return decimate(out, max_points)
    return out


def _decimate_fixed(data: dict[str, np.ndarray], size: int) -> dict[str, np.ndarray]:
    n = data["t_s"].size
    buckets = -(-n // size)
    pad = buckets * size - n

    def shaped(a: np.ndarray, fill) -> np.ndarray:
        return np.concatenate([a, np.full(pad, fill, dtype=a.dtype)]).reshape(buckets, size)

    rows = np.arange(buckets)
    first = rows * size
    last = np.minimum(first + size, n) - 1
    out: dict[str, np.ndarray] = {
        "t_s": np.stack([data["t_s"][first], data["t_s"][last]], axis=1).reshape(-1),
        "seq": np.stack([data["seq"][first], data["seq"][last]], axis=1).reshape(-1),
    }
    for name in chunks.CHANNELS:
        a = np.asarray(data[name], dtype=np.float64)
        if name in _ENVELOPE or name == "held":
            src = shaped(a, np.nan)
            with warnings.catch_warnings():   # an all-NaN bucket stays NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                v = (np.nanmean(src, axis=1) if name == "held"
                     else np.nanmin(src, axis=1) if name in _LOWER_EDGES
                     else np.nanmax(src, axis=1))
            out[name] = np.repeat(v, 2)
            continue
        lo_src = shaped(np.where(np.isnan(a), np.inf, a), np.inf)
        hi_src = shaped(np.where(np.isnan(a), -np.inf, a), -np.inf)
        i_lo = lo_src.argmin(axis=1)
        i_hi = hi_src.argmax(axis=1)
        lo = lo_src[rows, i_lo]
        hi = hi_src[rows, i_hi]
        lo[~np.isfinite(lo)] = np.nan
        hi[~np.isfinite(hi)] = np.nan
        lo_first = i_lo <= i_hi
        a1 = np.where(lo_first, lo, hi)
        a2 = np.where(lo_first, hi, lo)
        out[name] = np.stack([a1, a2], axis=1).reshape(-1)
    return out
