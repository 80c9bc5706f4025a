"""The independent hand-over scenario (one of two workers killed), as a script that
prints its figures::

    python tests/server/live/failover/check_membership.py \
        [--robots 4] [--kill-after 4] [--run-after 5]

A router (``talus router``), one publisher process here with ``--robots`` robots at 2 kHz
and 20 samples a frame (each with its liveliness token), and two identical ``talus
worker``s (only the estimator and the Zenoh client flags). After a 2 s settling time the
worker that owns the most robots is killed with SIGKILL mid-stream. A subscriber here
records every estimate frame. Figures: samples estimated twice after the settling time,
each moved robot's first estimate after the kill (ms), and the samples of the last 4 s
of the stream that have no estimate. ``run()`` is also what
``tests/server/live/failover/test_membership.py`` calls.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[4]))

from server.live import wire  # noqa: E402
from server.live.transport.zenoh_config import open_session  # noqa: E402
from tests.server.live.conftest import Component, free_port  # noqa: E402

N_PER_FRAME = 20
RATE_HZ = 2000.0


class Publisher(threading.Thread):
    """``robots`` robots, each a sine stream at 2 kHz in frames of 20, with tokens."""

    def __init__(self, session, robots: list[str]):
        super().__init__(daemon=True)
        self.session = session
        self.robots = robots
        self.stop = threading.Event()
        self.seq = 0

    def run(self) -> None:
        pubs = [self.session.declare_publisher(wire.key(wire.SAMPLES_KEY, r)) for r in self.robots]
        tokens = [self.session.liveliness().declare_token(wire.key(wire.ALIVE_KEY, r))
                  for r in self.robots]
        t0 = time.monotonic()
        n = N_PER_FRAME
        while not self.stop.is_set():
            t = (self.seq + np.arange(n)) / RATE_HZ
            th = 0.2 * np.sin(2 * np.pi * 0.5 * t)
            payload = wire.encode_samples(self.seq, t, th, 0.2 * np.pi * np.cos(np.pi * t),
                                          -20.0 * th, np.full(n, np.nan), np.full(n, np.nan))
            for p in pubs:
                p.put(payload)
            self.seq += n
            delay = t0 + self.seq / RATE_HZ - time.monotonic()
            if delay > 0:
                self.stop.wait(delay)
        for x in tokens + pubs:
            x.undeclare()


def run(n_robots: int = 4, kill_after_s: float = 4.0, run_after_s: float = 5.0,
        settle_s: float = 2.0, extra_worker_args: tuple = ()) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    started: list[Component] = []
    session = None
    try:
        router = Component("router", "--listen", ep)
        started.append(router)
        router.wait_for("listening", timeout=30)
        session = open_session("client", [ep], [])
        frames: list[tuple[float, str, int, int]] = []
        workers_seen: dict[str, dict] = {}
        lock = threading.Lock()

        def on_estimate(sample) -> None:
            t = time.monotonic()
            key = str(sample.key_expr)
            f = wire.decode_estimates(sample.payload.to_bytes())
            with lock:
                frames.append((t, key.split("/")[2], f.first_seq, f.count))

        def on_worker(sample) -> None:
            body = json.loads(sample.payload.to_bytes())
            with lock:
                workers_seen[body.get("worker_id")] = body
        subs = [session.declare_subscriber("talus/robots/*/estimates", on_estimate),
                session.declare_subscriber("talus/workers/*/status", on_worker)]
        robots = [f"bot-{i}" for i in range(n_robots)]
        pub = Publisher(session, robots)
        pub.start()
        zen = ("--zenoh-mode", "client", "--zenoh-connect", ep)
        ws = [Component("worker", "--estimator", "kalman", *extra_worker_args, *zen)
              for _ in range(2)]
        started.extend(ws)
        for w in ws:
            w.wait_for("talus worker: ready", timeout=60)
        t_ready = time.monotonic()
        time.sleep(settle_s + kill_after_s)
        with lock:
            owned = {wid: set(body.get("robots", [])) for wid, body in workers_seen.items()}
        pids = {w.proc.pid: w for w in ws}
        victim_id = max(owned, key=lambda wid: len(owned[wid]))
        victim = next((w for pid, w in pids.items() if victim_id.endswith(f"-{pid}")), ws[0])
        moved = sorted(owned.get(victim_id, ()))
        t_kill = time.monotonic()
        seq_kill = pub.seq
        victim.signal(signal.SIGKILL)
        time.sleep(run_after_s)
        pub.stop.set()
        pub.join(2)
        last_seq = pub.seq
        time.sleep(0.5)
        for s in subs:
            s.undeclare()
        with lock:
            got = list(frames)
        return _figures(got, robots, moved, t_ready + settle_s, t_kill, seq_kill, last_seq,
                        owned, victim.proc.poll() is not None,
                        [w.proc.poll() is None for w in ws if w is not victim])
    finally:
        for c in reversed(started):
            c.stop()
        if session is not None:
            session.close()


def _figures(frames, robots, moved, t_settled, t_kill, seq_kill, last_seq, owned,
             victim_dead, survivors_alive) -> dict:
    per_seq: dict[str, dict[int, int]] = {r: defaultdict(int) for r in robots}
    first_after_kill: dict[str, float] = {}
    for t, rid, first, count in frames:
        if t >= t_settled:
            counts = per_seq[rid]
            for s in range(first, first + count):
                counts[s] += 1
        if t > t_kill and first >= seq_kill and rid not in first_after_kill:
            first_after_kill[rid] = t - t_kill
    twice = {r: sum(1 for c in per_seq[r].values() if c > 1) for r in robots}
    tail0 = last_seq - int(4.0 * RATE_HZ)
    tail_missing = {r: sum(1 for s in range(tail0, last_seq) if per_seq[r].get(s, 0) == 0)
                    for r in robots}
    return {"robots": robots, "owned_before_kill": {k: sorted(v) for k, v in owned.items()},
            "moved": moved, "samples_estimated_twice": twice,
            "back_after_kill_ms": {r: round(1e3 * first_after_kill[r], 1)
                                   if r in first_after_kill else None for r in robots},
            "tail_4s_missing": tail_missing, "victim_dead": victim_dead,
            "survivors_alive": all(survivors_alive)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--kill-after", type=float, default=4.0)
    p.add_argument("--run-after", type=float, default=5.0)
    a = p.parse_args(argv)
    fig = run(a.robots, a.kill_after, a.run_after)
    print(json.dumps(fig, indent=1))
    ok = (not any(fig["samples_estimated_twice"].values())
          and all(v is not None and v <= 1000.0 for v in fig["back_after_kill_ms"].values())
          and not any(fig["tail_4s_missing"].values()))
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
