"""Helpers for the live-pipeline tests: components in their own processes, a Zenoh probe.

Everything is on loopback, with a free TCP port per test and multicast scouting off. Tests
wait on events (a line on a component's stdout, a message on a key), never on fixed sleeps.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


class FakeTransport:
    """A worker's transport that keeps what each publisher was given (``sent[key]``), for
    tests that drive a :class:`server.live.worker.Worker` without Zenoh."""

    def __init__(self):
        self.sent: dict[str, list[bytes]] = {}

    def publisher(self, key, priority="data"):
        sent = self.sent.setdefault(key, [])

        class Pub:
            def put(self, payload):
                sent.append(payload)
        return Pub()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Component:
    """``python -m server.cli ARGS`` in its own process; stdout lines are kept."""

    def __init__(self, *args: str, env: dict | None = None, stdin: bool = False):
        self.args = args
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        for name in ("TALUS_DATA_DIR", "TALUS_DATABASE_URL", "TALUS_ZENOH_MODE",
                     "TALUS_ZENOH_CONNECT", "TALUS_ZENOH_LISTEN", "TALUS_ZENOH_CONFIG"):
            full_env.pop(name, None)
        self.proc = subprocess.Popen([sys.executable, "-m", "server.cli", *args], cwd=ROOT,
                                     stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=full_env)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._eof = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._eof = True
            self._cond.notify_all()

    def wait_for(self, pattern: str, timeout: float = 30.0, start: int = 0) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines[start:]:
                    if rx.search(line):
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or self._eof:
                    raise AssertionError(f"{self.args[0]}: no line matching {pattern!r}; "
                                         f"output:\n" + "\n".join(self.lines[-40:]))
                self._cond.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class Probe:
    """A Zenoh session in the test process collecting messages per key, with waits."""

    def __init__(self, mode: str, connect=(), listen=()):
        from server.live.transport.zenoh_config import open_session
        self.session = open_session(mode, list(connect), list(listen))
        self.messages: dict[str, list[tuple[float, bytes]]] = defaultdict(list)
        self._cond = threading.Condition()
        self._subs = []

    def subscribe(self, key: str) -> None:
        def on(sample) -> None:
            with self._cond:
                self.messages[str(sample.key_expr)].append((time.monotonic(),
                                                            sample.payload.to_bytes()))
                self._cond.notify_all()
        self._subs.append(self.session.declare_subscriber(key, on))

    def wait(self, predicate, timeout: float = 20.0, what: str = "condition"):
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                result = predicate(self.messages)
                if result:
                    return result
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what}")
                self._cond.wait(min(left, 0.1))

    def close(self) -> None:
        self.session.close()


def statuses(messages, robot_id: str) -> list[dict]:
    from server.live.wire import decode_json
    return [decode_json(p) for _, p in messages.get(f"talus/robots/{robot_id}/status", [])]


def last_status(messages, robot_id: str) -> dict | None:
    s = statuses(messages, robot_id)
    return s[-1] if s else None


def wait_until(predicate, timeout: float = 15.0, what: str = "condition", poll_s: float = 0.05):
    """Poll ``predicate`` until it returns something true (returned) or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if result:
            return result
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll_s)


def estimates(messages, robot_id: str):
    from server.live.wire import decode_estimates
    return [decode_estimates(p) for _, p in messages.get(f"talus/robots/{robot_id}/estimates",
                                                         [])]


def received_samples(messages, robot_id: str) -> int:
    return sum(f.count for f in estimates(messages, robot_id))


@pytest.fixture
def components():
    started: list[Component] = []

    def start(*args: str, **kw) -> Component:
        c = Component(*args, **kw)
        started.append(c)
        return c

    yield start
    for c in reversed(started):
        c.stop()


@pytest.fixture
def probes():
    made: list[Probe] = []

    def make(*args, **kw) -> Probe:
        p = Probe(*args, **kw)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def command(probe, robot_id: str, payload: bytes) -> dict:
    """A robot's answer to a command (``talus/robots/{id}/command`` query), as JSON."""
    for reply in probe.session.get(f"talus/robots/{robot_id}/command", payload=payload,
                                   timeout=5.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError(f"no answer to {payload!r}")


def recording_stack(components, probes, tmp_path, robot_id: str, code: str, *,
                    status_period: float, topics: tuple[str, ...] = ("status",)):
    """A store in ``tmp_path`` with one subject (``code``), a recording worker listening on
    a free port, a probe on the robot's ``topics`` and ``talus robot-sim`` running ankle
    test 1 in a loop as ``robot_id``: ``(store, subject, probe)``."""
    from sessions.store import open_store

    store = open_store(data_dir=tmp_path)
    subject = store.create_subject({"code": code, "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--data-dir", str(tmp_path),
                        "--poll", "0.2", "--status-period", str(status_period))
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    for topic in topics:
        probe.subscribe(f"talus/robots/{robot_id}/{topic}")
    components("robot-sim", "--robot-id", robot_id, "--protocol", "ankle-test1", "--loop",
               "--zenoh-connect", ep).wait_for("talus robot-sim: publishing")
    return store, subject, probe

