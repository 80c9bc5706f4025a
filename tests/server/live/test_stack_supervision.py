"""``talus serve --simulate`` supervises its children: the worker killed with SIGKILL is
started again, the live page's feed says so, and the recording session goes on (the same
session, live again if it was interrupted meanwhile)."""

from __future__ import annotations

import functools
import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from tests.browser._stack import ARTIFACTS, api_token, running_stack
from tests.server.live.conftest import wait_until

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

_wait = functools.partial(wait_until, timeout=60.0, poll_s=0.1)


def _log(name: str) -> str:
    return (ARTIFACTS / name).read_text()


def _notice(base: str, token: str, pattern: str, timeout: float = 30.0) -> str:
    """The live feed's ``st.notice`` of sim-1, once it matches ``pattern``."""
    from websockets.sync.client import connect

    from server.dashboard.cookie_auth import COOKIE
    url = base.replace("http://", "ws://") + "/ws/live/sim-1"
    deadline = time.monotonic() + timeout
    with connect(url, additional_headers={"Cookie": f"{COOKIE}={token}"}) as ws:
        while time.monotonic() < deadline:
            m = json.loads(ws.recv(timeout=5))
            text = ((m.get("st") or {}).get("notice") or {}).get("message") or ""
            if re.search(pattern, text):
                return text
    raise AssertionError(f"no notice matching {pattern!r}")


def test_a_killed_worker_is_restarted_and_the_live_page_says_so():
    from sessions.store import open_store
    log_name = "stack-supervision.log"
    with running_stack(log_name=log_name) as (base, data_dir):
        token = api_token(base)
        store = open_store(data_dir=Path(data_dir))
        subject = next(s for s in store.list_subjects() if s["code"] == "SIM-01")
        sid = store.start_session(subject["id"], "sim-1", "kalman", {})["id"]
        _wait(lambda: store.session_info(sid)["n_samples"] > 4000, what="recording")
        pid = int(_wait(lambda: re.search(r"worker started \(pid (\d+)\)", _log(log_name)),
                        what="worker pid").group(1))
        os.kill(pid, signal.SIGKILL)
        _wait(lambda: f"worker (pid {pid}) was killed by SIGKILL; restarting in"
              in _log(log_name), timeout=10, what="exit noticed")
        new_pid = int(_wait(lambda: re.search(r"worker restarted \(pid (\d+), restart 1\)",
                                              _log(log_name)), what="restart").group(1))
        assert new_pid != pid
        text = _notice(base, token, r"worker (restarted|\(pid)|session \d+ ")
        assert "worker" in text or "session" in text
        n = store.session_info(sid)["n_samples"]
        # the same session records again (live, perhaps after an interruption)
        _wait(lambda: store.session_info(sid)["status"] == "live"
              and store.session_info(sid)["n_samples"] > n + 4000, timeout=60,
              what="recording again")
        events = [(e["kind"], e["payload"].get("reason"))
                  for e in store.get_session(sid, compute_stale=False)["events"]]
        if ("interrupted", "no estimating worker") in events:
            assert ("resumed", None) in events
        store.close()
