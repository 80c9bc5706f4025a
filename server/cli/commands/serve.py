"""``talus serve``: the REST API (and dashboard) with uvicorn, on 127.0.0.1 unless told.

::

    TALUS_SECRET_KEY=... talus serve --data-dir data --port 8000
    talus serve --data-dir data --init-secret        # make DATA/secret.key (0600) once
    talus serve --simulate --data-dir data           # the whole stack with a simulated robot

No secret, no start: ``TALUS_SECRET_KEY`` or a ``secret.key`` made on purpose with
``--init-secret``. No users, no default account: on a store without users ``serve``
asks for a first admin password on a terminal (or takes ``TALUS_ADMIN_PASSWORD``), or
tells you to run ``talus user add``.
"""

from __future__ import annotations

import os
import sys

from server.cli.commands import _common

EXAMPLE = "TALUS_SECRET_KEY=$(cat key) talus serve --data-dir data --host 127.0.0.1 --port 8000"


def register(sub) -> None:
    p = _common.add_parser(sub, "serve", "serve the REST API and dashboard (uvicorn)", EXAMPLE)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    _common.add_data_dir(p)
    p.add_argument("--database-url", default=os.environ.get("TALUS_DATABASE_URL"),
                   help="PostgreSQL URL instead of the data folder (env TALUS_DATABASE_URL)")
    p.add_argument("--init-secret", action="store_true",
                   help="create DATA_DIR/secret.key (mode 0600) if missing and use it")
    p.add_argument("--forwarded-allow-ips", default=os.environ.get("TALUS_FORWARDED_ALLOW_IPS"),
                   metavar="IPS",
                   help="comma-separated addresses/networks of the reverse proxies whose "
                        "X-Forwarded-For/-Proto are believed ('*': any); default none: the "
                        "peer address is the client's (env TALUS_FORWARDED_ALLOW_IPS)")
    p.add_argument("--simulate", action="store_true",
                   help="the whole stack on this machine with a simulated robot")
    p.add_argument("--simulate-protocol", default=None, metavar="NAME",
                   help="protocol the simulated robot runs (see talus simulate --list)")
    p.add_argument("--robots", type=int, default=1, metavar="N",
                   help="with --simulate: N simulated robots sim-1..sim-N (default 1), each "
                        "with its own simulated subject (SIM-01..)")
    p.add_argument("--simulate-friction-scale", type=float, default=0.1, metavar="X",
                   help="the simulated robot's friction as a fraction of the thesis's "
                        "(default 0.1; 1 is the thesis's static 3.88 N m)")
    p.add_argument("--identities", default=None, metavar="DIR",
                   help="a talus pki folder (or a folder with a copy of its identities.json): "
                        "its robots are known robots besides the store's")
    _common.add_zenoh_options(p)
    from server.live.transport.zenoh_config import add_config_file_option
    add_config_file_option(p)
    p.set_defaults(func=run)


def _first_admin(store) -> None:
    if store.user_count():
        return
    from server.auth.security import hash_password
    from server.cli.commands.user import read_password
    password = os.environ.get("TALUS_ADMIN_PASSWORD")
    if password is None and sys.stdin.isatty():
        print("talus serve: the store has no users; choose a password for the first "
              "account, 'admin'", file=sys.stderr)
        password = read_password("admin password: ")
    if password is None:
        print("talus serve: the store has no users yet: add one with\n"
              "  talus user add --username NAME --role admin --data-dir DIR", file=sys.stderr)
        return
    from server.auth.passwords import PasswordPolicyError, check_password
    try:
        check_password(password, "admin")
    except PasswordPolicyError as exc:
        raise SystemExit(f"talus serve: the admin password: {exc}") from None
    store.create_user("admin", hash_password(password), "admin")
    print("talus serve: created the admin account 'admin'", file=sys.stderr)


def run(args) -> int:
    from server.settings import SettingsError, init_secret, load_settings

    if args.simulate:
        try:
            from server.cli import stack
        except ModuleNotFoundError as exc:
            if exc.name != "server.cli.stack":
                raise
            print("talus serve: --simulate needs server/cli/stack.py (the full stack), which "
                  "is not in this install; run talus serve without --simulate",
                  file=sys.stderr)
            return 2
        return int(stack.run(args) or 0)

    # the live hub and the command client open their sessions from the environment
    if args.zenoh_config:
        os.environ["TALUS_ZENOH_CONFIG"] = args.zenoh_config
    if args.zenoh_insecure_lab_bench:
        os.environ["TALUS_ZENOH_INSECURE_LAB_BENCH"] = "1"
    if args.data_dir and not args.database_url:
        # a folder it cannot write in, said at once and in words, not as SQLite's "unable
        # to open database file" (or a missing secret) further on
        from sessions.db import private_dir
        private_dir(args.data_dir)
    if args.init_secret:
        if not args.data_dir:
            print("talus serve: --init-secret needs --data-dir", file=sys.stderr)
            return 2
        path = init_secret(args.data_dir)
        print(f"talus serve: using the secret in {path}", file=sys.stderr)
    try:
        settings = load_settings(data_dir=args.data_dir, database_url=args.database_url,
                                 forwarded_allow_ips=args.forwarded_allow_ips)
    except SettingsError as exc:
        print(f"talus serve: {exc}", file=sys.stderr)
        return 2

    import uvicorn

    from server.app import create_app
    from sessions.errors import StoreError
    from sessions.store import open_store
    try:
        store = open_store(data_dir=settings.data_dir, database_url=settings.database_url)
    except StoreError as exc:
        print(f"talus serve: {exc}", file=sys.stderr)
        return 2
    _first_admin(store)
    app = create_app(settings, store=store)
    from server.live.roster import Roster
    # per-robot state only for the robots the store knows or an identity vouches for
    app.state.talus_robot_roster = Roster(store, args.identities)
    print(f"talus serve: http://{args.host}:{args.port}/ (API docs at /docs)", file=sys.stderr)
    # uvicorn would believe X-Forwarded-For from 127.0.0.1 by default: never; the app
    # reads proxy headers only from --forwarded-allow-ips (server/app.py)
    watch = _start_watch(args, store)
    # slow clients: header and body deadlines, a connection cap (server.http.timeouts)
    from server.cli import listening  # where it listens, for talus health
    from server.http.timeouts import uvicorn_options
    server = listening.make_server(
        uvicorn.Config(app, host=args.host, port=args.port, log_level="info",
                       proxy_headers=False, forwarded_allow_ips="",
                       **uvicorn_options(settings)), settings.data_dir)
    # uvicorn raises a SIGTERM again once it has shut down; with the default handler that
    # ends the process before the record is removed and the store closed
    import signal
    signal.signal(signal.SIGTERM, lambda *_: setattr(server, "should_exit", True))
    try:
        server.run()
    finally:
        server.forget()
    if watch is not None:
        watch[0].stop()
        watch[1].close()
        watch[2].close()
    store.close()
    return 0 if server.started else 1


def _start_watch(args, store):
    """The API process's part in leaving no session live without a worker: mark
    ``interrupted`` a live session whose robot no worker estimates (server/live/failover/watch.py),
    on the --zenoh-* network."""
    try:
        from server.live.failover.membership import Membership
        from server.live.failover.watch import EstimationWatch
        from server.live.transport import zenoh_config
        session = zenoh_config.open_from_args(args)
        members = Membership().attach(session)
        watch = EstimationWatch(store, members).attach(session).start()
    except Exception as exc:  # noqa: BLE001 - the API serves without it
        print(f"talus serve: no estimation watch ({exc!r})", file=sys.stderr)
        return None
    return watch, members, session
