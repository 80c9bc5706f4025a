"""``talus reproduce``: the thesis's chapter 4 and 5 experiments on the simulator, as a report."""

from __future__ import annotations

import argparse
import sys

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "reproduce",
        "reproduce the thesis's tests (chapters 4-5) on the simulator: Markdown report + plots",
        "talus reproduce -o docs/reproduction --seeds 0,1,2,3,4")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="folder for README.md, results.json and the PNG figures")
    p.add_argument("--seeds", default="0,1,2,3,4",
                   help="comma-separated seeds to average over (default 0,1,2,3,4)")
    p.add_argument("--sweep-seeds", type=int, default=10, metavar="N",
                   help="noise seeds of the held-joint sweep over every protocol and "
                        "friction (default 10; at least 1)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from estimation.errors import TalusInputError

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise TalusInputError(f"--seeds must be comma-separated integers, "
                              f"got {args.seeds!r}") from None
    if not seeds:
        raise TalusInputError("--seeds is empty")
    from estimation.reproduce.report import reproduce

    if args.sweep_seeds < 1:
        raise TalusInputError(f"--sweep-seeds must be >= 1, got {args.sweep_seeds}")
    from sessions.validation import reference_table

    reproduce(args.output, seeds, log=lambda msg: print(msg, file=sys.stderr),
              sweep_seeds=list(range(args.sweep_seeds)), reference=reference_table)
    return 0
