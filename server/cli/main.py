"""The ``talus`` command: one entry point, one module per subcommand.

Each module in :mod:`server.cli.commands` defines ``register(subparsers)``, which adds
its parser (with a ``--help`` example) and sets ``func`` to a ``run(args) -> int``.
Modules import their heavy dependencies inside ``run`` so that ``talus --help``
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from estimation.errors import TalusInputError

#: Subcommand modules under server.cli.commands, in the order ``--help`` lists them.
COMMANDS = (
    "serve", "simulate", "reproduce", "estimate", "identify", "tune", "bench",
    "validate", "robot_check", "worker", "robot_sim", "robot_bridge", "router", "pki", "user",
    "health", "warmup",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="talus",
        description="Ankle torque estimation for robot-assisted ankle therapy.",
        epilog="Example: talus estimate rec.csv --profile p.json --estimator kalman -o out.csv",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"server.cli.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"server.cli.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except TalusInputError as exc:
        print(f"talus {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.filename is None:
            raise
        # a file or folder that cannot be read or written: one line naming it
        print(f"talus {args.command}: error: {exc.filename!s}: {exc.strerror}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
