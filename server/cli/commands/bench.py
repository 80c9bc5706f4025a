"""``talus bench``: how fast the estimators run, streaming and batch, against filterpy."""

from __future__ import annotations

import argparse
import json

from server.cli.commands import _common

EXAMPLE = "talus bench --json --samples 7200000"


def register(sub) -> None:
    p = _common.add_parser(sub, "bench", "measure estimator speed (streaming frames, batch, "
                           "filterpy for scale)", EXAMPLE)
    p.add_argument("--samples", type=int, default=7_200_000,
                   help="samples of the batch run (default 7,200,000: one hour at 2 kHz)")
    p.add_argument("--estimator", action="append", default=None,
                   help="only this estimator (repeatable; default all)")
    p.add_argument("--json", action="store_true", help="print the figures as a JSON list")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from estimation import bench
    from estimation.errors import ParameterError
    from estimation.estimators import ESTIMATOR_NAMES

    if not 1000 <= args.samples <= 100_000_000:
        raise ParameterError(f"--samples must be in [1000, 1e8], got {args.samples!r}")
    names = args.estimator or list(ESTIMATOR_NAMES)
    for name in names:
        if name not in ESTIMATOR_NAMES:
            raise ParameterError(f"unknown estimator {name!r}; choose one of "
                                 f"{', '.join(ESTIMATOR_NAMES)}")
    rows = bench.run(samples=args.samples, estimators=names,
                     streaming_samples=min(args.samples, 200_000))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'estimator':16} {'mode':10} {'frame':>6} {'us/sample':>10} {'samples/s':>12} "
          f"{'filterpy us':>12} {'speedup':>8}")
    for r in rows:
        fp = r["filterpy_us_per_sample"]
        sp = r["speedup_vs_filterpy"]
        frame = r.get("frame_samples", "")
        print(f"{r['estimator']:16} {r['mode']:10} {frame!s:>6} {r['us_per_sample']:10.4f} "
              f"{r['samples_per_s']:12.4g} {'-' if fp is None else f'{fp:.2f}':>12} "
              f"{'-' if sp is None else f'{sp:.0f}x':>8}")
        if r["mode"] == "batch":
            print(f"{'':16} {'':10} {'':>6} {r['samples']:,} samples in {r['seconds']:.3f} s")
    return 0
