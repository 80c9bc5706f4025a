"""``talus router``: a Zenoh router in this process, for components on other machines.

Its config comes from ``talus pki router-config`` (mutual TLS and the access control
generated from the identities); plain tcp needs ``--zenoh-insecure-lab-bench`` and
loopback (docs/deployment.md, section 3)."""

from __future__ import annotations

import argparse

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "router", "run a Zenoh router that robots, workers and servers join",
        "talus router --zenoh-config router.json5   (talus pki router-config ... -o router.json5)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447); "
                        "same as --zenoh-listen")
    _common.add_live_options(p, realtime=False)
    p.set_defaults(func=run, zenoh_mode="router")


def run(args: argparse.Namespace) -> int:
    import logging
    import time

    from server.live.transport import _runtime, zenoh_config

    _runtime.setup_logging()
    log = logging.getLogger("talus.router")
    _, connect, listen = zenoh_config.endpoints_from_args(args)
    listen = (args.listen or []) + (args.zenoh_listen or []) or listen
    stop = _runtime.stop_event()
    from estimation.errors import TalusInputError
    try:
        session = zenoh_config.open_session(
            "router", connect, listen, config_file=args.zenoh_config,
            lab_bench=getattr(args, "zenoh_insecure_lab_bench", None) or None)
    except zenoh_config.InsecureZenohError as exc:
        raise TalusInputError(str(exc)) from None
    try:
        where = ",".join(listen or _file_listen(args.zenoh_config)) \
            or zenoh_config.DEFAULT_ENDPOINT
        _runtime.ready(f"talus router: listening on {where} (zid {session.zid()}; "
                       f"monotonic {time.monotonic():.6f})")
        while not stop.wait(1.0):
            pass
        log.info("router stopping")
    finally:
        session.close()
    return 0


def _file_listen(path: str | None) -> list[str]:
    """The endpoints a config file makes the router listen on (what it prints)."""
    if not path:
        return []
    import zenoh

    from server.live.transport import zenoh_config
    try:
        return zenoh_config._endpoints(zenoh.Config.from_file(path), "listen/endpoints",
                                       "router")
    except (zenoh.ZError, ValueError, OSError):
        return []
