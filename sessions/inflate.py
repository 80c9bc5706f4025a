"""Bounded, streamed gzip decompression for uploads (no upload bomb).

``gzip.decompress`` inflates the whole member at once: a 203 KB gzip of zeros became
1.19 GB of memory. :func:`inflate` decompresses in chunks of :data:`CHUNK_BYTES` with
``zlib.decompressobj(max_length=...)`` and stops as soon as the output passes either
limit, having held at most the limit plus one chunk:

    inflated bytes <= max_bytes     and     inflated / compressed <= max_ratio

(the ratio is checked once the output passes ``RATIO_FLOOR_BYTES``, so small
uploads, which compress a lot relative to gzip's fixed overhead, are not refused).
Multi-member gzip files (``cat a.gz b.gz``) are read member by member under the same
limits. :func:`open_text` reads an upload (gzip or not) as a text stream that inflates
one chunk at a time as it is read, so a reader holds no more than it keeps. Errors are
:class:`InflateError` (a ``ValueError``) naming the limit
(:class:`OverLimit` for a limit). :func:`check_limits` runs the same limits over the file
holding one chunk at a time and refuses only an :class:`OverLimit` (the identify route's
check before it queues the job).
"""

from __future__ import annotations

import io
import zlib
from collections.abc import Iterator

CHUNK_BYTES = 1 << 20
RATIO_FLOOR_BYTES = 1 << 20
GZIP_MAGIC = b"\x1f\x8b"


class InflateError(ValueError):
    """Not gzip, truncated, or over a limit (the message says which)."""


class OverLimit(InflateError):
    """The file inflates past a limit (size or ratio)."""


def is_gzip(raw: bytes) -> bool:
    return raw[:2] == GZIP_MAGIC


def _inflated_chunks(raw: bytes, max_bytes: int, max_ratio: float) -> Iterator[bytes]:
    """The decompressed chunks of the gzip ``raw`` under the limits (see module)."""
    total = 0
    data = memoryview(raw)
    compressed = max(1, len(raw))
    while data:
        d = zlib.decompressobj(16 + zlib.MAX_WBITS)
        buf = data
        while True:
            try:
                chunk = d.decompress(buf, CHUNK_BYTES)
            except zlib.error as exc:
                raise InflateError(f"not a readable gzip file ({exc})") from None
            total += len(chunk)
            if total > max_bytes:
                raise OverLimit(f"the file inflates to more than {max_bytes} bytes "
                                f"(the limit)")
            if total > RATIO_FLOOR_BYTES and total / compressed > max_ratio:
                raise OverLimit(f"the file inflates more than {max_ratio:g} times its "
                                f"compressed size (the limit): refused as a "
                                f"decompression bomb")
            yield chunk
            buf = d.unconsumed_tail
            if d.eof:
                break
            if not buf and not chunk:
                raise InflateError("not a readable gzip file (truncated)")
        rest = d.unused_data
        data = memoryview(rest) if rest and is_gzip(rest) else memoryview(b"")
        if rest and not is_gzip(rest) and rest.strip(b"\x00"):
            raise InflateError("not a readable gzip file (trailing garbage)")


def inflate(raw: bytes, max_bytes: int, max_ratio: float) -> bytes:
    """The decompressed bytes of the gzip ``raw``, or :class:`InflateError` (see module)."""
    out = bytearray()
    for chunk in _inflated_chunks(raw, max_bytes, max_ratio):
        out += chunk
    return bytes(out)


def check_limits(raw: bytes, max_bytes: int, max_ratio: float) -> None:
    """:class:`OverLimit` if the gzip ``raw`` inflates past a limit; nothing else is
    checked (a file that is not gzip, or not a readable one, passes: reading it is left to
    :func:`inflate`). Holds one chunk at a time."""
    if not is_gzip(raw):
        return
    try:
        for _chunk in _inflated_chunks(raw, max_bytes, max_ratio):
            pass
    except OverLimit:
        raise
    except InflateError:
        return


class _ChunkReader(io.RawIOBase):
    """A raw binary stream over an iterator of byte chunks (no chunk copied twice)."""

    def __init__(self, chunks: Iterator[bytes]):
        self._chunks = chunks
        self._chunk = memoryview(b"")

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while not self._chunk:
            try:
                self._chunk = memoryview(next(self._chunks))
            except StopIteration:
                return 0
        n = min(len(b), len(self._chunk))
        b[:n] = self._chunk[:n]
        self._chunk = self._chunk[n:]
        return n


def open_text(raw: bytes, max_bytes: int, max_ratio: float) -> io.TextIOWrapper:
    """``raw`` (gzip, inflated as it is read under the limits, or plain) as UTF-8 text
    with untranslated newlines (what the csv module wants)."""
    binary = (io.BufferedReader(_ChunkReader(_inflated_chunks(raw, max_bytes, max_ratio)))
              if is_gzip(raw) else io.BytesIO(raw))
    return io.TextIOWrapper(binary, encoding="utf-8-sig", newline="")
