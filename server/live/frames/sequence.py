"""Sequence tracking of one robot's sample stream: gaps, duplicates, reordering, restarts.

``seq`` counts samples (docs/protocol.md). For each frame ``[first_seq, end_seq)`` the
tracker decides what the estimator may process, which has to be in order and once::

    first_seq == expected           in order                 process all
    first_seq >  expected           gap (expected..first_seq-1 missing)   process all
    end_seq  <=  expected           inside a recent gap: reordered, else duplicate   drop
    first_seq < expected < end_seq  overlap: the seen head is duplicate   process the tail
    restart (see below)             publisher restarted      reset, process all

A frame is a restart when it goes back in seq and either the robot's liveliness token came
back since the last frame (:meth:`SequenceTracker.expect_restart`), or it starts at 0 at least
:data:`RESTART_MIN_BACKJUMP` samples (1 s) behind: a resend of the stream's first frames is a
duplicate, not a restart.

Reordered samples come too late for the estimator, which has moved on; they are counted
and dropped. The tracker remembers the last :data:`MAX_HOLES` gaps to tell the two apart.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

#: Recent gaps remembered to recognise late (reordered) frames.
MAX_HOLES = 64
#: A frame from seq 0 this far behind the expected seq is a restart without a liveliness hint.
RESTART_MIN_BACKJUMP = 2000

IN_ORDER = "in_order"
GAP = "gap"
DUPLICATE = "duplicate"
REORDERED = "reordered"
OVERLAP = "overlap"
RESTART = "restart"
FIRST = "first"


@dataclass(frozen=True)
class Verdict:
    """What to do with a frame: process records ``[skip:]`` (``skip == count``: nothing)."""

    kind: str
    skip: int
    missing: int = 0          # samples missing before this frame (gap)
    first_missing: int = -1   # seq of the first missing sample

    @property
    def process(self) -> bool:
        return self.kind not in (DUPLICATE, REORDERED)


#: The verdicts with nothing to say but their kind (frozen: one instance each serves all).
_FIRST = Verdict(FIRST, 0)
_IN_ORDER = Verdict(IN_ORDER, 0)
_RESTART = Verdict(RESTART, 0)


class SequenceTracker:
    """Per-robot counters and the next expected seq (see the module docstring)."""

    def __init__(self) -> None:
        self.expected: int | None = None
        self.gaps = 0
        self.missing_samples = 0
        self.duplicates = 0      # samples dropped as duplicates
        self.reordered = 0       # samples dropped as late
        self.restarts = 0
        self._holes: deque[list[int]] = deque(maxlen=MAX_HOLES)  # [start, end) missing
        self._restart_hint = False

    def reset(self) -> None:
        self.expected = None
        self._holes.clear()

    def expect_restart(self) -> None:
        """The publisher came back (new liveliness token): a step back in seq is a restart."""
        self._restart_hint = True

    def accept(self, first_seq: int, count: int) -> Verdict:
        end = first_seq + count
        expected = self.expected
        if expected is None:
            self.expected = end
            return _FIRST
        hint, self._restart_hint = self._restart_hint, False
        if first_seq == expected:
            self.expected = end
            return _IN_ORDER
        if first_seq < expected and (hint or (first_seq == 0
                                              and expected - end >= RESTART_MIN_BACKJUMP)):
            self.restarts += 1
            self._holes.clear()
            self.expected = end
            return _RESTART
        if first_seq > expected:
            missing = first_seq - expected
            self.gaps += 1
            self.missing_samples += missing
            self._holes.append([expected, first_seq])
            self.expected = end
            return Verdict(GAP, 0, missing, expected)
        if end <= expected:
            late = self._fill(first_seq, end)
            if late:
                self.reordered += late
                self.duplicates += count - late
                return Verdict(REORDERED, count)
            self.duplicates += count
            return Verdict(DUPLICATE, count)
        skip = expected - first_seq
        self.duplicates += skip
        self.expected = end
        return Verdict(OVERLAP, skip)

    def _fill(self, start: int, end: int) -> int:
        """Samples of ``[start, end)`` inside remembered holes (which shrink); 0 if none."""
        found = 0
        for hole in list(self._holes):
            lo, hi = max(hole[0], start), min(hole[1], end)
            if lo >= hi:
                continue
            found += hi - lo
            if lo == hole[0] and hi == hole[1]:
                self._holes.remove(hole)
            elif lo == hole[0]:
                hole[0] = hi
            elif hi == hole[1]:
                hole[1] = lo
            else:  # split
                self._holes.append([hi, hole[1]])
                hole[1] = lo
        return found

    def counters(self) -> dict[str, int]:
        return {"gaps": self.gaps, "missing_samples": self.missing_samples,
                "duplicates": self.duplicates, "reordered": self.reordered,
                "restarts": self.restarts,
                "last_seq": -1 if self.expected is None else self.expected - 1}
