"""Benchmark of the friction-aware identification and the online tracker (prints figures).

Run with ``python -m estimation.identify.bench_friction``. The run is the simulator's
``identification-friction`` protocol (60 s at 2 kHz behind the thesis's friction); the
figures time the fits alone, and the tracker's cost per frame of ``--frame`` samples.
"""

from __future__ import annotations

import argparse
import time

from estimation.identify.friction_aware import identify_impedance_friction_aware
from estimation.identify.online import OnlineImpedanceTracker, body_mass_prior


def main(argv: list[str] | None = None) -> int:
    from estimation.sim import run_protocol
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frame", type=int, default=20)
    args = parser.parse_args(argv)
    res = run_protocol("identification-friction", seed=1)
    c, fr = res.columns, res.profile.friction
    t, th, thd, tau = c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"]
    print(f"friction-aware identification benchmark: {t.size} samples "
          f"({t[-1] - t[0]:.0f} s at 2 kHz), best of {args.repeat}")
    rows = [
        ("friction-aware fit alone", lambda: identify_impedance_friction_aware(
            t, th, tau, friction=fr, kv_nm_per_rad=5.0, plain=False)),
        ("friction-aware fit + plain fit beside it", lambda: identify_impedance_friction_aware(
            t, th, tau, friction=fr, kv_nm_per_rad=5.0, theta_dot_rad_s=thd)),
    ]
    for label, fn in rows:
        times = [_time(fn) for _ in range(max(args.repeat, 1))]
        wall, cpu = min(t[0] for t in times), min(t[1] for t in times)
        print(f"  {label:42s} {wall * 1e3:8.1f} ms wall, {cpu * 1e3:8.1f} ms CPU")
    fit = identify_impedance_friction_aware(t, th, tau, friction=fr, kv_nm_per_rad=5.0,
                                            theta_dot_rad_s=thd)
    print(f"  (I {fit.inertia_kg_m2:.4f}, B {fit.damping_nm_s_per_rad:.3f}, "
          f"K {fit.stiffness_nm_per_rad:.2f}; truth 0.04, 1.992, 29.78; moving "
          f"{100 * fit.moving_share:.0f} %)")
    trk = OnlineImpedanceTracker(fr, body_mass_prior(68.0))
    n = args.frame
    t0, c0 = time.perf_counter(), time.process_time()
    for start in range(0, th.size, n):
        trk.update(th[start:start + n], tau[start:start + n])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    frames = -(-th.size // n)
    print(f"  online tracker: {wall / frames * 1e6:.0f} us wall, {cpu / frames * 1e6:.0f} us "
          f"CPU per {n}-sample frame ({(t[-1] - t[0]) / cpu:.0f} x real time on CPU)")
    return 0


def _time(fn) -> tuple[float, float]:
    """Wall and CPU seconds of one call (CPU time is what a loaded machine does not blur)."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


if __name__ == "__main__":
    raise SystemExit(main())
