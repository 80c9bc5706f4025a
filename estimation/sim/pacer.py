"""Real-time pacing of a simulation on an absolute schedule (for the live publisher).

A block is released at ``t0 + N dt``, ``N`` the number of samples released so far
including it (``t0 + (k+1) B dt`` for full blocks of ``B``): when its last sample "has
happened". Deadlines come from ``t0`` and the block count, never from
the previous wake-up, so oversleeping and the time spent simulating do not accumulate:
the schedule error stays within one wake-up's jitter however long the run. When the
consumer falls behind, blocks are released at once until the schedule is met again
(``late_blocks`` counts them).

``clock`` and ``sleep`` are injectable, so a benchmark can run ten minutes of schedule
in a fraction of a second with a fake clock (:class:`FakeClock`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np


class RealTimePacer:
    def __init__(self, sim, block_samples: int = 20, *,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 max_blocks: int | None = None):
        if block_samples < 1:
            raise ValueError(f"block_samples must be >= 1, got {block_samples}")
        self.sim = sim
        self.block_samples = int(block_samples)
        self.clock = clock
        self.sleep = sleep
        self.max_blocks = max_blocks
        self.t0: float | None = None
        self.blocks = 0
        self.samples = 0
        self.late_blocks = 0
        #: Release time minus deadline of the last block, s (>= 0 up to clock jitter).
        self.last_lateness_s = 0.0
        self.max_lateness_s = 0.0

    @property
    def block_period_s(self) -> float:
        return self.block_samples * self.sim.dt_s

    def deadline(self, k: int) -> float:
        """Release time of full block ``k`` (0-based)."""
        assert self.t0 is not None
        return self.t0 + (k + 1) * self.block_period_s

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        self.t0 = self.clock()
        while not self.sim.done and (self.max_blocks is None or self.blocks < self.max_blocks):
            block = self.sim.step(self.block_samples)
            n = len(block["t_s"])
            if n == 0:
                break
            due = self.t0 + (self.samples + n) * self.sim.dt_s
            now = self.clock()
            if now < due:
                self.sleep(due - now)
            else:
                self.late_blocks += 1
            released = self.clock()
            self.last_lateness_s = released - due
            self.max_lateness_s = max(self.max_lateness_s, self.last_lateness_s)
            self.blocks += 1
            self.samples += n
            yield block


class FakeClock:
    """A clock for benchmarks: ``sleep`` advances it by the request plus a random oversleep,
    ``work(s)`` advances it by compute time."""

    def __init__(self, seed: int = 0, oversleep_s: float = 0.0008):
        self.now = 0.0
        self._rng = np.random.default_rng(seed)
        self.oversleep_s = oversleep_s

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0) + self._rng.uniform(0.0, self.oversleep_s)

    def work(self, seconds: float) -> None:
        self.now += seconds
