"""Faults on loopback, each component in its own process: a robot killed with SIGKILL or
frozen with SIGSTOP, a router restarted mid-run; and two robots with two live sessions."""

from __future__ import annotations

import functools
import re
import signal
import time

import numpy as np
import pytest

from sessions.store import open_store
from tests.server.live.conftest import (
    estimates,
    free_port,
    last_status,
    received_samples,
    wait_until,
)

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

_wait_store = functools.partial(wait_until, what="store state")


def test_two_sessions_sigkill_marks_interrupted_and_restart_resumes(components, probes,
                                                                     tmp_path):
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject({"code": "S01", "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    sa = store.start_session(subject["id"], "ra", "kalman", {})
    sb = store.start_session(subject["id"], "rb", "momentum", {})
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--data-dir", str(tmp_path),
                        "--poll", "0.2", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/*/status")
    robots = {rid: components("robot-sim", "--robot-id", rid, "--zenoh-connect", ep,
                              "--loop", "--seed", str(i))
              for i, rid in enumerate(("ra", "rb"))}

    def recording(rid, sid, n=2000):
        st = last_status(probe.messages, rid)
        return st and st["session_id"] == sid and st["recording"] and st["samples"] >= n
    probe.wait(lambda m: recording("ra", sa["id"]) and recording("rb", sb["id"]), timeout=30,
               what="both robots recording")
    assert last_status(probe.messages, "ra")["estimator"] == "kalman"
    assert last_status(probe.messages, "rb")["estimator"] == "momentum"

    killed_at = time.monotonic()
    robots["ra"].signal(signal.SIGKILL)
    probe.wait(lambda m: (last_status(m, "ra") or {}).get("state") == "gone", timeout=5,
               what="ra gone")
    seen_gone_s = time.monotonic() - killed_at
    print(f"SIGKILL: robot seen gone after {seen_gone_s * 1e3:.0f} ms")
    assert seen_gone_s < 1.5, f"robot seen gone after {seen_gone_s:.2f} s"
    info = _wait_store(lambda: (i := store.session_info(sa["id"]))["status"] == "interrupted"
                       and i, what="session ra interrupted")
    assert info["last_sample_t_s"] > 0.9
    assert store.session_info(sb["id"])["status"] == "live"
    n_rb = last_status(probe.messages, "rb")["samples"]
    probe.wait(lambda m: last_status(m, "rb")["samples"] > n_rb + 1000, timeout=10,
               what="rb still streaming")

    # The robot comes back (a new process, seq from 0): the session resumes.
    robots["ra"] = components("robot-sim", "--robot-id", "ra", "--zenoh-connect", ep, "--loop")
    _wait_store(lambda: store.session_info(sa["id"])["status"] == "live",
                what="session ra resumed")
    probe.wait(lambda m: last_status(m, "ra")["restarts"] == 1
               and last_status(m, "ra")["state"] == "streaming", timeout=10,
               what="ra streaming again")
    n_ra = last_status(probe.messages, "ra")["samples"]
    probe.wait(lambda m: last_status(m, "ra")["samples"] > n_ra + 1000, timeout=10,
               what="ra recording again")
    for c in robots.values():
        c.stop()
    assert worker.stop() == 0          # SIGTERM: the worker flushes its recorders

    kinds = [e["kind"] for e in store.get_session(sa["id"], compute_stale=False)["events"]]
    assert "interrupted" in kinds and "resumed" in kinds and "restart" in kinds
    data_b = store.read_samples(sb["id"])
    np.testing.assert_array_equal(np.diff(data_b["seq"]), 1)     # nothing lost, no dups
    assert data_b["seq"][0] == 0 and data_b["seq"].size > 3000
    assert np.isnan(data_b["tau_ankle_std_nm"]).all()            # momentum: no covariance
    data_a = store.read_samples(sa["id"])   # in time order; the restart keeps time going
    assert np.all(np.diff(data_a["t_s"]) > 0)
    restart = np.flatnonzero(np.diff(data_a["seq"]) != 1)
    assert restart.size == 1 and data_a["seq"][restart[0] + 1] == 0
    assert np.isfinite(data_a["tau_ankle_std_nm"]).all()         # kalman
    store.close()


def test_frozen_robot_is_noticed_well_before_the_lease(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--no-store")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/frozen/*")
    robot = components("robot-sim", "--robot-id", "frozen", "--zenoh-connect", ep, "--loop")
    probe.wait(lambda m: received_samples(m, "frozen") > 1000, timeout=30, what="streaming")
    stopped_at = time.monotonic()
    robot.signal(signal.SIGSTOP)
    st = probe.wait(lambda m: (s := last_status(m, "frozen")) and s["state"] == "stalled"
                    and s, timeout=5, what="stalled status")
    noticed_s = time.monotonic() - stopped_at
    print(f"SIGSTOP: stall noticed after {noticed_s * 1e3:.0f} ms")
    assert st["alive"] is True        # Zenoh's 10 s lease has not run out
    assert noticed_s < 2.0, f"noticed after {noticed_s:.2f} s"
    from server.live.wire import decode_json
    alerts = [decode_json(p) for _, p in probe.messages["talus/robots/frozen/alerts"]]
    assert alerts[-1]["kind"] == "stalled" and alerts[-1]["state"] == "raised"
    assert 0.15 <= alerts[-1]["value"] < 1.0
    robot.signal(signal.SIGCONT)
    probe.wait(lambda m: last_status(m, "frozen")["state"] == "streaming", timeout=5,
               what="streaming after SIGCONT")
    alerts = [decode_json(p) for _, p in probe.messages["talus/robots/frozen/alerts"]]
    assert (alerts[-1]["kind"], alerts[-1]["state"]) == ("stalled", "cleared")


def test_router_restart_is_rejoined_within_a_second_and_the_gap_reported(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = components("router", "--listen", ep)
    router.wait_for("talus router: listening")
    client = ("--zenoh-mode", "client", "--zenoh-connect", ep)
    worker = components("worker", *client, "--no-store", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("client", connect=[ep])
    probe.subscribe("talus/robots/rr/*")
    # --cache-s 0: a plain publisher, so the outage is a gap (test_live_outage.py: no loss)
    components("robot-sim", "--robot-id", "rr", *client, "--loop", "--cache-s", "0")
    probe.wait(lambda m: received_samples(m, "rr") > 1000, timeout=30, what="streaming")

    router.signal(signal.SIGKILL)
    router.proc.wait()
    down_count = len(probe.messages["talus/robots/rr/estimates"])
    time.sleep(1.0)   # the router stays down for a second (the outage itself, not a wait)
    assert len(probe.messages["talus/robots/rr/estimates"]) <= down_count + 5
    router = components("router", "--listen", ep)
    line = router.wait_for("talus router: listening")
    back_at = float(re.search(r"monotonic ([0-9.]+)", line).group(1))   # the router's clock
    assert back_at <= time.monotonic()                  # CLOCK_MONOTONIC is system-wide
    arrival = probe.wait(
        lambda m: next((t for t, _ in m["talus/robots/rr/estimates"][down_count:]
                        if t > back_at), None), timeout=10, what="estimates after the restart")
    rejoin_s = arrival - back_at
    print(f"router restart: estimates again {rejoin_s * 1e3:.0f} ms after the router's return")
    assert rejoin_s < 1.0, f"rejoined after {rejoin_s:.2f} s"
    st = probe.wait(lambda m: (s := last_status(m, "rr")) and s["gaps"] >= 1 and s,
                    timeout=10, what="gap in status")
    assert st["missing_samples"] >= 1000          # about a second of samples was lost
    frames = estimates(probe.messages, "rr")
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    assert np.all(np.diff(seqs) >= 1)             # in order, no duplicates, across the gap
