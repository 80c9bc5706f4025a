"""No samples lost across an outage: Zenoh's advanced publishers and subscribers, configured.

A router restart (or any broken link) used to lose everything a robot sent meanwhile: a
plain publisher publishes into nothing. ``zenoh.ext`` (zenoh-python 1.10) does the
bookkeeping instead:

- the robot's samples and the worker's estimates go out on **advanced publishers** with a
  **cache** of the last ``cache_s`` seconds (:func:`cache_frames`: frames, at the frame rate
  the stream has) and **sample-miss detection** (every sample carries the publisher's own
  sequence number; no heartbeat, see :data:`HEARTBEAT_S`);
- the worker (and any dashboard) reads them with an **advanced subscriber** with
  **recovery** (a gap in the publisher's sequence tells it what it missed) and a short
  **history** for publishers that appear after it. On a miss it queries
  the publisher's cache and delivers the missing samples *in order, before* the ones that
  came after the gap, so the estimator sees one unbroken stream;
- clients retry their router every 100-250 ms (:data:`server.live.transport.zenoh_config.RETRY`).

A plain subscriber still reads an advanced publisher (the extras travel as an attachment
and a side key); the v1 frames and keys are unchanged (docs/protocol.md). A cache costs
memory on the publisher: ``cache_s * frames_per_s`` frames (30 s of a 2 kHz robot with one
sample per frame is 60,000 frames, about 8 MB).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from server.live import wire

#: The robot side keeps this much of its stream for late or reconnecting subscribers.
ROBOT_CACHE_S = 30.0
#: The worker keeps this much of each estimate stream (the worker itself receives nothing
#: while its router is away, so only the frames in flight at the cut need it).
ESTIMATE_CACHE_S = 2.0
#: A publisher's sporadic heartbeat (its last sequence number, when it changed), or None.
#: None: a subscriber behind its publishers (a worker over capacity) took each heartbeat
#: for a miss and queried the caches for frames still on their way, a storm that stalled
#: it (120 robots at 20 samples/frame: a few % of the samples came through). A stream's
#: next frame shows a gap just as well; only a stream that stops right after an outage
#: keeps its last frames missing until it sends again.
HEARTBEAT_S: float | None = None
#: A stream published only while matched (:class:`CachedPublisher`) goes on this long after
#: its last subscriber went: longer than an outage that hides the subscribers should last.
MATCH_HOLD_S = 60.0
#: A subscriber asks a publisher that appears after it for this much of its past.
HISTORY_S = 1.0
#: Sample rate of a robot stream (frames per second = this / samples per frame).
SAMPLES_PER_S = 2000.0


def cache_frames(cache_s: float, samples_per_frame: int = 1,
                 samples_per_s: float = SAMPLES_PER_S) -> int:
    """Frames in ``cache_s`` seconds of a stream: ``ceil(cache_s * samples_per_s / n)``."""
    if not cache_s > 0:
        raise ValueError(f"cache must be > 0 s, got {cache_s!r}")
    return max(1, math.ceil(cache_s * samples_per_s / max(1, int(samples_per_frame))))


def advanced_publisher(session, key: str, *, cache_s: float, samples_per_frame: int = 1,
                       priority=None, express: bool = True, block: bool = True):
    """An advanced publisher on ``key`` with a ``cache_s`` cache and miss detection."""
    import zenoh
    import zenoh.ext as zext

    kwargs: dict[str, Any] = {}
    if priority is not None:
        kwargs["priority"] = priority
    return zext.declare_advanced_publisher(
        session, key,
        congestion_control=zenoh.CongestionControl.BLOCK if block else
        zenoh.CongestionControl.DROP, express=express,
        cache=zext.CacheConfig(max_samples=cache_frames(cache_s, samples_per_frame)),
        sample_miss_detection=zext.MissDetectionConfig(heartbeat=None,
                                                       sporadic_heartbeat=HEARTBEAT_S),
        publisher_detection=True, **kwargs)


def advanced_subscriber(session, key: str, handler: Callable | Any, *,
                        history_s: float = HISTORY_S):
    """An advanced subscriber on ``key`` with recovery (gaps, and heartbeats from publishers
    that send them) and ``history_s`` of
    history for late publishers; ``handler`` is a callback or a zenoh channel handler."""
    import zenoh.ext as zext

    return zext.declare_advanced_subscriber(
        session, key, handler,
        history=zext.HistoryConfig(detect_late_publishers=True, max_age=float(history_s)),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True))


class CachedPublisher:
    """An advanced publisher declared on the first ``put``, its cache sized from that
    frame's sample count (``cache_s`` seconds at 2 kHz): estimate streams, whose frame size
    follows the robot's. Congestion control BLOCK, as before (DROP lost estimates for
    plain subscribers on a busy machine even far below capacity).

    ``when_matched=True`` (the kind-6 stream): ``put`` publishes only once a subscriber
    matches the key, then on until :data:`MATCH_HOLD_S` after the last one went. A plain
    publisher on the key that never puts tells (Zenoh's matching listener). Nothing is
    published (nor cached) before a first subscriber, so it sees a stream that starts then;
    one that goes away for a while (its link, or the router, down) finds the stream
    continued, its gap in the cache, within the hold."""

    def __init__(self, session, key: str, *, cache_s: float = ESTIMATE_CACHE_S,
                 priority=None, when_matched: bool = False):
        self._session = session
        self._key = key
        self._cache_s = float(cache_s)
        self._priority = priority
        self._pub = None
        self._probe = self._listener = None
        self._matched = not when_matched
        self._unmatched_at = -math.inf     # monotonic time the last subscriber went
        if when_matched:
            self._probe = session.declare_publisher(key)
            self._listener = self._probe.declare_matching_listener(self._on_matching)

    def _on_matching(self, status) -> None:
        matched = bool(status.matching)
        if not matched and self._matched:
            self._unmatched_at = time.monotonic()
        self._matched = matched

    def put(self, payload) -> None:
        if not self._matched and time.monotonic() - self._unmatched_at > MATCH_HOLD_S:
            return
        pub = self._pub
        if pub is None:
            count = int.from_bytes(bytes(payload[2:4]), "little") if len(payload) >= 4 else 1
            pub = self._pub = advanced_publisher(
                self._session, self._key, cache_s=self._cache_s,
                samples_per_frame=min(max(count, 1), wire.MAX_COUNT), priority=self._priority)
        pub.put(payload)

    def undeclare(self) -> None:
        if self._probe is not None:
            self._listener.undeclare()
            self._probe.undeclare()
            self._probe = self._listener = None
        if self._pub is not None:
            self._pub.undeclare()
            self._pub = None
