"""Benchmark of the simulator (prints figures; not a test).

- Speed: every protocol run once to compile, then timed; prints x real time.
- Pacing: a 10-minute run of ``mockup-test2`` looped at 2 kHz in blocks of 20 samples on
  a fake clock that oversleeps by up to 0.8 ms per wake-up, paced by
  :class:`estimation.sim.RealTimePacer` (absolute schedule) and, for contrast, by a naive
  ``sleep(block period)`` loop; prints the schedule error at the end of each.
- ``--real S``: additionally pace S seconds against the real monotonic clock.

Run: ``.venv/bin/python -m estimation.sim.bench`` or ``talus simulate --bench``.
"""

from __future__ import annotations

import argparse
import time

from estimation.model import SAMPLE_TIME_S


def bench_speed(repeats: int = 2) -> list[tuple[str, float, float]]:
    from estimation.sim import list_protocols, run_protocol

    rows = []
    for name in list_protocols():
        run_protocol(name, seed=0)  # compile / warm up
        best = min(run_protocol(name, seed=s).wall_time_s for s in range(repeats))
        duration = run_protocol(name, seed=0).duration_s
        rows.append((name, duration, duration / best))
    return rows


def bench_pacer(minutes: float = 10.0, block_samples: int = 20) -> dict[str, float]:
    from estimation.sim import Simulation
    from estimation.sim.pacer import FakeClock, RealTimePacer

    n_blocks = int(minutes * 60.0 / (block_samples * SAMPLE_TIME_S))
    clock = FakeClock(seed=1)
    sim = Simulation("mockup-test2", seed=0, loop=True)
    pacer = RealTimePacer(sim, block_samples, clock=clock, sleep=clock.sleep,
                          max_blocks=n_blocks)
    t_wall = time.perf_counter()
    last_t = 0.0
    for block in pacer:
        clock.work(20e-6)              # publishing cost
        last_t = float(block["t_s"][-1])
    wall = time.perf_counter() - t_wall
    schedule_end = pacer.t0 + n_blocks * pacer.block_period_s
    drift_paced = pacer.last_lateness_s
    # naive relative sleeping on the same fake clock
    naive = FakeClock(seed=1)
    for _ in range(n_blocks):
        naive.sleep(block_samples * SAMPLE_TIME_S)
        naive.work(20e-6)
    drift_naive = naive.now - schedule_end
    return {"minutes": minutes, "blocks": n_blocks, "samples": n_blocks * block_samples,
            "last_sample_t_s": last_t, "paced_drift_s": drift_paced,
            "paced_max_lateness_s": pacer.max_lateness_s, "naive_drift_s": drift_naive,
            "wall_s": wall}


def bench_real(seconds: float, block_samples: int = 20) -> dict[str, float]:
    from estimation.sim import RealTimePacer, Simulation

    sim = Simulation("mockup-test2", seed=0, loop=True)
    n_blocks = int(seconds / (block_samples * sim.dt_s))
    pacer = RealTimePacer(sim, block_samples, max_blocks=n_blocks)
    for _ in pacer:
        pass
    end = time.monotonic()
    return {"seconds": seconds, "drift_s": end - pacer.deadline(n_blocks - 1),
            "max_lateness_s": pacer.max_lateness_s, "late_blocks": pacer.late_blocks}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real", type=float, default=0.0, metavar="S",
                        help="also pace S seconds in real time")
    args = parser.parse_args(argv)
    print("simulator speed (one pass, 20 kHz substeps, 2 kHz samples):")
    for name, duration, factor in bench_speed():
        print(f"  {name:24s} {duration:6.1f} s simulated  {factor:8.0f}x real time")
    r = bench_pacer()
    print(f"pacer, {r['minutes']:g} min of schedule on a fake clock (oversleep <= 0.8 ms, "
          f"{r['blocks']} blocks of 20 samples):")
    print(f"  absolute schedule: error at the end {r['paced_drift_s'] * 1e3:.3f} ms "
          f"(max lateness {r['paced_max_lateness_s'] * 1e3:.3f} ms)")
    print(f"  naive sleep(period): error at the end {r['naive_drift_s']:.2f} s")
    print(f"  (ran in {r['wall_s']:.1f} s wall; last sample t = {r['last_sample_t_s']:.4f} s)")
    if args.real > 0:
        rr = bench_real(args.real)
        print(f"real clock, {rr['seconds']:g} s: end error {rr['drift_s'] * 1e3:.3f} ms, max "
              f"lateness {rr['max_lateness_s'] * 1e3:.3f} ms, late blocks {rr['late_blocks']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
