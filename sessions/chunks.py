"""Compressed sample chunks: at most one second of one robot's stream in one blob.

A chunk holds ``n`` samples of every channel. Layout of codec ``"s3z"`` (version 3,
byte-shuffled columns, zlib)::

    zlib( seq deltas    int64[n]   (seq[0] - seq0, then seq[i] - seq[i-1]; mostly 1)
        | t bit deltas  int64[n]   (t_s viewed as int64 bits, delta-encoded: exact)
        | CHANNELS      float32[18][n] )

Every column is byte-shuffled (all first bytes, then all second bytes, ...) before
compression, which groups the slowly changing sign/exponent bytes together. ``t_s``
and ``seq`` round-trip exactly; the signal channels are stored as float32
(about 7 significant digits: 1e-7 rad at 1 rad, 2e-6 N m at 20 N m), and an
absent channel is NaN (which compresses to almost nothing).

Older codecs store a prefix of the same channels, and still read, the channels they do
not hold NaN: ``"s1z"`` (sessions recorded before the 95 % intervals) the first nine
(:data:`CHANNELS_V1`), ``"s2z"`` (recorded before the proven band) the first sixteen
(:data:`CHANNELS_V2`). The interval channels: ``tau_ankle_lo_nm, tau_ankle_hi_nm`` (the
95 % interval), ``held`` (1 where the joint may be held by friction, 0 where it moves, NaN
unknown) and the split's bands ``tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm,
tau_active_hi_nm``. The band channels: ``tau_ankle_min_nm, tau_ankle_max_nm``, the proven
band (while the joint is held, what the robot's data prove about the ankle torque, wider
than the interval; while it moves, the interval itself), NaN where the worker gave none.
They come last so that each older codec's channels stay a prefix of the newer one's.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping

import numpy as np

from sessions.errors import StoreInputError

#: Sample channels (the recording CSV contract) then the estimate channels.
SAMPLE_CHANNELS = ("theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
                   "tau_ext_nm")
#: The estimate channels of codec s1z, then the intervals (codec s2z), then the proven
#: band (codec s3z).
ESTIMATE_CHANNELS_V1 = ("tau_ankle_nm", "tau_passive_nm", "tau_active_nm", "tau_ankle_std_nm")
INTERVAL_CHANNELS = ("tau_ankle_lo_nm", "tau_ankle_hi_nm", "held", "tau_passive_lo_nm",
                     "tau_passive_hi_nm", "tau_active_lo_nm", "tau_active_hi_nm")
BAND_CHANNELS = ("tau_ankle_min_nm", "tau_ankle_max_nm")
ESTIMATE_CHANNELS = ESTIMATE_CHANNELS_V1 + INTERVAL_CHANNELS + BAND_CHANNELS
CHANNELS_V1 = SAMPLE_CHANNELS + ESTIMATE_CHANNELS_V1
CHANNELS_V2 = CHANNELS_V1 + INTERVAL_CHANNELS
CHANNELS = SAMPLE_CHANNELS + ESTIMATE_CHANNELS
#: Keys the recorder accepts in ``samples`` (``t_s`` is required).
SAMPLE_KEYS = ("t_s",) + SAMPLE_CHANNELS
CODEC = "s3z"
#: The channels each codec stores, in their order (each a prefix of the next).
CODEC_CHANNELS = {"s1z": CHANNELS_V1, "s2z": CHANNELS_V2, "s3z": CHANNELS}
#: A chunk never holds more than this many samples (one second at 2 kHz).
MAX_CHUNK_SAMPLES = 2000
ZLIB_LEVEL = 6


def _shuffle(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).view(np.uint8).reshape(a.size, a.itemsize).T.tobytes()


def _unshuffle(buf: memoryview, n: int, dtype: np.dtype) -> np.ndarray:
    item = np.dtype(dtype).itemsize
    b = np.frombuffer(buf, dtype=np.uint8, count=n * item).reshape(item, n)
    return np.ascontiguousarray(b.T).view(dtype).reshape(n)


def encode(seq: np.ndarray, t_s: np.ndarray, channels: Mapping[str, np.ndarray]) -> bytes:
    """Compress one chunk; ``channels`` maps every name of :data:`CHANNELS` to ``n`` values."""
    n = int(seq.size)
    seq = np.asarray(seq, dtype=np.int64)
    dseq = np.empty(n, dtype=np.int64)
    dseq[0] = 0
    dseq[1:] = np.diff(seq)
    tbits = np.ascontiguousarray(t_s, dtype=np.float64).view(np.int64)
    dt = np.empty(n, dtype=np.int64)
    dt[0] = tbits[0]
    dt[1:] = np.diff(tbits)
    parts = [_shuffle(dseq), _shuffle(dt)]
    for name in CHANNELS:
        parts.append(_shuffle(np.asarray(channels[name], dtype=np.float32)))
    return zlib.compress(b"".join(parts), ZLIB_LEVEL)


def decode(blob: bytes, n: int, seq0: int, codec: str = CODEC) -> dict[str, np.ndarray]:
    """The columns of one chunk: ``seq`` (int64), ``t_s`` (float64) and :data:`CHANNELS`
    (those a chunk of an older ``codec`` does not hold are NaN)."""
    if codec not in CODEC_CHANNELS:
        raise ValueError(f"unknown chunk codec {codec!r}")
    stored = CODEC_CHANNELS[codec]
    raw = memoryview(zlib.decompress(blob))
    expected = n * (8 + 8 + 4 * len(stored))
    if len(raw) != expected:
        raise ValueError(f"corrupt chunk: {len(raw)} bytes, expected {expected}")
    dseq = _unshuffle(raw[0:8 * n], n, np.int64)
    dt = _unshuffle(raw[8 * n:16 * n], n, np.int64)
    out: dict[str, np.ndarray] = {
        "seq": seq0 + np.cumsum(dseq),
        "t_s": np.cumsum(dt).view(np.float64),
    }
    off = 16 * n
    for name in stored:
        out[name] = _unshuffle(raw[off:off + 4 * n], n, np.float32)
        off += 4 * n
    for name in CHANNELS[len(stored):]:
        out[name] = np.full(n, np.nan, dtype=np.float32)
    return out


def normalize(seq, samples: Mapping[str, np.ndarray], estimates: Mapping[str, np.ndarray]
              ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Check one ``append`` call and return ``seq``, ``t_s`` and all channels (NaN if absent)."""
    seq = np.asarray(seq)
    if seq.ndim != 1 or seq.dtype.kind not in "iu":
        raise StoreInputError(f"seq must be a 1-D integer array, got dtype {seq.dtype} "
                              f"shape {seq.shape}", field="seq")
    n = seq.size
    for key in samples:
        if key not in SAMPLE_KEYS:
            raise StoreInputError(f"unknown sample channel {key!r} (expected {SAMPLE_KEYS})",
                                  field=key)
    for key in estimates:
        if key not in ESTIMATE_CHANNELS:
            raise StoreInputError(f"unknown estimate channel {key!r} "
                                  f"(expected {ESTIMATE_CHANNELS})", field=key)
    if "t_s" not in samples:
        raise StoreInputError("samples must include 't_s'", field="t_s")
    merged = {**samples, **estimates}
    cols: dict[str, np.ndarray] = {}
    for key in ("t_s",) + CHANNELS:
        if key in merged:
            a = np.asarray(merged[key], dtype=np.float64)
            if a.shape != (n,):
                raise StoreInputError(f"channel {key!r} has shape {a.shape}, expected ({n},)",
                                      field=key)
            cols[key] = a
        else:
            cols[key] = np.full(n, np.nan)
    t = cols.pop("t_s")
    if n and not np.all(np.isfinite(t)):
        raise StoreInputError("t_s must be finite", field="t_s")
    return seq.astype(np.int64, copy=False), t, cols
