"""Bounded, streamed gzip decompression for uploads (issue 15, finding 1: no upload bomb).

``gzip.decompress`` inflates the whole member at once: a 203 KB gzip of zeros became
1.19 GB of memory. :func:`inflate` decompresses in chunks of :data:`CHUNK_BYTES` with
``zlib.decompressobj(max_length=...)`` and stops as soon as the output passes either
limit, having held at most the limit plus one chunk:

    inflated bytes <= max_bytes     and     inflated / compressed <= max_ratio

(the ratio is checked once the output passes ``RATIO_FLOOR_BYTES``, so small
uploads, which compress a lot relative to gzip's fixed overhead, are not refused).
Multi-member gzip files (``cat a.gz b.gz``) are read member by member under the same
limits. Errors are :class:`InflateError` (a ``ValueError``) naming the limit.
"""

from __future__ import annotations

import zlib

CHUNK_BYTES = 1 << 20
RATIO_FLOOR_BYTES = 1 << 20
GZIP_MAGIC = b"\x1f\x8b"


class InflateError(ValueError):
    """Not gzip, truncated, or over a limit (the message says which)."""


def is_gzip(raw: bytes) -> bool:
    return raw[:2] == GZIP_MAGIC


def inflate(raw: bytes, max_bytes: int, max_ratio: float) -> bytes:
    """The decompressed bytes of the gzip ``raw``, or :class:`InflateError` (see module)."""
    out = bytearray()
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
            out += chunk
            if len(out) > max_bytes:
                raise InflateError(f"the file inflates to more than {max_bytes} bytes "
                                   f"(the limit)")
            if len(out) > RATIO_FLOOR_BYTES and len(out) / compressed > max_ratio:
                raise InflateError(f"the file inflates more than {max_ratio:g} times its "
                                   f"compressed size (the limit): refused as a "
                                   f"decompression bomb")
            buf = d.unconsumed_tail
            if d.eof:
                break
            if not buf and not chunk:
                raise InflateError("not a readable gzip file (truncated)")
        rest = d.unused_data
        data = memoryview(rest) if rest and is_gzip(rest) else memoryview(b"")
        if rest and not is_gzip(rest) and rest.strip(b"\x00"):
            raise InflateError("not a readable gzip file (trailing garbage)")
    return bytes(out)
