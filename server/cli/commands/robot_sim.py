"""``talus robot-sim``: publish the simulated Anklebot in real time at 2 kHz on Zenoh.

Besides the samples, the robot publishes its controller state on
``talus/robots/{id}/controller`` and takes commands on the queryable
``talus/robots/{id}/command`` (docs/protocol.md; :mod:`server.live.robot.robot_control`).
Without ``--loop`` the robot keeps running after its protocol, in the last phase's mode
and gains, until stopped (or ``--max-samples``)."""

from __future__ import annotations

import argparse

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "robot-sim", "publish a simulated robot's samples in real time (2 kHz)",
        "talus robot-sim --robot-id robot-1 --protocol mockup-test2 --samples-per-frame 20 --loop")
    p.add_argument("--robot-id", required=True, help="robot id, [A-Za-z0-9_-]{1,64}")
    p.add_argument("--protocol", default="mockup-test2",
                   help="simulator protocol (see talus simulate --list; default mockup-test2)")
    p.add_argument("--subject", default=None, help="subject preset for ankle protocols")
    p.add_argument("--samples-per-frame", type=int, default=20, metavar="N",
                   help="samples per Zenoh frame, 1..1000 (default 20: 100 frames/s)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument("--loop", action="store_true",
                   help="start the protocol over when it ends (default: keep the last "
                        "phase's mode and gains, and run on)")
    p.add_argument("--no-commands", action="store_true",
                   help="publish the controller state but take no commands")
    p.add_argument("--no-friction", action="store_true", help="frictionless actuator")
    p.add_argument("--friction-scale", type=float, default=1.0, metavar="X",
                   help="scale the thesis friction by X (default 1)")
    p.add_argument("--max-samples", type=int, default=None, metavar="N",
                   help="stop after N samples")
    p.add_argument("--first-seq", type=int, default=0, help="seq of the first sample")
    p.add_argument("--cache-s", type=float, default=30.0, metavar="S",
                   help="keep the last S seconds of frames for subscribers that missed them "
                        "(a router outage), 0 for a plain publisher (default 30)")
    _common.add_live_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging

    from estimation.errors import TalusInputError
    from server.live import wire
    from server.live.robot.robot_control import ControllerEndpoint, SimController
    from server.live.robot.robot_sim import RobotPublisher, SimSource, publish_paced
    from server.live.transport import _runtime, zenoh_config

    _runtime.setup_logging()
    log = logging.getLogger("talus.robot-sim")
    try:
        wire.check_robot_id(args.robot_id)
    except wire.FrameError as exc:
        raise TalusInputError(str(exc)) from None
    if not 1 <= args.samples_per_frame <= wire.MAX_COUNT:
        raise TalusInputError(f"--samples-per-frame must be in 1..{wire.MAX_COUNT}")
    if not (args.cache_s >= 0.0):
        raise TalusInputError(f"--cache-s must be >= 0, got {args.cache_s}")
    if not (args.friction_scale >= 0.0):
        raise TalusInputError(f"--friction-scale must be >= 0, got {args.friction_scale}")
    source = SimController(SimSource(args.protocol, subject=args.subject, seed=args.seed,
                                     loop=args.loop, friction=not args.no_friction,
                                     friction_scale=args.friction_scale),
                           seq_offset=args.first_seq)
    source.prime()
    import gc
    gc.freeze()   # no full collection of the simulator's objects mid-stream (a late frame)
    stop, session = _runtime.start(args)
    try:
        pub = RobotPublisher(session, args.robot_id, cache_s=args.cache_s,
                             samples_per_frame=args.samples_per_frame)
        control = ControllerEndpoint(session, args.robot_id, source,
                                     accepts_commands=not args.no_commands)
        _runtime.ready(f"talus robot-sim: publishing {wire.key(wire.SAMPLES_KEY, args.robot_id)}"
                       f" ({zenoh_config.describe(args)})")
        stats = publish_paced(pub, source, samples_per_frame=args.samples_per_frame,
                              max_samples=args.max_samples, stop=stop, first_seq=args.first_seq,
                              on_frame=control.on_frame)
        log.info("published %d samples in %d frames over %.1f s (%d late frames, "
                 "max %.2f ms late)", stats["samples"], stats["frames"], stats["elapsed_s"],
                 stats["late_frames"], stats["max_late_s"] * 1e3)
        control.close()
        pub.close()
    finally:
        session.close()
    return 0
