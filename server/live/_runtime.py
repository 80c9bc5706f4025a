"""Process plumbing shared by the live commands: logging, stop signals, the Zenoh session."""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from typing import Any


def setup_logging(verbose: bool = False) -> None:
    level = logging.DEBUG if verbose else getattr(
        logging, os.environ.get("TALUS_LOG_LEVEL", "INFO").upper(), logging.INFO)
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)   # no migration chatter on start


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (so the command can close its session cleanly)."""
    stop = threading.Event()

    def handler(signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def add_realtime_option(parser) -> None:
    parser.add_argument("--realtime", action="store_true",
                        help="run with SCHED_FIFO priority 20 (Linux; needs CAP_SYS_NICE)")


def set_realtime(enabled: bool, priority: int = 20) -> bool:
    """SCHED_FIFO for this process and the threads it starts from now on (Zenoh's too).

    Call before opening the Zenoh session. The kernel's RT throttling (95 % by default)
    keeps a runaway loop from locking the machine. Returns whether it took effect.
    """
    if not enabled:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        logging.getLogger("talus").warning("--realtime: cannot set SCHED_FIFO (%s)", exc)
        return False
    return True


def ready(message: str) -> None:
    """One line on stdout when the component is up (scripts and tests wait for it)."""
    print(message, flush=True)


def start(args) -> tuple[threading.Event, Any]:
    """A live command's start: the stop event (:func:`stop_event`), ``--realtime``
    (:func:`set_realtime`, before the session's threads start), then the Zenoh session
    of its options (:func:`server.live.zenoh_config.open_from_args`); returns both."""
    from server.live import zenoh_config

    stop = stop_event()
    set_realtime(args.realtime)
    return stop, zenoh_config.open_from_args(args)


class RateLimitedLog:
    """At most one line per key every ``period_s``, saying how many were left out."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0):
        self.logger = logger
        self.period_s = period_s
        self._last: dict[Any, float] = {}
        self._suppressed: Counter = Counter()

    def warning(self, key: Any, msg: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.period_s:
            self._suppressed[key] += 1
            return
        more = self._suppressed.pop(key, 0)
        self._last[key] = now
        self.logger.warning(msg + (f" (+{more} similar)" if more else ""), *args)
