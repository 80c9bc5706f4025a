"""Building a ``zenoh.Config`` for Talus components, and opening the session.

Every component takes ``--zenoh-mode peer|client|router``, ``--zenoh-connect`` and
``--zenoh-listen`` (repeatable; ``TALUS_ZENOH_MODE/CONNECT/LISTEN``, comma-separated), plus
``--zenoh-config FILE`` (``TALUS_ZENOH_CONFIG``) for a full Zenoh JSON5 file (TLS, access
control) that the options then override. On top of Zenoh's defaults we set:

- ``scouting/multicast/enabled: false``: nothing leaves the machine unless an endpoint says so;
- ``connect/retry``: 100 ms first retry, at most 250 ms between retries (Zenoh's default
  backoff grows to several seconds), so a restarted router is rejoined within a second;
- ``connect/timeout_ms: -1`` and ``connect/exit_on_failure: false``: a client started
  before its router waits for it instead of failing.

The embedded default (peer mode with no endpoints) is a rendezvous on
``tcp/127.0.0.1:7447``: the first process listens there, and later ones connect to it and
learn about each other by gossip. Everything stays on loopback.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence

#: The embedded default's rendezvous endpoint (loopback only).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")

RETRY = {"period_init_ms": 100, "period_max_ms": 250, "period_increase_factor": 1.5}


def add_config_file_option(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-config FILE`` (env TALUS_ZENOH_CONFIG): a Zenoh JSON5 file as the base."""
    parser.add_argument("--zenoh-config", default=os.environ.get("TALUS_ZENOH_CONFIG"),
                        metavar="FILE",
                        help="Zenoh JSON5 config file (TLS, access control); the --zenoh-* "
                             "options override it (env TALUS_ZENOH_CONFIG)")


def build_config(mode: str = "peer", connect: Sequence[str] = (), listen: Sequence[str] = (),
                 *, config_file: str | None = None, retry: dict | None = None):
    """A ``zenoh.Config`` for ``mode`` with the given endpoints (see the module docstring)."""
    import zenoh

    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    for endpoint in (*connect, *listen):
        if "/" not in endpoint:
            raise ValueError(f"zenoh endpoint {endpoint!r} must look like tcp/HOST:PORT")
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if not listen and mode == "peer" and not config_file:
        listen = ["tcp/127.0.0.1:0"]   # Zenoh's default peer listener binds every interface
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/retry", json.dumps(retry or RETRY))
    config.insert_json5("connect/timeout_ms", json.dumps({m: -1 for m in MODES}))
    config.insert_json5("connect/exit_on_failure", json.dumps({m: False for m in MODES}))
    return config


def endpoints_from_args(args: argparse.Namespace) -> tuple[str, list[str], list[str]]:
    """(mode, connect, listen) from ``_common.add_zenoh_options``'s options and env."""
    mode = getattr(args, "zenoh_mode", None) or "peer"
    connect = args.zenoh_connect if getattr(args, "zenoh_connect", None) else \
        list(getattr(args, "_zenoh_env_connect", []) or [])
    listen = args.zenoh_listen if getattr(args, "zenoh_listen", None) else \
        list(getattr(args, "_zenoh_env_listen", []) or [])
    return mode, list(connect), list(listen)


def open_session(mode: str = "peer", connect: Sequence[str] = (), listen: Sequence[str] = (),
                 *, config_file: str | None = None):
    """Open a Zenoh session; peer mode without endpoints uses the loopback rendezvous."""
    import zenoh

    if mode == "peer" and not connect and not listen and not config_file:
        try:
            return zenoh.open(build_config(mode, listen=[DEFAULT_ENDPOINT]))
        except zenoh.ZError:  # someone already holds the rendezvous: join it
            return zenoh.open(build_config(mode, connect=[DEFAULT_ENDPOINT],
                                           listen=["tcp/127.0.0.1:0"]))
    if mode == "router" and not listen and not config_file:
        listen = [DEFAULT_ENDPOINT]
    return zenoh.open(build_config(mode, connect, listen, config_file=config_file))


def open_from_args(args: argparse.Namespace):
    """Open the session a command's options describe; bad options are TalusInputError."""
    import zenoh

    from estimation.errors import TalusInputError

    mode, connect, listen = endpoints_from_args(args)
    try:
        return open_session(mode, connect, listen,
                            config_file=getattr(args, "zenoh_config", None))
    except (ValueError, zenoh.ZError) as exc:
        raise TalusInputError(f"cannot open the Zenoh session ({describe(args)}): "
                              f"{str(exc).split(' at /')[0]}") from None


def describe(args: argparse.Namespace) -> str:
    mode, connect, listen = endpoints_from_args(args)
    parts = [f"mode={mode}"]
    if connect:
        parts.append("connect=" + ",".join(connect))
    if listen:
        parts.append("listen=" + ",".join(listen))
    if not connect and not listen:
        parts.append(f"rendezvous={DEFAULT_ENDPOINT}")
    return " ".join(parts)
