"""Child processes of ``talus serve --simulate`` (worker, simulated robot), supervised.

A child that exits while the stack runs (a crash, SIGKILL, the OOM killer) is started
again after a backoff that doubles from :data:`BACKOFF_S` up to :data:`MAX_BACKOFF_S`, and
goes back to the first step once a child has run :data:`STABLE_S` without exiting. Each
exit and restart is printed and passed to ``on_event(name, text)`` (the live page shows it).
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

BACKOFF_S = 0.5
MAX_BACKOFF_S = 30.0
STABLE_S = 30.0
POLL_S = 0.1


@dataclass
class Child:
    """One supervised command."""

    name: str
    argv: list[str]
    env: dict[str, str] | None = None
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    backoff_s: float = BACKOFF_S
    restart_at: float | None = None
    history: list = field(default_factory=list)   # (monotonic t, event text)


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


class Supervisor:
    """Start the children, restart those that exit, stop them all on :meth:`stop`."""

    def __init__(self, children: list[Child], *,
                 on_event: Callable[[str, str], None] | None = None,
                 say: Callable[[str], None] = print, backoff_s: float = BACKOFF_S,
                 max_backoff_s: float = MAX_BACKOFF_S, stable_s: float = STABLE_S):
        self.children = children
        self.on_event = on_event
        self.say = say
        self.first_backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self.stable_s = float(stable_s)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="talus-supervisor", daemon=True)
        for c in children:
            c.backoff_s = self.first_backoff_s

    def _event(self, child: Child, text: str) -> None:
        child.history.append((time.monotonic(), text))
        del child.history[:-20]
        self.say(f"{child.name} {text}")
        if self.on_event is not None:
            try:
                self.on_event(child.name, text)
            except Exception:  # noqa: BLE001 - a notice must not stop supervision
                pass

    def _spawn(self, child: Child) -> None:
        child.proc = subprocess.Popen(child.argv, env=child.env)
        child.started_at = time.monotonic()
        child.restart_at = None

    def start(self) -> Supervisor:
        with self._lock:
            for c in self.children:
                self._spawn(c)
                self.say(f"{c.name} started (pid {c.proc.pid})")
        self._thread.start()
        return self

    def step(self, now: float | None = None) -> None:
        """Notice exits, restart what is due (the thread calls this every 0.1 s)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._stop.is_set():
                return
            for c in self.children:
                if c.restart_at is not None:
                    if now >= c.restart_at:
                        self._spawn(c)
                        c.restarts += 1
                        self._event(c, f"restarted (pid {c.proc.pid}, restart {c.restarts})")
                    continue
                code = c.proc.poll() if c.proc is not None else None
                if code is None:
                    continue
                if now - c.started_at >= self.stable_s:
                    c.backoff_s = self.first_backoff_s
                wait = c.backoff_s
                c.backoff_s = min(c.backoff_s * 2.0, self.max_backoff_s)
                c.restart_at = now + wait
                self._event(c, f"(pid {c.proc.pid}) {describe_exit(code)}; restarting in "
                               f"{wait:.1f} s")

    def _run(self) -> None:
        while not self._stop.wait(POLL_S):
            self.step()

    def pid(self, name: str) -> int | None:
        for c in self.children:
            if c.name == name and c.proc is not None:
                return c.proc.pid
        return None

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        with self._lock:
            procs = [c.proc for c in self.children if c.proc is not None]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
