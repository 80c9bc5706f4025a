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


def add_cpu_option(parser) -> None:
    parser.add_argument(
        "--cpu", default="auto", metavar="N|auto|none",
        help="pin the process, Zenoh's threads with it, to one CPU: auto (default) the least "
             "busy one of those allowed (none with a single CPU), N that CPU, none the "
             "scheduler's choice (docs/deployment.md)")


#: How long ``--cpu auto`` watches the CPUs before it picks one, s.
CPU_SAMPLE_S = 0.05


def _busy_ticks() -> dict[int, int]:
    """Per CPU, the ticks spent neither idle nor waiting for I/O (``/proc/stat``)."""
    out = {}
    with open("/proc/stat") as f:
        for line in f:
            name, *fields = line.split()
            if name.startswith("cpu") and name != "cpu":
                t = [int(x) for x in fields]
                out[int(name[3:])] = sum(t) - t[3] - (t[4] if len(t) > 4 else 0)
    return out


def pick_cpu(allowed: set[int], busy: dict[int, int], tie: int) -> int:
    """The least busy CPU of ``allowed`` (``busy``: ticks over the sample); among equally
    busy ones the ``tie``-th (a process's own number, so workers started together spread)."""
    least = min(busy.get(c, 0) for c in allowed)
    calm = sorted(c for c in allowed if busy.get(c, 0) <= least + 1)
    return calm[tie % len(calm)]


def check_cpu_option(choice: str) -> str:
    """``--cpu`` as given, or ValueError naming what is wrong with it."""
    value = str(choice).strip().lower()
    if value in ("auto", "none"):
        return value
    try:
        cpu = int(value)
    except ValueError:
        raise ValueError(f"--cpu {choice!r}: give a CPU number, auto or none") from None
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else {cpu}
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu}: this process may run on CPUs {sorted(allowed)} only")
    return value


def pin_cpu(choice: str) -> int | None:
    """``--cpu``: the CPU this process and every thread it starts from now on run on, or
    None (left to the scheduler). Call before opening the Zenoh session: its threads are
    made then and keep the mask. A worker's frame then stays in one core's caches from
    Zenoh's receive to its publish, with no wake-up across cores; on the 2-core development
    VM that took a quarter of its CPU per frame (docs/deployment.md)."""
    choice = str(choice or "none").strip().lower()
    if choice == "none" or not hasattr(os, "sched_setaffinity"):
        return None
    log = logging.getLogger("talus")
    try:
        allowed = os.sched_getaffinity(0)
        if choice == "auto":
            if len(allowed) < 2:
                return None
            before = _busy_ticks()
            time.sleep(CPU_SAMPLE_S)
            after = _busy_ticks()
            cpu = pick_cpu(allowed, {c: after[c] - before.get(c, 0) for c in after},
                           os.getpid())
        else:
            cpu = int(choice)
            if cpu not in allowed:
                raise ValueError(f"CPU {cpu} is not one of {sorted(allowed)}")
        for tid in os.listdir("/proc/self/task"):     # the threads already running too
            os.sched_setaffinity(int(tid), {cpu})
    except (OSError, ValueError) as exc:
        log.warning("--cpu %s: not pinned (%s)", choice, exc)
        return None
    log.info("pinned to CPU %d", cpu)
    return cpu


def ready(message: str) -> None:
    """One line on stdout when the component is up (scripts and tests wait for it)."""
    print(message, flush=True)


def start(args) -> tuple[threading.Event, Any]:
    """A live command's start: the stop event (:func:`stop_event`), ``--cpu``
    (:func:`pin_cpu`, for the commands that have it), ``--realtime``
    (:func:`set_realtime`, before the session's threads start), then the Zenoh session
    of its options (:func:`server.live.transport.zenoh_config.open_from_args`); returns both."""
    from server.live.transport import zenoh_config

    stop = stop_event()
    pin_cpu(getattr(args, "cpu", "none"))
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
