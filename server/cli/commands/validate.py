"""``talus validate``: every estimator, default and alone, against a load cell or a truth file."""

from __future__ import annotations

import argparse
import json
import sys

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "validate",
        "validate the estimators on recordings with a load cell or a truth file: RMSE per "
        "phase of the default and of the estimator alone, coverage of the 95 %% interval "
        "and of the proven band, width and interval score (table, CSV, JSON, plot)",
        "talus validate tests/data/reference/recordings -o validation/")
    p.add_argument("inputs", nargs="+", metavar="REC.csv|DIR",
                   help="recordings (.csv or .csv.gz) or folders of them; a recording "
                        "validates if it has a load cell (tau_ext_nm or load_cell_v) or a "
                        "REC.truth.csv[.gz] beside it")
    p.add_argument("--profile", metavar="P.json",
                   help="profile of every recording (default: each one's REC.profile.json)")
    p.add_argument("--estimator", action="append", metavar="NAME",
                   help="an estimator to run (repeatable; default all three)")
    p.add_argument("-o", "--output", metavar="DIR",
                   help="folder for validation.csv, validation.json and validation.png")
    p.add_argument("--json", action="store_true", help="print the rows as JSON, not a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from estimation.errors import TalusInputError
    from estimation.estimators import ESTIMATOR_NAMES
    from sessions.validation import table, validate, write_outputs

    names = args.estimator or list(ESTIMATOR_NAMES)
    for n in names:
        if n not in ESTIMATOR_NAMES:
            raise TalusInputError(f"unknown estimator {n!r}; choose from "
                                  f"{', '.join(ESTIMATOR_NAMES)}")
    profile = _common.read_profile(args.profile) if args.profile else None
    rows, skipped = validate(args.inputs, names, profile,
                             progress=lambda m: print(f"talus validate: {m}", file=sys.stderr))
    for s in skipped:
        print(f"talus validate: skipped {s}", file=sys.stderr)
    if not rows:
        raise TalusInputError("no recording with a load cell or a truth file to validate")
    if args.output:
        paths = write_outputs(rows, skipped, args.output)
        print(f"talus validate: wrote {', '.join(str(p) for p in paths.values())}",
              file=sys.stderr)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=1, allow_nan=False))
    else:
        print(table(rows))
    return 0
