"""Workers share robots by membership (server/live/failover/membership.py), hand them over when one
dies, and nothing stays live without a worker (server/live/failover/watch.py); the supervisor of
``talus serve --simulate`` restarts its children (server/cli/supervisor.py).

The deadlines here are the behaviour wanted ("within 1 s"), with margin where the
machine is shared; nothing here measures speed.
"""

from __future__ import annotations

import collections
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

from server.live import wire
from server.live.failover import membership as m
from server.live.worker import Worker
from sessions.store import open_store
from tests.server.live.conftest import free_port, wait_until
from tests.server.live.failover.check_membership import Publisher, run
from tests.server.live.test_units import FakeTransport, _drain, _records

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

_wait = wait_until

SUBJECT = {"code": "S01", "body_mass_kg": 70, "foot_length_m": 0.26, "affected_side": "left"}


# -- rendezvous hashing, no network ---------------------------------------------------------

def test_rendezvous_owner_is_one_worker_balanced_and_moves_only_the_leavers_robots():
    robots = [f"robot-{i}" for i in range(3000)]
    workers = ["w-a", "w-b", "w-c"]
    owners = {r: m.owner(r, workers) for r in robots}
    assert owners == {r: m.owner(r, list(reversed(workers))) for r in robots}  # order-free
    counts = collections.Counter(owners.values())
    assert set(counts) == set(workers)
    assert all(abs(c - 1000) < 120 for c in counts.values()), counts   # ~ 3.5 sigma
    after = {r: m.owner(r, ["w-a", "w-c"]) for r in robots}
    moved = [r for r in robots if after[r] != owners[r]]
    assert moved and all(owners[r] == "w-b" for r in moved)          # only w-b's robots
    assert len(moved) == counts["w-b"]
    assert m.owner("r", []) is None


def _sharing_worker(wid: str, workers: set[str]) -> Worker:
    ms = m.Membership(wid)
    w = Worker(FakeTransport(), estimator="momentum", worker_id=wid, membership=ms)
    ms._set(frozenset(workers), ready=True)
    return w


def test_identical_workers_split_robots_and_a_survivor_continues_from_its_ring():
    ids = [f"robot-{i}" for i in range(30)]
    workers = {"w0", "w1", "w2"}
    ws = [_sharing_worker(wid, workers) for wid in sorted(workers)]
    rec = _records(40)
    for w in ws:
        for rid in ids:
            w.on_samples(f"talus/robots/{rid}/samples",
                         wire.encode_records(wire.KIND_SAMPLES, 0, rec[:20]))
        _drain(w)
    seen = []
    for w in ws:
        assert all(m.owner(r, workers) == w.worker_id for r in w.robots)
        seen += list(w.robots)
    assert sorted(seen) == sorted(ids)                 # every robot, exactly one worker

    # w1 dies: w0 takes w1's robots that rank it second, from the ring (seq 0..19 warms the
    # estimator or is estimated quietly: w1 may have published it), then goes on live.
    w0 = ws[0]
    w0.sharing.membership.leave("w1")
    for rid in ids:
        w0.on_samples(f"talus/robots/{rid}/samples",
                      wire.encode_records(wire.KIND_SAMPLES, 20, rec[20:]))
    _drain(w0)
    gained = [r for r in ids if m.owner(r, workers) == "w1" and m.owner(r, {"w0", "w2"}) == "w0"]
    assert gained and all(r in w0.robots for r in gained)
    for rid in gained:
        sent = [wire.decode_estimates(p) for p in
                w0.transport.sent[f"talus/robots/{rid}/estimates"]]
        assert [(f.first_seq, f.count) for f in sent] == [(20, 20)]   # nothing twice
        assert w0.robots[rid].samples == 40                           # the ring's too


# -- real processes ---------------------------------------------------------------------------

