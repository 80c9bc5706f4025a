"""Building a ``zenoh.Config`` for Talus components, and opening the session.

Every component takes ``--zenoh-mode peer|client|router``, ``--zenoh-connect`` and
``--zenoh-listen`` (repeatable; ``TALUS_ZENOH_MODE/CONNECT/LISTEN``, comma-separated), plus
``--zenoh-config FILE`` (``TALUS_ZENOH_CONFIG``) for a full Zenoh JSON5 file (TLS, access
control) that the options then override. On top of Zenoh's defaults we set:

- ``scouting/multicast/enabled: false``: nothing leaves the machine unless an endpoint says so;
- ``connect/retry``: 100 ms first retry, at most 250 ms between retries (Zenoh's default
  backoff grows to several seconds), so a restarted router is rejoined within a second;
- ``connect/timeout_ms: -1`` and ``connect/exit_on_failure: false``: a client started
  before its router waits for it instead of failing;
- a peer without ``--zenoh-listen`` listens on port 0 of the local address it reaches its
  ``--zenoh-connect`` endpoints from (:func:`peer_listeners`), ``tcp/127.0.0.1:0`` without
  endpoints. Zenoh 1.9+ routers do not forward data between the peers attached to them
  (their peers form one region, assumed fully meshed; ``routing/peer/mode`` and
  ``peers_failover_brokering`` are gone): a router only introduces its peers to each other
  by gossip (``scouting/gossip``, on by default), and they then connect directly, to the
  locators they listen on. A loopback-only listener would make that fail across machines.

The embedded default (peer mode with no endpoints) is a rendezvous on
``tcp/127.0.0.1:7447``: the first process listens there, and later ones connect to it and
learn about each other by gossip. Everything stays on loopback.

Only authenticated Zenoh by default (:func:`check_authenticated`): every endpoint
``tls/`` with ``enable_mtls`` and a CA, in client mode (or a router with its access
control on), as the configs of :mod:`server.live.transport.zenoh_tls` are. Anything else (plain
tcp, peers) is a lab bench: refused unless ``--zenoh-insecure-lab-bench``
(``TALUS_ZENOH_INSECURE_LAB_BENCH=1``) says so, and even then only on loopback. Anyone who
reaches a plain Zenoh router can publish samples for, and command, any robot.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
from collections.abc import Sequence

#: Set to 1 to allow plain Zenoh on loopback (a lab bench; never with patients).
LAB_BENCH_ENV = "TALUS_ZENOH_INSECURE_LAB_BENCH"
LAB_BENCH_OPTION = "--zenoh-insecure-lab-bench"


class InsecureZenohError(ValueError):
    """A Zenoh config without mutual TLS where that is not allowed."""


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
                 *, config_file: str | None = None, retry: dict | None = None,
                 lab_bench: bool | None = None):
    """A ``zenoh.Config`` for ``mode`` with the given endpoints (see the module docstring);
    InsecureZenohError unless it is authenticated or a loopback lab bench (``lab_bench``,
    None: from ``TALUS_ZENOH_INSECURE_LAB_BENCH``)."""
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
        listen = peer_listeners(connect)   # Zenoh's default peer listener binds every interface
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/retry", json.dumps(retry or RETRY))
    config.insert_json5("connect/timeout_ms", json.dumps({m: -1 for m in MODES}))
    config.insert_json5("connect/exit_on_failure", json.dumps({m: False for m in MODES}))
    check_authenticated(config, lab_bench_from_env() if lab_bench is None else lab_bench)
    return config


def lab_bench_from_env() -> bool:
    return os.environ.get(LAB_BENCH_ENV, "").strip().lower() in ("1", "true", "yes")


def _get(config, key: str):
    raw = config.get_json(key)
    return json.loads(raw) if isinstance(raw, str) else raw


def _endpoints(config, key: str, mode: str) -> list[str]:
    got = _get(config, key) or []
    if isinstance(got, dict):
        got = got.get(mode, [])
    return [str(e) for e in got]


def _loopback(endpoint: str) -> bool:
    import ipaddress
    hp = _host_port(endpoint)
    if hp is None:
        return False
    host = hp[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_authenticated(config, lab_bench: bool = False) -> None:
    """Refuse ``config`` (InsecureZenohError) unless it is mutual TLS in client mode, or a
    router with access control, or (``lab_bench``) plain Zenoh on loopback only."""
    mode = _get(config, "mode") or "peer"
    endpoints = _endpoints(config, "connect/endpoints", mode) + \
        _endpoints(config, "listen/endpoints", mode)
    tls = _get(config, "transport/link/tls") or {}
    problems = []
    if not (tls.get("enable_mtls") is True and tls.get("root_ca_certificate")):
        problems.append("no mutual TLS (transport/link/tls enable_mtls and a CA)")
    plain = [e for e in endpoints if not e.startswith("tls/")]
    if plain:
        problems.append("endpoints that are not tls/: " + ", ".join(plain))
    if mode == "peer":
        problems.append("peer mode (peers talk directly, past the router's access control)")
    if mode == "router" and (_get(config, "access_control/enabled") is not True):
        problems.append("a router without access control")
    if not problems:
        return
    outside = [e for e in endpoints if not _loopback(e)]
    if not lab_bench or outside:
        why = "; ".join(problems)
        where = (f" and not on loopback ({', '.join(outside)})" if lab_bench else "")
        raise InsecureZenohError(
            f"unauthenticated Zenoh refused: {why}{where}. Use a config made with talus pki "
            f"(mutual TLS, client mode; docs/deployment.md), or, on a lab bench with no "
            f"patient, on loopback only, {LAB_BENCH_OPTION} ({LAB_BENCH_ENV}=1)")


def _host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of ``proto/host:port[?metadata][#config]``, or None."""
    address = endpoint.split("/", 1)[1].split("?", 1)[0].split("#", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def _source_address(host: str, port: int) -> str | None:
    """The local address the kernel would send from to reach ``host`` (no packet is sent)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except OSError:
        return None
    for family, kind, proto, _, sockaddr in infos:
        try:
            with socket.socket(family, kind, proto) as s:
                s.connect(sockaddr)
                return s.getsockname()[0]
        except OSError:
            continue
    return None


def peer_listeners(connect: Sequence[str] = ()) -> list[str]:
    """A peer's listeners: ``tcp/ADDR:0`` for each local address it reaches ``connect`` from.

    Peers that meet through a router (by gossip) then connect to each other on these; the
    router itself never carries data between two peers (module docstring). Loopback
    (``tcp/127.0.0.1:0``) when there are no endpoints or none has a route.
    """
    listen: list[str] = []
    for endpoint in connect:
        hp = _host_port(endpoint)
        source = _source_address(*hp) if hp else None
        if source is None:
            logging.getLogger("talus.zenoh").warning(
                "no route to %s: this peer listens on loopback only, so peers on other "
                "machines cannot connect to it (give --zenoh-listen, or use client mode)",
                endpoint)
            continue
        addr = f"[{source}]" if ":" in source else source
        if f"tcp/{addr}:0" not in listen:
            listen.append(f"tcp/{addr}:0")
    return listen or ["tcp/127.0.0.1:0"]


def endpoints_from_args(args: argparse.Namespace) -> tuple[str, list[str], list[str]]:
    """(mode, connect, listen) from ``_common.add_zenoh_options``'s options and env."""
    # with a config file and no --zenoh-mode the file's mode holds (client, in Talus's)
    mode = getattr(args, "zenoh_mode", None) or \
        (_file_mode(args.zenoh_config) if getattr(args, "zenoh_config", None) else "peer")
    connect = args.zenoh_connect if getattr(args, "zenoh_connect", None) else \
        list(getattr(args, "_zenoh_env_connect", []) or [])
    listen = args.zenoh_listen if getattr(args, "zenoh_listen", None) else \
        list(getattr(args, "_zenoh_env_listen", []) or [])
    return mode, list(connect), list(listen)


def _file_mode(path: str) -> str:
    import zenoh
    try:
        return _get(zenoh.Config.from_file(path), "mode") or "peer"
    except (zenoh.ZError, ValueError, OSError):
        return "peer"     # the open that follows says what is wrong with the file


def open_session(mode: str | None = "peer", connect: Sequence[str] = (),
                 listen: Sequence[str] = (), *, config_file: str | None = None,
                 lab_bench: bool | None = None):
    """Open a Zenoh session; peer mode without endpoints uses the loopback rendezvous.
    ``mode`` None: the config file's (client in Talus's), else peer."""
    import zenoh

    if mode is None:
        mode = _file_mode(config_file) if config_file else "peer"

    if mode == "peer" and not connect and not listen and not config_file:
        try:
            return zenoh.open(build_config(mode, listen=[DEFAULT_ENDPOINT],
                                           lab_bench=lab_bench))
        except zenoh.ZError:  # someone already holds the rendezvous: join it
            return zenoh.open(build_config(mode, connect=[DEFAULT_ENDPOINT],
                                           listen=["tcp/127.0.0.1:0"], lab_bench=lab_bench))
    if mode == "router" and not listen and not config_file:
        listen = [DEFAULT_ENDPOINT]
    return zenoh.open(build_config(mode, connect, listen, config_file=config_file,
                                   lab_bench=lab_bench))


def env_list(name: str) -> list[str]:
    """A comma-separated environment variable's entries (TALUS_ZENOH_CONNECT, ...)."""
    return [e.strip() for e in os.environ.get(name, "").split(",") if e.strip()]


def open_from_env(what: str):
    """The session an API process opens from TALUS_ZENOH_MODE/CONNECT/LISTEN/CONFIG, or None
    (logged, naming ``what`` goes without) where it would not be authenticated: no live feed
    or commands rather than unauthenticated ones (docs/deployment.md, section 3)."""
    try:
        return open_session(os.environ.get("TALUS_ZENOH_MODE") or None,
                            env_list("TALUS_ZENOH_CONNECT"), env_list("TALUS_ZENOH_LISTEN"),
                            config_file=os.environ.get("TALUS_ZENOH_CONFIG"))
    except InsecureZenohError as exc:
        logging.getLogger("talus.zenoh").error("no %s: %s", what, exc)
        return None


def open_from_args(args: argparse.Namespace):
    """Open the session a command's options describe; bad options are TalusInputError."""
    import zenoh

    from estimation.errors import TalusInputError

    mode, connect, listen = endpoints_from_args(args)
    try:
        return open_session(mode, connect, listen,
                            config_file=getattr(args, "zenoh_config", None),
                            lab_bench=getattr(args, "zenoh_insecure_lab_bench", None) or None)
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
    if getattr(args, "zenoh_config", None):
        parts.append(f"config={args.zenoh_config}")
    elif not connect and not listen:
        parts.append(f"rendezvous={DEFAULT_ENDPOINT}")
    return " ".join(parts)
