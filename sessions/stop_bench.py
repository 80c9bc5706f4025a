"""Benchmark of stopping a long session (prints figures; not a test)::

    python -m sessions.stop_bench [--minutes 20] [--phases 3] [--database-url URL]

Records ``--minutes`` of a synthetic 2 kHz stream (:func:`sessions.bench.synthetic_stream`)
in ``--phases`` phases through the recorder, then stops the session as the API does
(``store.stop_session``) and prints how long the stop took to answer, how much this
process's resident memory grew (the peak, sampled every 5 ms, during the stop and until
the metrics computed off the request are stored) and how long those metrics took.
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

    def __init__(self, period_s: float = 0.005):
        super().__init__(daemon=True)
        self.period_s = period_s
        self.peak = rss_bytes()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.period_s):
            self.peak = max(self.peak, rss_bytes())


def main(argv: list[str] | None = None) -> int:
    from sessions.bench import EXAMPLE_SUBJECT, synthetic_stream
    from sessions.store import open_store

    p = argparse.ArgumentParser(prog="python -m sessions.stop_bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=20.0, help="session length (default 20)")
    p.add_argument("--phases", type=int, default=3, help="phases in the session (default 3)")
    p.add_argument("--database-url", default=None, help="PostgreSQL URL (default: SQLite)")
    args = p.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="talus-stop-bench-") as tmp:
        store = open_store(data_dir=None if args.database_url else tmp,
                           database_url=args.database_url)
        subject = store.create_subject({**EXAMPLE_SUBJECT, "code": f"STOP{int(time.time())}"})
        sess = store.start_session(subject["id"], f"stop-bench-{os.getpid()}", "kalman", {})
        sid = sess["id"]
        n_total = int(args.minutes * 60 * 2000)
        per_phase = n_total // max(1, args.phases)
        block, minute = 200, 120_000
        t0 = time.perf_counter()
        modes = ("passive", "active-1", "active-2")
        phase = 0
        with store.recorder(sid) as rec:
            for start in range(0, n_total, minute):
                n = min(minute, n_total - start)
                if phase < args.phases and start >= phase * per_phase:
                    rec.flush()
                    store.add_phase(sid, modes[phase % 3], start / 2000.0, k_v=20.0)
                    phase += 1
                seq, smp, est = synthetic_stream(n, seed=start, t0=start / 2000.0, seq0=start)
                for i in range(0, n, block):
                    sl = slice(i, i + block)
                    rec.append(seq[sl], {k: v[sl] for k, v in smp.items()},
                               {k: v[sl] for k, v in est.items()})
        print(f"recorded {args.minutes:g} min at 2 kHz ({n_total} samples, {args.phases} "
              f"phases, store {store.backend}) in {time.perf_counter() - t0:.1f} s")
        import gc
        gc.collect()
        before = rss_bytes()
        sampler = PeakRss()
        sampler.start()
        t0 = time.perf_counter()
        out = store.stop_session(sid)
        answer_s = time.perf_counter() - t0
        while store.session_info(sid) and _stale(store, sid):
            time.sleep(0.01)
        metrics_s = time.perf_counter() - t0
        sampler.done.set()
        sampler.join()
        rows = store.get_session(sid, compute_stale=False)["metrics"]
        print(f"stop answered in {answer_s * 1e3:.0f} ms (status {out['status']})")
        print(f"metrics stored off the request after {metrics_s:.2f} s: "
              f"{len(rows)} rows ({', '.join(r['label'] for r in rows)})")
        print(f"resident memory: {before / 1e6:.0f} MB before the stop, peak growth "
              f"{(sampler.peak - before) / 1e6:.1f} MB until the metrics were stored")
        store.close()
    return 0


def _stale(store, session_id: int) -> bool:
    from sessions.models import Session
    with store.read() as s:
        return bool(s.get(Session, session_id).metrics_stale)


if __name__ == "__main__":
    raise SystemExit(main())
