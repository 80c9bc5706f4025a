"""Helpers shared by subcommands: example epilogs, file reading, common options."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from estimation.errors import ProfileError
from estimation.profile import Profile


def add_parser(sub, name: str, help: str, example: str) -> argparse.ArgumentParser:
    """A subcommand parser whose ``--help`` ends with an example."""
    return sub.add_parser(name, help=help, description=help,
                          epilog=f"Example:\n  {example}",
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def read_profile(path: str | os.PathLike) -> Profile:
    """Load a profile JSON file, refusing a missing or malformed file by name."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ProfileError(f"cannot read profile {os.fspath(path)!r}: {exc.strerror}") from None
    return Profile.from_json(text)


def add_data_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", default=os.environ.get("TALUS_DATA_DIR"),
                        help="data folder (SQLite store, sessions); env TALUS_DATA_DIR")


def add_zenoh_options(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-mode/--zenoh-connect/--zenoh-listen`` with TALUS_ZENOH_* defaults."""
    from server.live.transport.zenoh_config import env_list

    parser.add_argument("--zenoh-mode", choices=("peer", "client", "router"),
                        default=os.environ.get("TALUS_ZENOH_MODE") or None,
                        help="Zenoh session mode (env TALUS_ZENOH_MODE; default: the "
                             "--zenoh-config file's, else peer)")
    parser.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                        help="endpoint to connect to, repeatable (env TALUS_ZENOH_CONNECT)")
    parser.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                        help="endpoint to listen on, repeatable (env TALUS_ZENOH_LISTEN)")
    parser.add_argument("--zenoh-insecure-lab-bench", action="store_true", default=None,
                        help="allow plain, unauthenticated Zenoh on loopback only: a lab "
                             "bench with no patient (env TALUS_ZENOH_INSECURE_LAB_BENCH=1); "
                             "otherwise mutual TLS with talus pki is required")
    parser.set_defaults(_zenoh_env_connect=env_list("TALUS_ZENOH_CONNECT"),
                        _zenoh_env_listen=env_list("TALUS_ZENOH_LISTEN"))


def add_live_options(parser: argparse.ArgumentParser, *, realtime: bool = True) -> None:
    """The options of a live process: Zenoh (:func:`add_zenoh_options`), its config file
    and, with ``realtime``, ``--realtime``."""
    from server.live.transport._runtime import add_realtime_option
    from server.live.transport.zenoh_config import add_config_file_option

    add_zenoh_options(parser)
    add_config_file_option(parser)
    if realtime:
        add_realtime_option(parser)
