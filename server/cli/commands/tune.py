"""``talus tune``: search an estimator's parameters on a calibration run with a load cell.

::

    talus tune test1.csv --profile p.json --estimator kalman --train-fraction 0.5 --json

Minimises the RMSE (eq. 4.13) against ``tau_ext_nm`` on the first part of the run, then
reports it on the held-out rest, before (thesis values, or ``--param`` start values) and
after; prints the chosen values as ``--param name=value`` for ``talus estimate``.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from server.cli.commands import _common

EXAMPLE = ("talus tune test1.csv --profile p.json --estimator kalman --train-fraction 0.5 "
           "--json")


def register(sub) -> None:
    p = _common.add_parser(sub, "tune", "tune an estimator's parameters against a load cell "
                           "(sec. 4.2): train on one part, report the held-out part", EXAMPLE)
    p.add_argument("recording", help="recording CSV with a load-cell torque (tau_ext_nm)")
    p.add_argument("--profile", required=True, metavar="P.json", help="estimator profile")
    p.add_argument("--estimator", required=True,
                   help="estimator name (momentum, kalman, kalman-momentum)")
    p.add_argument("--train-fraction", type=float, default=0.5,
                   help="first fraction of the run used to tune (default 0.5)")
    p.add_argument("--param", action="append", default=None, metavar="NAME=VALUE",
                   help="start value of a parameter (repeatable; default: the thesis's)")
    p.add_argument("--max-evals", type=int, default=None,
                   help="budget of estimator runs for the search")
    p.add_argument("--warmup-s", type=float, default=None,
                   help="seconds at the start left out of the RMSE (filter start-up)")
    p.add_argument("-o", "--output", metavar="OUT.json", help="write the result JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _clean(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return obj


def run(args) -> int:
    from estimation.estimators import parse_param_overrides
    from estimation.tuning import DEFAULT_MAX_EVALUATIONS, DEFAULT_WARMUP_S, tune
    from sessions.recording_csv import read_recording

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"talus tune: {msg}", file=sys.stderr, flush=True)

    profile = _common.read_profile(args.profile)
    start = parse_param_overrides(args.param, args.estimator)
    say(f"reading {args.recording}")
    rec = read_recording(args.recording, sample_rate_hz=None)
    budget = args.max_evals or DEFAULT_MAX_EVALUATIONS
    step = max(budget // 10, 1)

    def progress(done: int, total: int, best: float) -> None:
        if done % step == 0:
            say(f"{done}/{total} runs, best training RMSE {best:.4g} N m")

    say(f"searching {args.estimator} on the first {args.train_fraction:.0%} of "
        f"{len(rec)} samples")
    result = tune(args.estimator, profile, rec.theta_rad, rec.theta_dot_rad_s,
                  rec.tau_robot_nm, rec.tau_ext_nm, dt_s=rec.dt_s,
                  train_fraction=args.train_fraction, params=start, max_evaluations=budget,
                  warmup_s=DEFAULT_WARMUP_S if args.warmup_s is None else args.warmup_s,
                  progress=progress)
    report = _clean({**result.to_dict(), "recording": os.path.abspath(args.recording),
                     "profile": os.path.abspath(args.profile)})
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, out)
        say(f"wrote {args.output}")
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        b, a = result.before, result.after
        print(" ".join(f"--param {o}" for o in result.param_overrides))
        print(f"RMSE training {b['train_rmse_nm']:.4f} -> {a['train_rmse_nm']:.4f} N m, "
              f"held out {b['test_rmse_nm']:.4f} -> {a['test_rmse_nm']:.4f} N m "
              f"({result.test_improvement_percent:+.1f} %)")
    return 0
