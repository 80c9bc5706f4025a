"""``talus robot-bridge``: republish a hardware driver's raw frames (UDP or stdin) on Zenoh."""

from __future__ import annotations

import argparse

from server.cli.commands import _common


def register(sub) -> None:
    p = _common.add_parser(
        sub, "robot-bridge",
        "read v1 sample / raw-actuator frames from UDP or stdin and publish them for a robot",
        "talus robot-bridge --robot-id robot-1 --udp 127.0.0.1:9870 --geometry anklebot.json")
    p.add_argument("--robot-id", required=True, help="robot id, [A-Za-z0-9_-]{1,64}")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--udp", metavar="HOST:PORT",
                     help="receive one frame per UDP datagram here (e.g. 127.0.0.1:9870)")
    src.add_argument("--stdin", action="store_true", help="read frames back to back from stdin")
    p.add_argument("--geometry",
                   help="robot geometry JSON (x_length_m, ...) to accept raw-actuator frames")
    p.add_argument("--cache-s", type=float, default=30.0, metavar="S",
                   help="keep the last S seconds of frames for subscribers that missed them "
                        "(a router outage), 0 for a plain publisher (default 30)")
    _common.add_live_options(p, realtime=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging
    import socket
    import sys
    import threading
    from collections import Counter
    from pathlib import Path

    from estimation.errors import TalusInputError
    from server.live import wire
    from server.live.robot.bridge import Bridge, parse_host_port, stream_frames, udp_frames
    from server.live.robot.robot_sim import RobotPublisher
    from server.live.transport import _runtime, zenoh_config

    _runtime.setup_logging()
    log = logging.getLogger("talus.bridge")
    try:
        wire.check_robot_id(args.robot_id)
        geometry = (wire.RobotGeometry.from_json(Path(args.geometry).read_text())
                    if args.geometry else None)
        addr = parse_host_port(args.udp) if args.udp else None
        if not (args.cache_s >= 0.0):
            raise ValueError(f"--cache-s must be >= 0, got {args.cache_s}")
    except (OSError, ValueError) as exc:
        raise TalusInputError(str(exc)) from None
    stop = _runtime.stop_event()
    sock = None
    if addr is not None:
        sock = socket.socket(socket.AF_INET6 if ":" in addr[0] else socket.AF_INET,
                             socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            sock.bind(addr)
        except OSError as exc:
            raise TalusInputError(f"cannot bind UDP {args.udp}: {exc.strerror}") from None
    session = zenoh_config.open_from_args(args)
    stream_counts: Counter = Counter()
    try:
        publisher = RobotPublisher(session, args.robot_id, cache_s=args.cache_s)
        from server.live.robot.controller import CONTROLLER_KEY
        controller_pub = session.declare_publisher(CONTROLLER_KEY.format(robot_id=args.robot_id))
        bridge = Bridge(publisher, args.robot_id, geometry, controller_publisher=controller_pub)

        def repeat() -> None:             # the controller state once a second
            while not stop.wait(0.25):
                bridge.tick()
        threading.Thread(target=repeat, daemon=True, name="talus-bridge-repeat").start()
        if sock is not None:
            frames = udp_frames(sock, stop)
            where = f"udp {sock.getsockname()[0]}:{sock.getsockname()[1]}"
        else:
            frames = stream_frames(sys.stdin.buffer, stream_counts)
            where = "stdin"
            threading.Thread(target=lambda: (stop.wait(), sys.stdin.close()),
                             daemon=True).start()
        _runtime.ready(f"talus robot-bridge: {where} -> "
                       f"{wire.key(wire.SAMPLES_KEY, args.robot_id)} "
                       f"({zenoh_config.describe(args)})")
        try:
            for payload in frames:
                bridge.handle(payload)
                if stop.is_set():
                    break
        except (ValueError, OSError):
            if not stop.is_set():
                raise
        stats = bridge.stats()
        stats["rejected"].update(stream_counts)
        log.info("bridge done: %s", stats)
        print(f"talus robot-bridge: done {stats}", flush=True)
        publisher.close()
        controller_pub.undeclare()
    finally:
        session.close()
        if sock is not None:
            sock.close()
    return 0
