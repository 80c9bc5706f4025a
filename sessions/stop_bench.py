"""Benchmark of stopping a long session (prints figures; not a test)::

    python -m sessions.stop_bench [--minutes 20] [--phases 3] [--runs 3] [--database-url URL]
                                  [--tracemalloc]

Each run records ``--minutes`` of a synthetic 2 kHz stream (:func:`sessions.bench.synthetic_stream`)
in ``--phases`` phases through the recorder, then stops the session as the API does
(``store.stop_session``) and prints, per run: how long the stop took to answer, how long
until the metrics computed off the request were stored, and this process's resident
memory (RSS) against its size just before the stop: the growth at the answer, the net
growth once the metrics are stored (what the process keeps), and the peak growth
(sampled every 2 ms from the stop until then). Before the stop the process hands its
free memory back to the system (:func:`sessions.store.metrics_stream.release_memory`)
so the figures count what the stop touches, not what the recording left free.
``--tracemalloc`` adds the Python allocations' peak and where the largest are (slow).
Without ``--database-url`` the store is SQLite in a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time


def rss_bytes() -> int:
    """This process's resident set size (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class PeakRss(threading.Thread):
    """Samples the resident set size every ``period_s`` until stopped; ``peak`` is the max."""

    def __init__(self, period_s: float = 0.002):
        super().__init__(daemon=True)
        self.period_s = period_s
        self.peak = rss_bytes()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.period_s):
            self.peak = max(self.peak, rss_bytes())


def main(argv: list[str] | None = None) -> int:
    from sessions.bench import EXAMPLE_SUBJECT
    from sessions.store import open_store

    p = argparse.ArgumentParser(prog="python -m sessions.stop_bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=20.0, help="session length (default 20)")
    p.add_argument("--phases", type=int, default=3, help="phases in the session (default 3)")
    p.add_argument("--runs", type=int, default=3, help="sessions recorded and stopped (default 3)")
    p.add_argument("--database-url", default=None, help="PostgreSQL URL (default: SQLite)")
    p.add_argument("--tracemalloc", action="store_true",
                   help="trace Python allocations during each stop (slow)")
    args = p.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="talus-stop-bench-") as tmp:
        store = open_store(data_dir=None if args.database_url else tmp,
                           database_url=args.database_url)
        subject = store.create_subject({**EXAMPLE_SUBJECT,
                                        "code": f"STOP{int(time.time())}-{os.getpid()}"})
        for run in range(1, args.runs + 1):
            _run(store, subject["id"], run, args)
        store.close()
    return 0


def _record(store, subject_id: int, run: int, minutes: float, phases: int) -> int:
    from sessions.bench import synthetic_stream
    sid = store.start_session(subject_id, f"stop-bench-{os.getpid()}-{run}", "kalman", {})["id"]
    n_total = int(minutes * 60 * 2000)
    per_phase = n_total // max(1, phases)
    block, minute = 200, 120_000
    modes = ("passive", "active-1", "active-2")
    phase = 0
    with store.recorder(sid) as rec:
        for start in range(0, n_total, minute):
            n = min(minute, n_total - start)
            if phase < phases and start >= phase * per_phase:
                rec.flush()
                store.add_phase(sid, modes[phase % 3], start / 2000.0, k_v=20.0)
                phase += 1
            seq, smp, est = synthetic_stream(n, seed=start, t0=start / 2000.0, seq0=start)
            for i in range(0, n, block):
                sl = slice(i, i + block)
                rec.append(seq[sl], {k: v[sl] for k, v in smp.items()},
                           {k: v[sl] for k, v in est.items()})
    return sid


def _run(store, subject_id: int, run: int, args) -> None:
    import gc
    import tracemalloc

    from sessions.store.metrics_stream import release_memory
    t0 = time.perf_counter()
    sid = _record(store, subject_id, run, args.minutes, args.phases)
    n_total = int(args.minutes * 60 * 2000)
    print(f"run {run}: recorded {args.minutes:g} min at 2 kHz ({n_total} samples, "
          f"{args.phases} phases, store {store.backend}) in {time.perf_counter() - t0:.1f} s")
    gc.collect()
    release_memory()
    if args.tracemalloc:
        tracemalloc.start(8)
    before = rss_bytes()
    sampler = PeakRss()
    sampler.start()
    t0 = time.perf_counter()
    out = store.stop_session(sid)
    answer_s = time.perf_counter() - t0
    at_answer = rss_bytes()
    while _stale(store, sid):
        time.sleep(0.01)
    metrics_s = time.perf_counter() - t0
    time.sleep(0.2)          # the metrics thread's last release_memory, after the commit
    after = rss_bytes()
    sampler.done.set()
    sampler.join()
    snap = traced = None
    if args.tracemalloc:
        snap, traced = tracemalloc.take_snapshot(), tracemalloc.get_traced_memory()
        tracemalloc.stop()
    rows = store.get_session(sid, compute_stale=False)["metrics"]
    mb = 1e6
    print(f"run {run}: stop answered in {answer_s * 1e3:.0f} ms (status {out['status']}); "
          f"{len(rows)} metric rows ({', '.join(r['label'] for r in rows)}) stored "
          f"{metrics_s:.2f} s after the stop")
    print(f"run {run}: RSS {before / mb:.0f} MB before the stop; growth "
          f"{(at_answer - before) / mb:+.1f} MB at the answer, "
          f"{(after - before) / mb:+.1f} MB net once the metrics are stored, "
          f"{(max(sampler.peak, after) - before) / mb:+.1f} MB at the peak")
    if snap is not None:
        print(f"run {run}: Python allocations (tracemalloc, whose own records the RSS "
              f"figures include): peak {traced[1] / mb:.1f} MB, {traced[0] / mb:.1f} MB "
              f"still held once the metrics are stored; the largest held:")
        for st in snap.statistics("lineno")[:6]:
            print(f"    {st}")


def _stale(store, session_id: int) -> bool:
    from sessions.models import Session
    with store.read() as s:
        return bool(s.get(Session, session_id).metrics_stale)


if __name__ == "__main__":
    raise SystemExit(main())
