"""Storage benchmark (prints figures; not a test)::

    python -m sessions.bench [--minutes 60] [--database-url URL] [--block 100]

Records ``--minutes`` of a synthetic 2 kHz stream (sensor noise like the reference
recordings) through the :class:`~sessions.recorder.Recorder` in blocks of ``--block``
samples, as the worker does, then prints the bytes stored per sample (all eleven
channels; chunk payloads and, for SQLite, the whole database file), the recorder's
CPU time per second of data (the share of one core a 2 kHz robot costs), and the time
to export the session as recording CSV. Without ``--database-url`` it uses a SQLite
store in a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

#: A plausible subject (the benchmark gives it a code of its own).
EXAMPLE_SUBJECT = {"code": "S01", "body_mass_kg": 70.0, "foot_length_m": 0.26,
                   "affected_side": "left"}


def synthetic_stream(n: int, seed: int = 0, t0: float = 0.0, seq0: int = 0):
    """A 2 kHz stream like the mock-up's: seq, samples, estimates (seeded noise)."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / 2000.0
    theta = 0.3 * np.sin(2 * np.pi * 0.4 * t) + 2e-4 * rng.standard_normal(n)
    theta_dot = 0.3 * 2 * np.pi * 0.4 * np.cos(2 * np.pi * 0.4 * t) + 5e-3 * rng.standard_normal(n)
    tau_robot = 20.0 * (0.1 * np.sin(2 * np.pi * 0.4 * t) - theta) + 0.05 * rng.standard_normal(n)
    tau_ext = -1.2 * theta + 0.5 * np.sin(2 * np.pi * 1.1 * t) + 0.02 * rng.standard_normal(n)
    tau_ankle = tau_ext + 0.1 * rng.standard_normal(n)
    samples = {"t_s": t, "theta_rad": theta, "theta_dot_rad_s": theta_dot,
               "tau_robot_nm": tau_robot, "theta_ref_rad": 0.1 * np.sin(2 * np.pi * 0.4 * t),
               "tau_ext_nm": tau_ext}
    estimates = {"tau_ankle_nm": tau_ankle, "tau_passive_nm": -1.2 * theta,
                 "tau_active_nm": tau_ankle + 1.2 * theta,
                 "tau_ankle_std_nm": 0.05 + 0.001 * rng.standard_normal(n)}
    return seq0 + np.arange(n, dtype=np.int64), samples, estimates


def main(argv: list[str] | None = None) -> int:
    from sessions import exports
    from sessions.store import open_store

    p = argparse.ArgumentParser(prog="python -m sessions.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=60.0, help="session length (default 60)")
    p.add_argument("--block", type=int, default=100, help="samples per append (default 100)")
    p.add_argument("--database-url", default=None, help="PostgreSQL URL (default: SQLite)")
    args = p.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="talus-bench-") as tmp:
        store = open_store(data_dir=None if args.database_url else tmp,
                           database_url=args.database_url)
        subject = store.create_subject({**EXAMPLE_SUBJECT,
                                        "code": f"BENCH{int(time.time())}"})
        sess = store.start_session(subject["id"], f"bench-{os.getpid()}", "kalman", {})
        store.add_phase(sess["id"], "passive", 0.0, k_v=20.0)
        n_total = int(args.minutes * 60 * 2000)
        minute = 120_000
        rec = store.recorder(sess["id"])
        cpu = wall = 0.0
        for start in range(0, n_total, minute):
            n = min(minute, n_total - start)
            seq, smp, est = synthetic_stream(n, seed=start, t0=start / 2000.0, seq0=start)
            c0, w0 = time.process_time(), time.perf_counter()
            for i in range(0, n, args.block):
                sl = slice(i, i + args.block)
                rec.append(seq[sl], {k: v[sl] for k, v in smp.items()},
                           {k: v[sl] for k, v in est.items()})
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
        c0 = time.process_time()
        rec.close()
        cpu += time.process_time() - c0
        seconds = n_total / 2000.0
        payload = store.storage_bytes(sess["id"])
        print(f"session: {args.minutes:g} min at 2 kHz = {n_total} samples, 11 channels, "
              f"store {store.backend}")
        print(f"stored chunk payload: {payload / n_total:.2f} B/sample "
              f"({payload / 1e6:.1f} MB)")
        if not args.database_url:
            files = sum(f.stat().st_size for f in Path(tmp).glob("talus.sqlite3*"))
            print(f"SQLite files (incl. index, WAL): {files / n_total:.2f} B/sample")
        print(f"recorder CPU: {cpu / seconds * 1e3:.2f} ms per second of data "
              f"= {100 * cpu / seconds:.2f} % of one core per 2 kHz robot "
              f"(wall {wall:.1f} s for {seconds:.0f} s of data)")
        t0 = time.perf_counter()
        size = 0
        with open(os.devnull, "wb") as sink:
            for part in exports.iter_csv(store.iter_samples(sess["id"])):
                sink.write(part)
                size += len(part)
        dt = time.perf_counter() - t0
        print(f"CSV export: {dt:.2f} s for {size / 1e6:.0f} MB "
              f"({dt * 3600 / seconds:.2f} s per hour of session)")
        t0 = time.perf_counter()
        data = store.read_samples(sess["id"], 0.0, min(seconds, 600.0))
        from sessions.samples import decimate
        decimate({k: v for k, v in data.items() if k != "phase"}, 2000)
        print(f"read + decimate 10 min to 2000 points: {time.perf_counter() - t0:.2f} s")
        t0 = time.perf_counter()
        store.stop_session(sess["id"])
        print(f"stop (metrics over the whole session): {time.perf_counter() - t0:.2f} s")
        assert np.isfinite(payload)
        store.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
