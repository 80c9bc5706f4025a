"""Process plumbing shared by the live commands: logging and stop signals."""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading


def setup_logging(verbose: bool = False) -> None:
    level = logging.DEBUG if verbose else getattr(
        logging, os.environ.get("TALUS_LOG_LEVEL", "INFO").upper(), logging.INFO)
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (so the command can close its session cleanly)."""
    stop = threading.Event()

    def handler(signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def ready(message: str) -> None:
    """One line on stdout when the component is up (scripts and tests wait for it)."""
    print(message, flush=True)