def _start(components, n_workers, ep, *extra):
    ws = []
    for _ in range(n_workers):
        ws.append(components("worker", "--estimator", "kalman", "--zenoh-mode", "client",
                             "--zenoh-connect", ep, "--status-period", "0.3", *extra))
    for w in ws:
        w.wait_for("talus worker: ready", timeout=60)
    return ws


class _Estimates:
    """Every estimate frame per robot and the worker statuses (one Zenoh client)."""

    def __init__(self, probes, ep):
        self.probe = probes("client", connect=[ep])
        self.frames = collections.defaultdict(list)     # robot -> [(t, first, count)]
        self.lock = threading.Lock()

        def on(sample):
            f = wire.decode_estimates(sample.payload.to_bytes())
            with self.lock:
                self.frames[str(sample.key_expr).split("/")[2]].append(
                    (time.monotonic(), f.first_seq, f.count))
        self.probe.session.declare_subscriber("talus/robots/*/estimates", on)
        self.probe.subscribe("talus/workers/*/status")

    def twice(self, since=-np.inf):
        with self.lock:
            out = {}
            for rid, fr in self.frames.items():
                c = collections.Counter(s for t, a, n in fr if t >= since for s in range(a, a + n))
                out[rid] = sum(1 for v in c.values() if v > 1)
            return out

    def owners(self):
        import json
        last = {}
        for msgs in list(self.probe.messages.values()):
            if msgs:
                body = json.loads(msgs[-1][1])
                last[body["worker_id"]] = set(body["robots"])
        return last


@pytest.mark.parametrize("n_workers", [2, 3])
def test_identical_workers_split_the_robots_with_no_sample_estimated_twice(
        components, probes, n_workers):
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("router", "--listen", ep).wait_for("listening", timeout=30)
    est = _Estimates(probes, ep)
    robots = [f"bot-{i}" for i in range(6)]
    pub = Publisher(est.probe.session, robots)
    pub.start()
    try:
        _start(components, n_workers, ep)
        est.probe.wait(lambda msgs: len(est.owners()) == n_workers
                       and sum(len(v) for v in est.owners().values()) == len(robots),
                       timeout=20, what="every robot owned")
        seq0 = pub.seq
        t_shared = time.monotonic()
        time.sleep(2.0)
        owners = est.owners()
    finally:
        pub.stop.set()
        pub.join(2)
    time.sleep(0.3)
    owned = [r for rs in owners.values() for r in rs]
    assert sorted(owned) == robots                     # each robot on exactly one worker
    assert {len(v) > 0 for v in owners.values()} >= {True}
    # No sample estimated twice once shared; while workers join, a handover may repeat at
    # most one frame (20 samples) per handover (a loser starved past the 0.5 s wait).
    print("estimated twice, joins included:", est.twice())
    assert est.twice(since=t_shared) == {r: 0 for r in robots}
    assert all(n <= 20 * (n_workers - 1) for n in est.twice().values()), est.twice()
    with est.lock:
        for r in robots:
            got = {s for _, a, n in est.frames[r] for s in range(a, a + n)}
            assert set(range(seq0, pub.seq)) <= got, r  # and none missing once shared


def test_independent_scenario_sigkill_of_one_of_two_workers():
    """The independent scenario: 4 robots at 2 kHz, 20 samples a frame, two identical workers,
    one killed with SIGKILL mid-stream (tests/server/live/failover/check_membership.py prints the
    figures)."""
    fig = run(n_robots=4, kill_after_s=3.0, run_after_s=4.5)
    print(fig)
    assert fig["victim_dead"] and fig["survivors_alive"]
    assert fig["moved"]
    assert fig["samples_estimated_twice"] == {r: 0 for r in fig["robots"]}
    assert all(ms is not None and ms < 1000.0 for ms in fig["back_after_kill_ms"].values())
    assert fig["tail_4s_missing"] == {r: 0 for r in fig["robots"]}


