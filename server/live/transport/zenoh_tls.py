"""Zenoh configs for mutual TLS with Talus's CA: the router's (with the generated access
control) and each client's, as JSON5 files a component loads with ``--zenoh-config``.

The router listens on ``tls/`` only (``transport/link/protocols: ["tls"]``) with
``enable_mtls``: a client without a certificate of the CA does not get past the
handshake, and one with a certificate is held by :mod:`server.live.transport.acl` to what its CN
may do. Clients connect in client mode, so everything they send passes the router's
checks (peers would meet by gossip and talk directly). Zenoh checks the router's name
against its certificate: connect to ``tls/localhost:PORT`` on one machine, or to a name
given to ``talus pki issue --router --host NAME``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from server.live.transport import acl, pki


def _tls(folder: Path, ident: pki.Identity, *, listen: bool) -> dict:
    tls = {"root_ca_certificate": str(folder / "ca.pem"),
           "connect_certificate": str(folder / ident.cert),
           "connect_private_key": str(folder / ident.key),
           "enable_mtls": True}
    if listen:
        tls["listen_certificate"] = str(folder / ident.cert)
        tls["listen_private_key"] = str(folder / ident.key)
    return tls


def router_config(folder: str | os.PathLike, listen: Sequence[str],
                  ident: pki.Identity | None = None) -> dict:
    """The router's config: ``listen`` (tls/ endpoints), mTLS, the generated rules."""
    d = Path(folder).resolve()
    ident = ident or pki.find(d, "router")
    for ep in listen:
        if not ep.startswith("tls/"):
            raise pki.PkiError(f"the router listens on tls/ endpoints only, got {ep!r}")
    return {"mode": "router",
            "listen": {"endpoints": list(listen)},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": _tls(d, ident, listen=True)}},
            "access_control": acl.access_control(pki.identities(d))}


def client_config(folder: str | os.PathLike, ident: pki.Identity,
                  connect: Sequence[str]) -> dict:
    """A client's config: its certificate, the CA, the router's ``connect`` endpoints."""
    d = Path(folder).resolve()
    return {"mode": "client",
            "connect": {"endpoints": list(connect)},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": _tls(d, ident, listen=False)}}}


def write(path: str | os.PathLike, config: dict) -> Path:
    """Write ``config`` as a JSON5 file (JSON is JSON5) for ``--zenoh-config``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(config, indent=2) + "\n")
    return p


def local_plane(folder: str | os.PathLike, robots: Sequence[str], port: int,
                configs: str | os.PathLike) -> dict:
    """One machine's plane (``talus serve``): the CA in ``folder`` (made once), a router,
    a worker and each robot in ``robots`` issued (kept once issued), and their configs
    written afresh to ``configs`` for a router on ``tls/127.0.0.1:port``, since the port
    changes at each start and the rules follow the identities.

    Returns ``{"endpoint", "router", "worker", "robots": {id: path}}`` (config paths).
    """
    d = pki.init(folder)
    router = pki.issue(d, "router")
    worker = pki.issue(d, "worker")
    robot_ids = {rid: pki.issue(d, "robot", rid) for rid in robots}
    endpoint = f"tls/127.0.0.1:{int(port)}"
    out = Path(configs)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    return {"endpoint": endpoint,
            "router": write(out / "router.json5", router_config(d, [endpoint], router)),
            "worker": write(out / "worker.json5", client_config(d, worker, [endpoint])),
            "robots": {rid: write(out / f"robot-{rid}.json5",
                                  client_config(d, ident, [endpoint]))
                       for rid, ident in robot_ids.items()}}
