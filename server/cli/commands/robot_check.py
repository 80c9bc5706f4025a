"""``talus robot-check``: the daily robot check from a recording, or on the simulated robot."""

from __future__ import annotations

import argparse
import json
import sys

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "robot-check",
        "the daily robot check (no foot): friction both ways from two ramps and the gravity "
        "torque from a slow sweep (protocol robot-check); with --robot, stored as the "
        "robot's next version with the difference from the last",
        "talus robot-check --simulate --robot robot-1 --data-dir data")
    p.add_argument("recording", nargs="?", metavar="REC.csv",
                   help="a recording of the robot-check protocol (with its phase column)")
    p.add_argument("--simulate", action="store_true",
                   help="run the protocol on the simulated robot instead")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed")
    p.add_argument("--friction-scale", type=float, default=1.0,
                   help="the simulated robot's friction, times the thesis's")
    p.add_argument("--friction-asymmetry", type=float, default=0.0,
                   help="the simulated robot's friction this share stronger in dorsiflexion")
    p.add_argument("--profile", metavar="P.json",
                   help="the robot's inertia, damping, stick velocity and foot-plate gravity "
                        "(default: the thesis's Anklebot with its bare foot-plate)")
    p.add_argument("--robot", metavar="ID", help="store the check as this robot's next version")
    _common.add_data_dir(p)
    p.add_argument("--database-url", default=None, help="PostgreSQL URL (else --data-dir)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from estimation.errors import TalusInputError
    from estimation.identify.robot_check import (
        default_robot_profile,
        robot_check,
        simulate_robot_check,
    )
    from sessions.recording_csv import read_recording

    if bool(args.recording) == bool(args.simulate):
        raise TalusInputError("give a recording of the robot-check protocol, or --simulate")
    profile = _common.read_profile(args.profile) if args.profile else default_robot_profile()
    if args.simulate:
        c = simulate_robot_check(args.seed, args.friction_scale, args.friction_asymmetry).columns
        cols = (c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"], c["phase"])
        source = "simulated"
    else:
        rec = read_recording(args.recording, sample_rate_hz=None)
        cols = (rec.t_s, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm, rec.phase)
        source = "recording"
    result = robot_check(*cols, profile).to_dict()
    if args.robot:
        from sessions.store import open_store
        store = open_store(args.data_dir, args.database_url)
        stored = store.add_robot_check(args.robot, result, source)
        result = stored["result"]
        print(f"talus robot-check: stored version {stored['version']} of robot {args.robot}",
              file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        print(_table(result))
    return 0


def _table(r: dict) -> str:
    f = r["friction"]
    lines = ["way   static (N m)     Coulomb (N m)    viscous (N m s/rad)"]
    for way, name in (("+", "dorsi"), ("-", "plantar")):
        x = f[way]
        lines.append(f"{name:7s} {x['static_nm']:6.3f} ± {x['static_se_nm']:.3f}   "
                     f"{x['coulomb_nm']:6.3f} ± {x['coulomb_se_nm']:.3f}   "
                     f"{x['viscous_nm_s_per_rad']:6.3f} ± {x['viscous_se_nm_s_per_rad']:.3f}")
    lines.append(f"gravity torque l M g: {r['gravity_torque_nm']:.3f} ± "
                 f"{r['gravity_torque_se_nm']:.3f} N m")
    for k, v in (r.get("difference") or {}).items():
        lines.append(f"  since the last check: {k} {v:+.3f}")
    return "\n".join(lines)