def test_sigkill_moves_robots_within_1s_and_the_session_keeps_every_sample(
        components, probes, tmp_path):
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject(SUBJECT)
    robots = [f"bot-{i}" for i in range(4)]
    sessions = {r: store.start_session(subject["id"], r, "kalman", {})["id"] for r in robots}
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("router", "--listen", ep).wait_for("listening", timeout=30)
    est = _Estimates(probes, ep)
    ws = _start(components, 2, ep, "--data-dir", str(tmp_path), "--poll", "0.2")
    pub = Publisher(est.probe.session, robots)
    pub.start()
    try:
        est.probe.wait(lambda msgs: sum(len(v) for v in est.owners().values()) == 4
                       and all(store.session_info(s)["n_samples"] > 2000
                               for s in sessions.values()),
                       timeout=30, what="all robots recorded")
        owners = est.owners()
        victim_id = max(owners, key=lambda w: len(owners[w]))
        victim = next(w for w in ws if victim_id.endswith(f"-{w.proc.pid}"))
        moved = sorted(owners[victim_id])
        assert moved
        t_kill = time.monotonic()
        seq_kill = pub.seq
        victim.signal(signal.SIGKILL)
        # every moved robot's estimates come back within 1 s of the kill
        for r in moved:
            est.probe.wait(lambda msgs, r=r: any(t > t_kill and a >= seq_kill
                                                 for t, a, n in est.frames[r]),
                           timeout=5, what=f"{r} estimated again")
            with est.lock:
                back = min(t for t, a, n in est.frames[r] if t > t_kill and a >= seq_kill)
            assert back - t_kill < 1.0, (r, back - t_kill)
        time.sleep(2.0)
        # the same sessions go on (no new one, none interrupted)
        assert {r: store.session_info(s)["status"] for r, s in sessions.items()} == \
            {r: "live" for r in robots}
    finally:
        pub.stop.set()
        pub.join(2)
    last = pub.seq
    survivor = next(w for w in ws if w is not victim)
    # the last frame estimated (so the survivor has it) before it stops and flushes
    for r in robots:
        est.probe.wait(lambda msgs, r=r: any(a + n >= last for t, a, n in est.frames[r]),
                       timeout=5, what=f"{r} estimated to the end")
    survivor.stop()                                      # flushes its recordings
    for r in robots:
        sid = sessions[r]
        info = store.get_session(sid, compute_stale=False)
        seq = store.read_samples(sid)["seq"]
        assert np.all(np.diff(seq) == 1), (r, np.flatnonzero(np.diff(seq) != 1)[:5])
        # every sample from the first recorded one (a loaded machine may start late: the
        # session lookup holds a new robot's frames 1 s at most) through the kill to the end
        assert seq[-1] == last - 1 and seq[0] < seq_kill - 4000, (seq[0], seq_kill)
        kinds = [e["kind"] for e in info["events"]]
        if r in moved:
            ho = [e for e in info["events"] if e["kind"] == "handover"]
            assert ho, kinds
            p = ho[-1]["payload"]
            assert p["from_worker"] == victim_id and p["missing_samples"] == 0, p
        # the only interruption: the publisher's end at the end of the test
        assert [e["payload"] for e in info["events"] if e["kind"] == "interrupted"] in (
            [], [{"reason": "robot gone"}]), kinds


