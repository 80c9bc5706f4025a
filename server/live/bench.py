"""Live-pipeline benchmarks (figures, not tests): ``python -m server.live.bench``.

- **latency**: one robot at 2 kHz, one sample per frame. The added latency is measured
  from just before ``put`` of a sample frame to the receipt of its estimate frame, both
  in this process on the same monotonic clock. The worker is a separate ``talus worker``
  process, so a sample makes two Zenoh hops on loopback.
- **capacity**: more and more 2 kHz robots (replayed simulator samples, ``--spf`` samples
  per frame) into one worker. A step passes when every estimate arrives once (no loss, no
  duplicate) and the worker keeps up: the last estimate arrives within 1 s of the last
  frame (the backlog it built). The p50/p99 latencies are printed beside it.
  The worker's CPU comes from /proc, which gives the CPU per robot.
- **floor** (``--echo PATH``): the cost floor of the stack. A Zenoh router
  (``talus router``) in its own process, then, one after the other in the same run, the
  echo script at PATH (a bare Python Zenoh client that answers each sample frame with an
  estimate-shaped frame and does nothing else) and ``talus worker`` as a Zenoh client,
  each fed one robot at 2 kHz, one sample per frame, by this process (also a client). It
  prints both CPU figures, their ratio and both p99 latencies. Without ``--echo`` it says
  so and skips: the echo script is not part of this repository.
- **long** (``--long``): 10 minutes of one robot, 1.2 M samples, recorded to a store. It
  checks that every sample is published, estimated, received and stored once.

Run on a quiet machine; this 2-core VM is shared, so the figures are indicative. The
benchmark is a lab bench: its processes speak plain Zenoh on loopback
(``TALUS_ZENOH_INSECURE_LAB_BENCH=1`` for itself and its children), never with patients.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from estimation.model import SAMPLE_TIME_S
from server.live import wire
from server.live.transport.zenoh_config import open_session

ROOT = Path(__file__).resolve().parents[2]
DT_S = SAMPLE_TIME_S


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


REALTIME: list[str] = []   # ["--realtime"] with --realtime


class WorkerProcess:
    """A process that prints a line with ``ready`` once up (the worker by default)."""

    def __init__(self, endpoint: str, *extra: str, argv: list[str] | None = None,
                 ready: str = "ready"):
        if argv is None:
            argv = [sys.executable, "-m", "server.cli", "worker", "--zenoh-listen", endpoint,
                    "--estimator", "kalman", *REALTIME, *extra]
        self.proc = subprocess.Popen(
            argv, cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, env={**os.environ, "TALUS_LOG_LEVEL": "ERROR"})
        for line in self.proc.stdout:
            if ready in line:
                break
        else:
            raise RuntimeError(f"{argv[1:3]} did not start")
        self._cpu0 = self.cpu_s()

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def cpu_since_start(self) -> float:
        return self.cpu_s() - self._cpu0

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _replay_block(n: int = 4000, seed: int = 0) -> np.ndarray:
    from server.live.robot.robot_sim import SimSource
    src = SimSource("mockup-test2", seed=seed, loop=True)
    return src.take(n).copy()


class Receiver:
    """Estimate receipt times per robot and seq (written from the Zenoh callback)."""

    def __init__(self, session, robot_ids: list[str], n_samples: int):
        self.recv = {rid: np.zeros(n_samples, np.int64) for rid in robot_ids}
        self.count = dict.fromkeys(robot_ids, 0)
        self.dups = 0
        self._done = threading.Event()
        self._n = n_samples
        self._subs = [session.declare_subscriber(wire.key(wire.ESTIMATES_KEY, rid),
                                                 self._on(rid)) for rid in robot_ids]

    def _on(self, rid: str):
        recv = self.recv[rid]

        def cb(sample) -> None:
            now = time.perf_counter_ns()
            payload = sample.payload.to_bytes()
            head = np.frombuffer(payload, wire.HEADER_DTYPE, count=1)[0]
            first, count = int(head["first_seq"]), int(head["count"])
            window = recv[first:first + count]
            self.dups += int(np.count_nonzero(window))
            window[:] = now
            self.count[rid] += count
        return cb

    def wait_all(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(c >= self._n for c in self.count.values()):
                return True
            time.sleep(0.02)
        return False


def _publish(session, robot_ids: list[str], spf: int, n_samples: int,
             block: np.ndarray) -> dict[str, np.ndarray]:
    """Publish every robot at 2 kHz (absolute schedule) from one thread; return put times."""
    from server.live.robot.robot_sim import RobotPublisher
    pubs = [RobotPublisher(session, rid, samples_per_frame=spf) for rid in robot_ids]
    stamps = {rid: np.zeros(n_samples, np.int64) for rid in robot_ids}
    time.sleep(0.5)   # let the worker see the new publishers' tokens
    period = spf * DT_S
    n_block = len(block) - len(block) % spf
    t0 = time.perf_counter()
    k = 0
    for seq in range(0, n_samples, spf):
        due = t0 + (k + 1) * period
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        j = seq % n_block
        records = block[j:j + spf].copy()
        records["t_s"] = (seq + np.arange(spf)) * DT_S
        payload = wire.encode_records(wire.KIND_SAMPLES, seq, records)
        for rid, pub in zip(robot_ids, pubs, strict=True):
            stamps[rid][seq:seq + spf] = time.perf_counter_ns()
            pub.put(payload)
        k += 1
    for pub in pubs:
        pub.close(linger_s=0.0)
    return stamps


def _latencies_ms(stamps, receiver, spf: int) -> np.ndarray:
    out = []
    for rid, st in stamps.items():
        rv = receiver.recv[rid]
        last = np.arange(spf - 1, len(st), spf)   # a frame's publication = its put time
        ok = rv[last] > 0
        out.append((rv[last][ok] - st[last][ok]) / 1e6)
    return np.concatenate(out) if out else np.zeros(0)


def run_step(n_robots: int, spf: int, seconds: float, block: np.ndarray,
             endpoint: str | None = None, *, target: list[str] | None = None) -> dict:
    """One step: ``n_robots`` at 2 kHz into the worker (or ``target``: an argv that joins
    a router at ``endpoint`` as a client; this process is then a client too)."""
    if target is None:
        endpoint = endpoint or f"tcp/127.0.0.1:{_free_port()}"
        worker = WorkerProcess(endpoint, "--no-store", "--status-period", "5")
        session = open_session("peer", [endpoint], [])
    else:
        worker = WorkerProcess(endpoint, argv=target)
        session = open_session("client", [endpoint], [])
    try:
        n = int(seconds / DT_S) // spf * spf
        robot_ids = [f"bench{i}" for i in range(n_robots)]
        receiver = Receiver(session, robot_ids, n)
        time.sleep(0.3)
        cpu0, t0, own0 = worker.cpu_since_start(), time.monotonic(), time.process_time()
        stamps = _publish(session, robot_ids, spf, n, block)
        elapsed = time.monotonic() - t0
        cpu = worker.cpu_since_start() - cpu0
        own = time.process_time() - own0
        complete = receiver.wait_all(10.0)
        drain_s = time.monotonic() - t0 - elapsed   # the backlog left when publishing ended
        lat = _latencies_ms(stamps, receiver, spf)
        received = sum(receiver.count.values())
        return {"robots": n_robots, "spf": spf, "samples_sent": n * n_robots,
                "samples_received": received, "lost": n * n_robots - received,
                "duplicates": receiver.dups, "complete": complete,
                "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
                "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
                "p999_ms": float(np.percentile(lat, 99.9)) if lat.size else float("nan"),
                "max_ms": float(lat.max()) if lat.size else float("nan"),
                "worker_cpu_percent": 100.0 * cpu / elapsed,
                "bench_cpu_percent": 100.0 * own / elapsed, "drain_s": drain_s,
                "cpu_percent_per_robot": 100.0 * cpu / elapsed / n_robots}
    finally:
        session.close()
        worker.stop()


def bench_latency(seconds: float) -> None:
    block = _replay_block()
    r = run_step(1, 1, seconds, block)
    print(f"latency, 1 robot at 2 kHz, 1 sample/frame, {r['samples_sent']} samples: "
          f"p50 {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, p99.9 {r['p999_ms']:.3f} ms, "
          f"max {r['max_ms']:.1f} ms; lost {r['lost']}, duplicates {r['duplicates']}; "
          f"worker CPU {r['worker_cpu_percent']:.1f} %")


def bench_floor(echo: str | None, seconds: float, rounds: int = 1) -> dict | None:
    """The worker against the echo floor, in one run (module docstring, **floor**)."""
    if not echo:
        print("floor: skipped (give --echo PATH: a Python Zenoh echo taking ENDPOINT ROBOT_ID; "
              "it is not part of this repository)")
        return None
    if not Path(echo).is_file():
        print(f"floor: skipped: no echo script at {echo}")
        return None
    block = _replay_block()
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = WorkerProcess(endpoint, argv=[sys.executable, "-m", "server.cli", "router",
                                           "--listen", endpoint], ready="listening")
    worker = [sys.executable, "-m", "server.cli", "worker", "--zenoh-mode", "client",
              "--zenoh-connect", endpoint, "--no-store", "--estimator", "kalman",
              "--status-period", "5", *REALTIME]
    targets = {
        "echo": [sys.executable, str(Path(echo).resolve()), endpoint, "bench0"],
        "worker": worker,
        # for reference: the worker left to the scheduler, and the echo pinned as it is
        "worker, --cpu none": [*worker, "--cpu", "none"]}
    if shutil.which("taskset") and len(os.sched_getaffinity(0)) > 1:
        targets["echo, pinned"] = ["taskset", "-c", str(max(os.sched_getaffinity(0))),
                                   *targets["echo"]]
    results: dict[str, list[dict]] = {name: [] for name in targets}
    try:
        for _ in range(rounds):
            for name, argv in targets.items():
                results[name].append(run_step(1, 1, seconds, block, endpoint, target=argv))
    finally:
        router.stop()
    print(f"floor: 1 robot at 2 kHz, 1 sample/frame, {seconds:g} s per process, {rounds} "
          f"round(s), router + clients on loopback:")
    print("  process             CPU %   p50 ms   p99 ms   p99.9 ms  lost  duplicates")
    summary = {}
    for name, rows in results.items():
        cpu = float(np.median([r["worker_cpu_percent"] for r in rows]))
        p50 = float(np.median([r["p50_ms"] for r in rows]))
        p99 = float(np.median([r["p99_ms"] for r in rows]))
        p999 = float(np.median([r["p999_ms"] for r in rows]))
        lost = sum(r["lost"] for r in rows)
        dups = sum(r["duplicates"] for r in rows)
        summary[name] = {"cpu_percent": cpu, "p50_ms": p50, "p99_ms": p99, "p999_ms": p999,
                         "lost": lost, "duplicates": dups}
        print(f"  {name:18s} {cpu:6.1f} {p50:8.3f} {p99:8.3f} {p999:10.3f} {lost:5d} "
              f"{dups:11d}")
    ratio = summary["worker"]["cpu_percent"] / max(summary["echo"]["cpu_percent"], 1e-9)
    extra = summary["worker"]["p99_ms"] - summary["echo"]["p99_ms"]
    print(f"  cost ratio (worker CPU / echo CPU): {ratio:.2f} (limit 1.5); p99 worker - echo: "
          f"{extra:+.3f} ms (limit +0.5 ms)")
    unpinned = summary["worker, --cpu none"]["cpu_percent"] / max(
        summary["echo"]["cpu_percent"], 1e-9)
    line = f"  for reference: the worker with --cpu none / echo {unpinned:.2f}"
    if "echo, pinned" in summary:
        both = summary["worker"]["cpu_percent"] / max(
            summary["echo, pinned"]["cpu_percent"], 1e-9)
        line += f"; the worker / the echo pinned to one CPU too {both:.2f}"
    print(line)
    summary["cpu_ratio"], summary["p99_extra_ms"] = ratio, extra
    return summary


def bench_capacity(spf: int, steps: list[int], seconds: float) -> None:
    block = _replay_block()
    print(f"capacity, 2 kHz robots, {spf} samples/frame ({2000 // spf} frames/s per robot), "
          f"{seconds:g} s per step:")
    print("  (sustained: no sample lost or estimated twice, and the worker kept up: every "
          "estimate in within 1 s of the last frame)")
    print("  robots  lost  p50 ms   p99 ms  backlog s  worker CPU %  CPU %/robot  "
          "publisher CPU %  verdict", flush=True)
    for n in steps:
        r = run_step(n, spf, seconds, block)
        ok = r["lost"] == 0 and r["duplicates"] == 0 and r["drain_s"] < 1.0
        print(f"  {n:6d} {r['lost']:5d} {r['p50_ms']:7.2f} {r['p99_ms']:8.2f} "
              f"{r['drain_s']:10.2f} {r['worker_cpu_percent']:13.1f} "
              f"{r['cpu_percent_per_robot']:12.2f} {r['bench_cpu_percent']:16.1f}  "
              f"{'sustained' if ok else 'NOT sustained'}", flush=True)
        if not ok:
            break


def bench_long(seconds: float, spf: int) -> int:
    from sessions.store import open_store
    with tempfile.TemporaryDirectory() as tmp:
        store = open_store(data_dir=tmp)
        subject = store.create_subject({"code": "LONG", "body_mass_kg": 70,
                                        "foot_length_m": 0.26, "affected_side": "left"})
        sess = store.start_session(subject["id"], "long0", "kalman", {})
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        worker = WorkerProcess(endpoint, "--data-dir", tmp, "--poll", "0.2")
        session = open_session("peer", [endpoint], [])
        n = int(seconds / DT_S) // spf * spf
        receiver = Receiver(session, ["long0"], n)
        time.sleep(1.0)   # the worker polls the store and opens the recorder
        print(f"long run: {n} samples ({seconds:g} s at 2 kHz, {spf} samples/frame) ...",
              flush=True)
        cpu0, t0 = worker.cpu_since_start(), time.monotonic()
        stamps = _publish(session, ["long0"], spf, n, _replay_block())
        elapsed = time.monotonic() - t0
        cpu = worker.cpu_since_start() - cpu0
        complete = receiver.wait_all(20.0)
        session.close()
        worker.stop()   # SIGTERM: flushes the recorder
        data = store.read_samples(sess["id"])
        seq = data["seq"]
        stored_ok = seq.size == n and bool(np.all(np.diff(seq) == 1)) and seq[0] == 0
        lat = _latencies_ms(stamps, receiver, spf)
        print(f"  published {n}, estimates received {receiver.count['long0']} "
              f"(duplicates {receiver.dups}, complete {complete}), stored {seq.size} "
              f"(contiguous 0..{n - 1}: {stored_ok}); latency p50 "
              f"{np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, "
              f"max {lat.max():.1f} ms; worker CPU {100 * cpu / elapsed:.1f} %")
        store.close()
        ok = complete and stored_ok and receiver.dups == 0
        print("  PASS: none lost" if ok else "  FAIL")
        return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    from server.live.transport.zenoh_config import LAB_BENCH_ENV
    os.environ[LAB_BENCH_ENV] = "1"     # loopback only (the module docstring)
    p = argparse.ArgumentParser(prog="python -m server.live.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0, help="latency run length (10 s)")
    p.add_argument("--capacity-seconds", type=float, default=5.0, help="per capacity step")
    p.add_argument("--spf", type=int, default=20, help="samples per frame, capacity (20)")
    p.add_argument("--steps", default="1,10,20,30,40,60,80",
                   help="robot counts of the capacity ramp")
    p.add_argument("--only", choices=("latency", "capacity", "floor"),
                   help="run one benchmark")
    p.add_argument("--echo", metavar="PATH", default=None,
                   help="the echo script of the floor benchmark (default: none, skipped)")
    p.add_argument("--floor-seconds", type=float, default=10.0, help="per floor process (10 s)")
    p.add_argument("--rounds", type=int, default=1,
                   help="floor: echo then worker, this many times; medians (1)")
    p.add_argument("--long", action="store_true", help="the 10-minute, 1.2 M-sample run")
    p.add_argument("--duration", type=float, default=600.0, help="long run length (600 s)")
    p.add_argument("--realtime", action="store_true",
                   help="SCHED_FIFO for the worker and this process (see talus worker --help)")
    args = p.parse_args(argv)
    import gc
    _replay_block()
    gc.freeze()   # this process times every frame: no full collections of numba's objects
    if args.realtime:
        from server.live.transport._runtime import set_realtime
        if set_realtime(True, priority=19):
            REALTIME.append("--realtime")
    if args.long:
        return bench_long(args.duration, args.spf)
    if args.only in (None, "floor"):
        bench_floor(args.echo, args.floor_seconds, args.rounds)
    if args.only in (None, "latency"):
        bench_latency(args.seconds)
    if args.only in (None, "capacity"):
        bench_capacity(args.spf, [int(s) for s in args.steps.split(",")],
                       args.capacity_seconds)
        bench_capacity(1, [1, 2, 4, 6, 8, 12], args.capacity_seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
