"""A simulated robot on Zenoh: the simulator's samples in real time at 2 kHz.

Frames of ``samples_per_frame`` samples go out on ``talus/robots/{id}/samples`` on an
absolute schedule: frame ``k`` is released at ``t0 + (k + 1) * N * dt``, the moment its
last sample "has happened". Deadlines are computed from ``t0`` and the frame count,
never from the last wake-up, so oversleeping does not accumulate. A late frame goes out
at once and the schedule catches up. The simulator runs ahead in blocks of about 0.1 s,
so the 2 kHz loop only slices arrays and sleeps. While the publisher runs it holds the
liveliness token ``talus/robots/{id}/alive``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from server.live import wire
from server.live.transport import reliable

#: Samples simulated per call to ``Simulation.step`` (about 0.1 s).
SIM_BLOCK = 200


class RobotPublisher:
    """A robot's sample publisher and liveliness token on a Zenoh session.

    The publisher is an advanced one (:mod:`server.live.transport.reliable`) keeping the last
    ``cache_s`` seconds (30 s) of frames of ``samples_per_frame`` samples, so a worker
    recovers what a router outage cut off; ``cache_s=0`` makes a plain publisher.
    """

    def __init__(self, session, robot_id: str, *, express: bool = True,
                 cache_s: float = reliable.ROBOT_CACHE_S, samples_per_frame: int = 1):
        import zenoh
        self.robot_id = wire.check_robot_id(robot_id)
        key = wire.key(wire.SAMPLES_KEY, robot_id)
        if cache_s > 0:
            self.publisher = reliable.advanced_publisher(
                session, key, cache_s=cache_s, samples_per_frame=samples_per_frame,
                express=express)
        else:
            self.publisher = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=express)
        self.token = session.liveliness().declare_token(wire.key(wire.ALIVE_KEY, robot_id))
        self.frames = 0
        self.samples = 0

    def put(self, payload: bytes) -> None:
        self.publisher.put(payload)
        self.frames += 1

    def put_records(self, first_seq: int, records: np.ndarray) -> None:
        self.put(wire.encode_records(wire.KIND_SAMPLES, first_seq, records))
        self.samples += len(records)

    def close(self, linger_s: float = 0.05) -> None:
        """Undeclare, after ``linger_s`` so the last samples arrive before the token goes
        (Zenoh sends declarations at a higher priority than data)."""
        time.sleep(linger_s)
        self.token.undeclare()
        self.publisher.undeclare()


def records_from_block(block: dict[str, np.ndarray]) -> np.ndarray:
    """A simulator block (dict of columns) -> SAMPLE_DTYPE records."""
    n = len(block["t_s"])
    out = np.empty(n, wire.SAMPLE_DTYPE)
    for name in wire.SAMPLE_FIELDS:
        out[name] = block[name] if name in block else np.nan
    return out


class SimSource:
    """Samples from :class:`estimation.sim.Simulation`, simulated a block ahead."""

    def __init__(self, protocol: str = "mockup-test2", *, subject: str | None = None,
                 seed: int = 0, loop: bool = True, friction: bool = True,
                 friction_scale: float = 1.0):
        from estimation.sim import Simulation
        self.sim = Simulation(protocol=protocol, subject=subject, seed=seed, friction=friction,
                              loop=loop, friction_scale=friction_scale)
        self.dt_s = self.sim.dt_s
        self._buf = np.empty(0, wire.SAMPLE_DTYPE)
        self._pos = 0

    def prime(self) -> None:
        """Simulate the first block now, before the real-time schedule starts."""
        if len(self._buf) == 0:
            self._buf = records_from_block(self.sim.step(SIM_BLOCK))
            self._pos = 0

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` samples (fewer, or none, at the end of a non-looping protocol)."""
        if self._pos + n > len(self._buf):
            rest = self._buf[self._pos:]
            block = records_from_block(self.sim.step(max(SIM_BLOCK, n)))
            self._buf = np.concatenate([rest, block]) if len(rest) else block
            self._pos = 0
        out = self._buf[self._pos:self._pos + n]
        self._pos += len(out)
        return out


def publish_paced(publisher: RobotPublisher, source, *, samples_per_frame: int = 1,
                  max_samples: int | None = None, stop: threading.Event | None = None,
                  first_seq: int = 0, stamps: np.ndarray | None = None,
                  on_frame: Callable[[int, np.ndarray], None] | None = None,
                  clock: Callable[[], float] = time.perf_counter,
                  sleep: Callable[[float], None] = time.sleep) -> dict:
    """Publish ``source`` in real time until ``stop``, ``max_samples`` or the source ends.

    ``stamps[seq]`` (optional) gets the ``time.perf_counter_ns()`` just before each frame
    is put, for latency benchmarks. ``clock`` and ``sleep`` are injectable (tests run the
    schedule on a fake clock). Returns the schedule statistics.
    """
    n = int(samples_per_frame)
    if not 1 <= n <= wire.MAX_COUNT:
        raise ValueError(f"samples per frame must be in 1..{wire.MAX_COUNT}, got {n}")
    period = n * source.dt_s
    seq = first_seq
    k = 0
    late = 0
    max_late = 0.0
    if hasattr(source, "prime"):
        source.prime()
    t0 = clock()
    while stop is None or not stop.is_set():
        want = n if max_samples is None else min(n, first_seq + max_samples - seq)
        if want <= 0:
            break
        records = source.take(want)
        if len(records) == 0:
            break
        due = t0 + (k + 1) * period
        now = clock()
        if now < due:
            sleep(due - now)
        else:
            late += 1
            max_late = max(max_late, now - due)
        if stamps is not None:
            stamps[seq - first_seq:seq - first_seq + len(records)] = time.perf_counter_ns()
        publisher.put_records(seq, records)
        if on_frame is not None:
            on_frame(seq, records)
        seq += len(records)
        k += 1
    elapsed = clock() - t0
    return {"frames": k, "samples": seq - first_seq, "elapsed_s": elapsed,
            "late_frames": late, "max_late_s": max_late, "next_seq": seq}