def test_a_session_with_no_worker_for_2s_is_interrupted_then_live_again(
        components, probes, tmp_path):
    from server.live.failover.watch import EstimationWatch
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject(SUBJECT)
    sid = store.start_session(subject["id"], "bot-0", "kalman", {})["id"]
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("router", "--listen", ep).wait_for("listening", timeout=30)
    est = _Estimates(probes, ep)
    pub = Publisher(est.probe.session, ["bot-0"])
    pub.start()
    # the API process's part: a watch with its own view of the workers
    members = m.Membership().attach(est.probe.session)
    notices = []
    watch = EstimationWatch(store, members, on_notice=lambda r, t: notices.append(t))
    watch.attach(est.probe.session).start()
    try:
        (w1,) = _start(components, 1, ep, "--data-dir", str(tmp_path), "--poll", "0.2")
        _wait(lambda: store.session_info(sid)["n_samples"] > 2000, what="recording")
        t_kill = time.monotonic()
        w1.signal(signal.SIGKILL)
        _wait(lambda: store.session_info(sid)["status"] == "interrupted", timeout=10,
              what="interrupted")
        assert time.monotonic() - t_kill > 2.0            # "more than 2 s" without a worker
        n = store.session_info(sid)["n_samples"]
        components("worker", "--estimator", "kalman", "--zenoh-mode", "client",
                   "--zenoh-connect", ep, "--data-dir", str(tmp_path), "--poll", "0.2")
        _wait(lambda: store.session_info(sid)["status"] == "live", timeout=30,
              what="live again")
        _wait(lambda: store.session_info(sid)["n_samples"] > n + 2000, timeout=15,
              what="recording again")
    finally:
        watch.stop()
        pub.stop.set()
        pub.join(2)
        members.close()
    events = store.get_session(sid, compute_stale=False)["events"]
    kinds = [(e["kind"], e["payload"].get("reason")) for e in events]
    assert ("interrupted", "no estimating worker") in kinds and ("resumed", None) in kinds
    assert any("interrupted" in t for t in notices) and any("back" in t for t in notices)


def test_the_supervisor_restarts_a_killed_child_with_backoff():
    from server.cli.supervisor import Child, Supervisor
    said, events = [], []
    sup = Supervisor([Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])],
                     say=said.append, on_event=lambda n, t: events.append(t),
                     backoff_s=0.2).start()
    try:
        pids = [sup.pid("sleeper")]
        for _ in range(2):
            os.kill(pids[-1], signal.SIGKILL)
            _wait(lambda: sup.pid("sleeper") not in pids
                  and sup.children[0].proc.poll() is None, timeout=10, what="restarted")
            pids.append(sup.pid("sleeper"))
        assert len(set(pids)) == 3
        assert any("killed by SIGKILL; restarting in 0.2 s" in t for t in events), events
        assert any("restarting in 0.4 s" in t for t in events), events   # backoff doubles
        assert any("restarted" in t for t in events)
    finally:
        sup.stop()
    assert sup.children[0].proc.poll() is not None


def test_the_watch_interrupts_after_2s_without_an_estimating_worker(tmp_path):
    """EstimationWatch.check on explicit clocks: a hung worker (statuses stop) and a dead one
    (its token goes) leave the robot unestimated from STALE_S after the last status or
    from the token's loss; the session is interrupted AFTER_S later, not before."""
    from server.live.failover.watch import AFTER_S, STALE_S, EstimationWatch
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject(SUBJECT)
    sa = store.start_session(subject["id"], "ra", "kalman", {})["id"]
    sb = store.start_session(subject["id"], "rb", "kalman", {})["id"]
    store.start_session(subject["id"], "rc", "kalman", {})          # never seen: waits
    members = m.Membership()
    members._set(frozenset({"w1", "w2"}), ready=True)
    watch = EstimationWatch(store, members)
    watch.on_status("ra", b'{"worker_id": "w1"}', now=100.0)       # w1 will hang
    watch.on_status("rb", b'{"worker_id": "w2"}', now=100.0)       # w2 will die at 101
    members.leave("w2")
    members.left_at["w2"] = 101.0
    assert watch.check(now=101.0 + AFTER_S - 0.01) == []
    assert watch.check(now=101.0 + AFTER_S + 0.01) == [sb]
    assert watch.check(now=100.0 + STALE_S + AFTER_S - 0.01) == []
    assert watch.check(now=100.0 + STALE_S + AFTER_S + 0.01) == [sa]
    assert watch.check(now=1000.0) == []
    assert [s["robot_id"] for s in store.list_sessions(status="live")] == ["rc"]
    info = store.get_session(sa, compute_stale=False)
    assert info["events"][-1]["payload"] == {"reason": "no estimating worker"}
    store.close()
