"""``talus pki``: the private CA of the Zenoh plane, its identities and the router's rules.

::

    talus pki init --dir /etc/talus/pki
    talus pki issue --dir /etc/talus/pki --router --host zenoh.clinic.lan
    talus pki issue --dir /etc/talus/pki --robot robot-1
    talus pki issue --dir /etc/talus/pki --worker            # --name N for more than one
    talus pki issue --dir /etc/talus/pki --api
    talus pki router-config --dir /etc/talus/pki --listen tls/0.0.0.0:7447 -o router.json5
    talus pki client-config --dir /etc/talus/pki --robot robot-1 \\
        --connect tls/zenoh.clinic.lan:7447 -o robot-1.json5

After issuing a new identity, write the router's config again and restart the router:
the rules are generated from the folder's identities (:mod:`server.live.transport.acl`).
"""

from __future__ import annotations

import argparse
import sys

from server.cli.commands import _common


def _who(p: argparse.ArgumentParser, required: bool) -> None:
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--robot", metavar="ID", help="a robot (CN robot:ID)")
    g.add_argument("--bridge", metavar="ID", help="the bridge of robot ID's driver "
                                                  "(CN bridge:ID, the robot's rights)")
    g.add_argument("--worker", action="store_true", help="an estimation worker")
    g.add_argument("--api", action="store_true", help="the API server (talus serve)")
    g.add_argument("--router", action="store_true", help="the Zenoh router")
    p.add_argument("--name", default=None,
                   help="the worker, API or router's name (default worker, api, router)")


def register(sub) -> None:
    p = _common.add_parser(sub, "pki", "the Zenoh plane's private CA, identities and rules",
                           "talus pki init --dir pki && talus pki issue --dir pki --robot r1")
    ps = p.add_subparsers(dest="pki_command", metavar="ACTION", required=True)
    for name, text in (("init", "make the CA (kept if it exists)"),
                       ("issue", "a key (mode 0600) and certificate for an identity"),
                       ("list", "the identities issued"),
                       ("router-config", "the router's Zenoh config with the rules"),
                       ("client-config", "an identity's Zenoh client config")):
        q = ps.add_parser(name, help=text, description=text)
        q.add_argument("--dir", default="pki", help="the CA's folder (default ./pki)")
        if name == "issue":
            _who(q, True)
            q.add_argument("--host", action="append", default=[],
                           help="a name or address the certificate names too, repeatable "
                                "(the router's: the name clients connect to)")
        if name == "client-config":
            _who(q, True)
            q.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                           help="the router's tls/ endpoint, repeatable")
        if name == "router-config":
            q.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                           help="tls/ endpoint to listen on, repeatable")
            q.add_argument("--name", default=None, help="the router identity's name")
        if name.endswith("-config"):
            q.add_argument("-o", "--output", default=None, help="file (default: stdout)")
    p.set_defaults(func=run)


def _kind(args) -> tuple[str, str | None]:
    for kind in ("robot", "bridge"):
        if getattr(args, kind, None):
            return kind, getattr(args, kind)
    for kind in ("worker", "api", "router"):
        if getattr(args, kind, False):
            return kind, args.name
    raise SystemExit("talus pki: say whose identity (--robot, --bridge, --worker, --api, "
                     "--router)")


def run(args: argparse.Namespace) -> int:
    import json

    from server.live.transport import pki, zenoh_tls

    cmd = args.pki_command
    if cmd == "init":
        d = pki.init(args.dir)
        print(f"talus pki: CA in {d} (ca.pem; ca.key mode 0600: keep it off the network)")
        return 0
    if cmd == "issue":
        kind, name = _kind(args)
        ident = pki.issue(args.dir, kind, name, tuple(args.host))
        print(f"talus pki: {ident.cn}: {ident.cert}, {ident.key} (mode 0600); write the "
              "router's config again (talus pki router-config) and restart the router")
        return 0
    if cmd == "list":
        for ident in pki.identities(args.dir):
            print(f"{ident.cn}\t{ident.cert}\t{ident.key}")
        return 0
    if cmd == "router-config":
        ident = pki.find(args.dir, "router", args.name)
        config = zenoh_tls.router_config(args.dir, args.listen, ident)
    else:
        kind, name = _kind(args)
        config = zenoh_tls.client_config(args.dir, pki.find(args.dir, kind, name),
                                         args.connect)
    if args.output:
        zenoh_tls.write(args.output, config)
        print(f"talus pki: wrote {args.output}")
    else:
        sys.stdout.write(json.dumps(config, indent=2) + "\n")
    return 0
