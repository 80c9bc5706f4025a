"""``talus simulate``: run a thesis protocol on the simulated Anklebot, write a recording.

Writes the recording CSV contract (plus truth columns) and the plant's nominal
estimator profile; ``--list`` names the protocols and subject presets; ``--bench``
prints the speed of every protocol and the pacer's drift (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "simulate", "simulate the Anklebot running a thesis protocol, write a recording",
        "talus simulate --protocol mockup-test2 --seed 1 -o rec.csv --profile-out profile.json")
    p.add_argument("--protocol", help="protocol name (see --list) or a protocol JSON file")
    p.add_argument("--subject", default=None,
                   help="subject preset (see --list) or a subject JSON file "
                        "(ankle protocols; default healthy-adult)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-friction", action="store_true", help="frictionless actuator")
    p.add_argument("--friction-scale", type=float, default=1.0, metavar="X",
                   help="scale the thesis friction by X (default 1)")
    p.add_argument("--spring-stiffness", type=float, default=None, metavar="K",
                   help="mock-up spring stiffness, N m/rad (default 20; the thesis fits 1.2)")
    p.add_argument("-o", "--output", help="recording CSV to write")
    p.add_argument("--profile-out", help="nominal profile JSON to write")
    p.add_argument("--list", action="store_true", help="list protocols and subject presets")
    p.add_argument("--json", action="store_true", help="print a JSON summary of the run")
    p.add_argument("--bench", action="store_true",
                   help="benchmark: x real time per protocol and the pacer's drift")
    p.set_defaults(func=run)


def _list() -> int:
    from estimation.sim import PRESETS, PROTOCOLS
    print("protocols:")
    for name, proto in PROTOCOLS.items():
        print(f"  {name:24s} {proto.duration_s:6.1f} s  {proto.setup:8s} {proto.description}")
    print("subjects (ankle protocols):")
    for name, subj in PRESETS.items():
        print(f"  {name:28s} I {subj.inertia_kg_m2:g} kg m^2, B {subj.damping_nm_s_per_rad:g} "
              f"N m s/rad, K {subj.stiffness_nm_per_rad:g} N m/rad, strength dorsi "
              f"{subj.max_dorsiflexion_nm:g} / plantar {subj.max_plantarflexion_nm:g} N m")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.list:
        return _list()
    if args.bench:
        from estimation.sim.bench import main as bench_main
        return bench_main([])
    from estimation.errors import TalusInputError

    if not args.protocol:
        raise TalusInputError("--protocol is required (see talus simulate --list)")
    if not args.output and not args.profile_out:
        raise TalusInputError("nothing to write: give -o REC.csv and/or --profile-out P.json")
    if not (args.friction_scale >= 0.0):
        raise TalusInputError(f"--friction-scale must be >= 0, got {args.friction_scale}")
    if args.spring_stiffness is not None and not (args.spring_stiffness >= 0.0):
        raise TalusInputError(f"--spring-stiffness must be >= 0, got {args.spring_stiffness}")
    from estimation.sim import run_protocol
    from sessions.recording_csv import write_csv_atomic

    result = run_protocol(args.protocol, subject=args.subject, seed=args.seed,
                          friction=not args.no_friction, friction_scale=args.friction_scale,
                          spring_stiffness_nm_per_rad=args.spring_stiffness)
    if args.output:
        write_csv_atomic(args.output, result.columns)
    if args.profile_out:
        path = Path(args.profile_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(result.profile.to_json() + "\n", encoding="utf-8")
    summary = {
        "protocol": result.protocol.name, "setup": result.protocol.setup,
        "subject": result.subject.name if result.subject else None, "seed": result.seed,
        "friction": result.plant.has_friction, "duration_s": result.duration_s,
        "n_samples": int(result.columns["t_s"].size),
        "realtime_factor": round(result.realtime_factor, 1),
        "phases": result.protocol.phase_table(),
        "output": args.output, "profile_out": args.profile_out,
    }
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{summary['protocol']}: {summary['n_samples']} samples "
              f"({summary['duration_s']:g} s, {summary['realtime_factor']:g}x real time)"
              + (f" -> {args.output}" if args.output else ""), file=sys.stderr)
    return 0
