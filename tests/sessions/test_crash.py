"""SIGKILL a recording process: every committed chunk survives, the session is interrupted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sessions.store import open_store
from tests.support.store import EXAMPLE_SUBJECT

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import sys, time
    from sessions.store import open_store
    from tests.support.store import synthetic_stream
    store = open_store(database_url=sys.argv[1])
    rec = store.recorder(int(sys.argv[2]))
    block, i = 100, 0
    seq, smp, est = synthetic_stream(2000 * 600)     # ten minutes at 2 kHz, never reached
    print("ready", flush=True)
    while True:
        sl = slice(i, i + block)
        rec.append(seq[sl], {k: v[sl] for k, v in smp.items()},
                   {k: v[sl] for k, v in est.items()})
        i += block
        print("committed", rec.samples_committed, flush=True)
        time.sleep(0.005)                            # ~10x real time
""")


def test_sigkill_mid_session_keeps_every_committed_sample(db_url):
    store = open_store(database_url=db_url)
    subject = store.create_subject(EXAMPLE_SUBJECT)
    sess = store.start_session(subject["id"], "robot-crash", "kalman", {})
    store.close()

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, db_url, str(sess["id"])],
                             stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    committed = 0
    try:
        assert child.stdout.readline().strip() == "ready"
        for line in child.stdout:
            committed = int(line.split()[1])
            if committed >= 8000:      # at least four chunks committed
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL

    store = open_store(database_url=db_url)   # recovers: the recorder's process is gone
    try:
        info = store.session_info(sess["id"])
        data = store.read_samples(sess["id"])
        n = data["seq"].size
        assert n >= committed
        np.testing.assert_array_equal(data["seq"], np.arange(n))   # no gap, no duplicate
        np.testing.assert_array_equal(data["t_s"], np.arange(n) / 2000.0)
        assert info["status"] == "interrupted"
        assert info["last_sample_t_s"] == data["t_s"][-1]
        assert info["n_samples"] == n
        events = store.get_session(sess["id"])["events"]
        assert [(e["kind"], e["t_s"]) for e in events] == [("interrupted", data["t_s"][-1])]
    finally:
        store.close()
