"""A worker with ``--known-robots-only`` (as ``talus serve`` starts it) keeps state only for
robots the store knows: samples and liveliness for made-up robot ids make no pipeline.

A real ``talus worker`` process on a lab-bench loopback router and a real SQLite store.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from server.live import wire
from tests.server.live.conftest import components, free_port, probes  # noqa: F401 - fixtures

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _frame(seq: int) -> bytes:
    t = (seq + np.arange(20)) * 5e-4
    return wire.encode_samples(seq, t, 0.0, 0.0, 0.0)


def test_samples_for_made_up_robots_make_no_worker_state(components, probes, tmp_path):  # noqa: F811
    from sessions.store import open_store
    store = open_store(data_dir=tmp_path)
    store.ensure_robot("known-1", "registered")
    store.close()
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-mode", "router", "--zenoh-listen", ep,
                        "--data-dir", str(tmp_path), "--known-robots-only",
                        "--status-period", "0.2", "--worker-id", "w-roster",
                        "--zenoh-insecure-lab-bench")
    worker.wait_for("talus worker: ready", timeout=120)
    probe = probes("client", connect=[ep])
    probe.subscribe("talus/workers/w-roster/status")
    made_up = [f"made-up-{i}" for i in range(30)]
    tokens = [probe.session.liveliness().declare_token(f"talus/robots/{r}/alive")
              for r in made_up]

    def robots(messages):
        got = messages.get("talus/workers/w-roster/status") or []
        return got and json.loads(got[-1][1])

    seq = 0
    for _ in range(200):
        for rid in [*made_up, "known-1"]:
            probe.session.put(f"talus/robots/{rid}/samples", _frame(seq))
        seq += 20
        try:
            status = probe.wait(lambda m: (s := robots(m)) and "known-1" in s["robots"] and s,
                                timeout=0.05)
            break
        except AssertionError:
            continue
    else:
        raise AssertionError("the worker never took known-1")
    for rid in made_up:          # more of them, once the worker runs
        probe.session.put(f"talus/robots/{rid}/samples", _frame(seq))
    status = probe.wait(lambda m: (s := robots(m)) and s["rejected_total"] >= 30 and s,
                        what="the made-up robots refused")
    assert status["robots"] == ["known-1"]
    for t in tokens:
        t.undeclare()
