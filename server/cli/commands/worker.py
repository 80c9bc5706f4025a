"""``talus worker``: the 2 kHz estimation worker (samples in, estimates/alerts/status out)."""

from __future__ import annotations

import argparse
import os

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "worker", "estimate ankle torque live for every robot on talus/robots/*/samples",
        "talus worker --estimator kalman --profile p.json --data-dir data "
        "--zenoh-connect tcp/127.0.0.1:7447")
    p.add_argument("--estimator", default="kalman",
                   help="estimator for robots without a live session (default kalman)")
    p.add_argument("--profile", help="profile JSON for robots without a live session "
                                     "(default: the thesis's mock-up + Anklebot)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="estimator parameter override, repeatable")
    p.add_argument("--geometry", help="robot geometry JSON, to accept raw-actuator frames")
    p.add_argument("--database-url", default=os.environ.get("TALUS_DATABASE_URL"),
                   help="store URL instead of --data-dir (env TALUS_DATABASE_URL)")
    p.add_argument("--no-store", action="store_true",
                   help="do not record or follow live sessions, even with a data dir")
    p.add_argument("--stall-ms", type=float, default=150.0,
                   help="call a robot stalled after this long without samples (default 150)")
    p.add_argument("--status-period", type=float, default=1.0, metavar="S",
                   help="seconds between status messages (default 1)")
    p.add_argument("--shard", default=None, help=argparse.SUPPRESS)   # gone: see run()
    p.add_argument("--worker-id", default=None,
                   help="this worker's id in talus/workers/* (default HOST-PID); workers "
                        "share the robots by membership, see docs/deployment.md")
    p.add_argument("--poll", type=float, default=0.5, metavar="S",
                   help="seconds between live-session polls of the store (default 0.5)")
    p.add_argument("--online-id", action=argparse.BooleanOptionalAction, default=True,
                   help="track each robot's K and B during passive phases and publish them "
                        "in its status, stored per phase as identification events "
                        "(default on; docs/identification.md)")
    p.add_argument("--online-id-active", action=argparse.BooleanOptionalAction,
                   default=False,
                   help="also track K through active phases (held, with a widening band, "
                        "where the voluntary torque makes it unidentifiable; default off)")
    p.add_argument("--online-id-split", action=argparse.BooleanOptionalAction,
                   default=False,
                   help="split the estimate into passive and active parts with the tracked "
                        "K and its band instead of the profile's (default off: it did not "
                        "help on the simulator's ankle tests, docs/identification.md)")
    p.add_argument("--online-id-estimator", action=argparse.BooleanOptionalAction,
                   default=False,
                   help="retune each robot's estimator with the tracked I and B when the fit "
                        "is confident (se < 5 %%, >= 1 s of moving passive rows), and "
                        "with the friction and gravity the profile check observed where "
                        "the robot no longer fits its profile; an estimator_retune event "
                        "each time (default off: no gain from the "
                        "true profile on the simulator's ankle tests, "
                        "docs/identification.md)")
    p.add_argument("--conformal", action=argparse.BooleanOptionalAction, default=False,
                   help="recalibrate each robot's 95 %% interval online against its load "
                        "cell (tau_ext_nm) by adaptive conformal inference, only widening "
                        "it while held; robots without one are unchanged (default off; "
                        "docs/design.md)")
    p.add_argument("--known-robots-only", action="store_true",
                   help="keep state only for robots the store knows or --identities vouch "
                        "for: a made-up robot id costs nothing (talus serve sets it)")
    p.add_argument("--identities", default=None, metavar="DIR",
                   help="a talus pki folder whose robot identities are known robots")
    _common.add_data_dir(p)
    _common.add_live_options(p)
    from server.live.transport._runtime import add_cpu_option
    add_cpu_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from estimation.errors import TalusInputError
    from estimation.estimators import make_estimator, parse_param_overrides
    from server.live import wire
    from server.live.transport import _runtime, zenoh_config
    from server.live.worker import DEFAULT_PROFILE, run_worker

    _runtime.setup_logging()
    log = logging.getLogger("talus.worker")
    from estimation.profile import Profile
    profile = _common.read_profile(args.profile) if args.profile else \
        Profile.from_dict(DEFAULT_PROFILE)
    params = parse_param_overrides(args.param, args.estimator)
    make_estimator(args.estimator, profile, params=params or None)  # refuse bad names early
    geometry = None
    if args.geometry:
        try:
            geometry = wire.RobotGeometry.from_json(Path(args.geometry).read_text())
        except (OSError, ValueError) as exc:
            raise TalusInputError(f"geometry {args.geometry!r}: {exc}") from None
    store = None
    if not args.no_store and (args.data_dir or args.database_url):
        from sessions.store import open_store
        store = open_store(data_dir=args.data_dir, database_url=args.database_url)
    if args.shard:
        raise TalusInputError("--shard is gone: start identical workers, they share the "
                              "robots by membership on Zenoh (docs/deployment.md)")
    try:
        args.cpu = _runtime.check_cpu_option(args.cpu)
    except ValueError as exc:
        raise TalusInputError(str(exc)) from None
    if args.stall_ms <= 0 or args.status_period <= 0 or args.poll <= 0:
        raise TalusInputError("--stall-ms, --status-period and --poll must be > 0")
    admit = None
    if args.known_robots_only:
        if store is None and not args.identities:
            raise TalusInputError("--known-robots-only needs a store or --identities")
        from server.live.roster import Roster
        admit = Roster(store, args.identities)
    stop, session = _runtime.start(args)
    log.info("zenoh %s; estimator %s; store %s", zenoh_config.describe(args), args.estimator,
             "on" if store is not None else "off")
    try:
        worker = run_worker(
            session, stop=stop, estimator=args.estimator, profile=profile, params=params,
            store=store, geometry=geometry, stall_s=args.stall_ms / 1e3,
            status_period_s=args.status_period, poll_s=args.poll, worker_id=args.worker_id,
            online_id=args.online_id, online_id_active=args.online_id_active,
            online_id_split=args.online_id_split,
            online_id_estimator=args.online_id_estimator, conformal=args.conformal,
            admit=admit,
            ready=lambda: _runtime.ready(f"talus worker: ready ({zenoh_config.describe(args)})"))
        log.info("stopped: %d robots, %d frames rejected", len(worker.robots),
                 worker.rejected_total)
    finally:
        session.close()
        if store is not None:
            store.close()
    return 0
