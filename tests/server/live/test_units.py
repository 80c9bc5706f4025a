"""Sequence tracking, alerts and the worker's processing, driven through a fake transport (no
network), and the store link against a real SQLite store."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation.estimators import estimate_batch
from estimation.profile import Profile
from server.live import wire
from server.live.frames.alerts import MIN_ON_S, AlertChecker
from server.live.frames.sequence import (
    DUPLICATE,
    FIRST,
    GAP,
    IN_ORDER,
    OVERLAP,
    REORDERED,
    RESTART,
    SequenceTracker,
)
from server.live.worker import DEFAULT_PROFILE, Worker
from tests.server.live.conftest import FakeTransport, wait_until

# --- sequence tracking ---------------------------------------------------------------------


def test_sequence_verdicts():
    tr = SequenceTracker()
    assert tr.accept(100, 10).kind == FIRST
    assert tr.accept(110, 10).kind == IN_ORDER
    v = tr.accept(130, 10)                       # 120..129 missing
    assert (v.kind, v.missing, v.first_missing, v.skip) == (GAP, 10, 120, 0)
    assert tr.accept(120, 5).kind == REORDERED   # late, fills half the hole
    assert tr.accept(120, 5).kind == DUPLICATE   # the same again
    assert tr.accept(125, 5).kind == REORDERED   # the rest of the hole
    assert tr.accept(135, 5).kind == DUPLICATE
    v = tr.accept(135, 10)                       # 135..139 seen, 140..144 new
    assert (v.kind, v.skip) == (OVERLAP, 5)
    assert tr.accept(100, 10).kind == DUPLICATE  # a resend of the first frame
    assert tr.accept(5000, 10).kind == GAP
    assert tr.accept(0, 10).kind == RESTART      # from 0, far behind
    assert tr.accept(10, 10).kind == IN_ORDER
    tr.expect_restart()                          # the liveliness token came back
    assert tr.accept(7, 10).kind == RESTART
    assert tr.counters() == {"gaps": 2, "missing_samples": 4865, "duplicates": 25,
                             "reordered": 10, "restarts": 2, "last_seq": 16}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 500), st.integers(1, 20)), min_size=1, max_size=60),
       st.randoms(use_true_random=False))
def test_processed_samples_are_increasing_and_accounted(frames, rnd):
    # A stream cut into frames, then shuffled locally and with some frames repeated or lost.
    stream, seq = [], 1
    for gap, n in frames:
        stream.append((seq, n))
        seq += n + (gap if gap > 480 else 0)
    shuffled = list(stream)
    for i in range(len(shuffled) - 1):
        if rnd.random() < 0.2:
            shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    shuffled += [s for s in stream if rnd.random() < 0.1]
    tr = SequenceTracker()
    processed = []
    for first, n in shuffled:
        v = tr.accept(first, n)
        if v.process:
            processed.extend(range(first + v.skip, first + n))
    assert processed == sorted(set(processed))               # increasing, each once
    sent = sum(n for _, n in shuffled)
    assert len(processed) + tr.duplicates + tr.reordered == sent


# --- alerts ----------------------------------------------------------------------------------


def test_alerts_raise_once_on_the_crossing_sample_and_clear_with_hysteresis():
    # the hysteresis levels alone (the minimum on and clear times: test_alerts.py)
    chk = AlertChecker("r1", active_torque_limit_nm=5.0, min_on_s=0.0, clear_hold_s=0.0)
    deg = math.radians
    theta = np.array([0.0, deg(24.9), deg(25.1), deg(26.0), deg(24.8), deg(24.0), deg(-46.0)])
    tau = np.array([0.0, 22.0, 23.5, 24.0, 10.0, -23.1, 0.0])
    active = np.array([0.0, 4.0, 6.0, 4.9, 4.0, 0.0, 0.0])
    t = np.arange(7) * 0.0005
    msgs = [wire.decode_json(m) for m in chk.check(1000, t, theta, tau, active)]
    got = [(m["kind"], m["state"], m["seq"]) for m in msgs]
    assert ("rom_dorsiflexion", "raised", 1002) in got
    assert ("rom_dorsiflexion", "cleared", 1005) in got     # 24.8 deg is inside the band
    assert ("rom_plantarflexion", "raised", 1006) in got
    assert ("robot_torque", "raised", 1002) in got
    assert ("robot_torque", "cleared", 1004) in got
    assert ("robot_torque", "raised", 1005) in got          # the other direction
    assert ("active_torque", "raised", 1002) in got
    assert ("robot_torque", "cleared", 1006) in got
    assert ("active_torque", "cleared", 1004) in got         # 4.0 < 0.95 * 5
    assert len(got) == 9
    first = next(m for m in msgs if m["kind"] == "robot_torque")
    assert first["value"] == 23.5 and first["limit"] == 23.0 and first["unit"] == "N m"
    # Inside every limit: nothing more.
    assert chk.check(1007, t, np.zeros(7), np.zeros(7), np.zeros(7)) != []   # plantar clears
    assert chk.check(1014, t, np.zeros(7), np.zeros(7), np.zeros(7)) == []


# --- the worker through a fake transport -------------------------------------------------------


def _drain(worker: Worker) -> None:
    """Run the processing loop until the queue is empty (the loop ends on a stop item)."""
    worker._q.put((3, None, None, 0.0))
    worker.run()


def _records(n, seed=0):
    rng = np.random.default_rng(seed)
    rec = np.empty(n, wire.SAMPLE_DTYPE)
    rec["t_s"] = np.arange(n) * 0.0005
    rec["theta_rad"] = 0.2 * np.sin(np.arange(n) / 200)
    rec["theta_dot_rad_s"] = rng.normal(0, 0.1, n)
    rec["tau_robot_nm"] = rng.normal(0, 1, n)
    rec["theta_ref_rad"] = np.nan
    rec["tau_ext_nm"] = np.nan
    return rec


def test_worker_processes_in_order_and_survives_bad_input():
    transport = FakeTransport()
    worker = Worker(transport, estimator="kalman-momentum")
    rec = _records(300)
    key = "talus/robots/w1/samples"
    for i in range(0, 300, 30):
        good = wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 30])
        worker.on_samples(key, good)
        worker.on_samples(key, good)                   # duplicate
        worker.on_samples(key, good[:-3])              # bad length
        worker.on_samples(key, b"\x01")                # short
        worker.on_samples("talus/robots/bad id/samples", good)
    _drain(worker)
    frames = [wire.decode_estimates(p) for p in transport.sent["talus/robots/w1/estimates"]]
    assert [f.first_seq for f in frames] == list(range(0, 300, 30))
    got = np.concatenate([f.records for f in frames])
    ref = estimate_batch("kalman-momentum", Profile.from_dict(DEFAULT_PROFILE),
                         rec["theta_rad"], rec["theta_dot_rad_s"], rec["tau_robot_nm"])
    np.testing.assert_allclose(got["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    robot = worker.robots["w1"]
    assert robot.rejected == {"length": 10, "short": 10}
    assert robot.tracker.duplicates == 300
    assert worker.rejected_keys == 10 and list(worker.robots) == ["w1"]


def test_worker_alerts_within_the_frame_and_stall_detection():
    transport = FakeTransport()
    worker = Worker(transport, estimator="momentum", stall_s=0.05)
    rec = _records(20)
    rec["tau_robot_nm"][13] = 30.0
    worker.on_samples("talus/robots/a1/samples", wire.encode_records(wire.KIND_SAMPLES, 0, rec))
    _drain(worker)
    alerts = [wire.decode_json(p) for p in transport.sent["talus/robots/a1/alerts"]]
    # raised at its sample; cleared no sooner than its minimum time on (frames/alerts.py)
    assert [(a["kind"], a["state"], a["seq"]) for a in alerts] == [
        ("robot_torque", "raised", 13)]
    later = _records(20, seed=1)
    later["t_s"] += 20 * 0.0005 + MIN_ON_S
    worker.on_samples("talus/robots/a1/samples", wire.encode_records(wire.KIND_SAMPLES, 20,
                                                                     later))
    _drain(worker)
    alerts = [wire.decode_json(p) for p in transport.sent["talus/robots/a1/alerts"]]
    assert [(a["kind"], a["state"], a["seq"]) for a in alerts] == [
        ("robot_torque", "raised", 13), ("robot_torque", "cleared", 20)]
    time.sleep(0.06)
    worker.robots["a1"].tick(time.monotonic())
    alerts = [wire.decode_json(p) for p in transport.sent["talus/robots/a1/alerts"]]
    assert (alerts[-1]["kind"], alerts[-1]["state"]) == ("stalled", "raised")
    status = wire.decode_json(transport.sent["talus/robots/a1/status"][-1])
    assert status["state"] == "stalled" and status["samples"] == 40


# --- the store link --------------------------------------------------------------------------


@pytest.fixture
def store(tmp_path):
    from sessions.store import open_store
    s = open_store(data_dir=tmp_path)
    yield s
    s.close()


def test_store_link_records_interrupts_and_resumes(store):
    from server.live.store_link import StoreLink
    subject = store.create_subject({"code": "S9", "body_mass_kg": 60, "foot_length_m": 0.25,
                                    "affected_side": "right"})
    sess = store.start_session(subject["id"], "s1", "momentum",
                               {"active_torque_limit_nm": 8.0})
    seen = []
    link = StoreLink(store, lambda rid, s: seen.append((rid, s)), poll_s=0.05)
    link.start()
    link.add_robot("s1")
    deadline = time.monotonic() + 10
    while not seen and time.monotonic() < deadline:
        time.sleep(0.01)
    rid, live = seen[0]
    assert rid == "s1" and live.id == sess["id"] and live.estimator == "momentum"
    assert live.params == {} and live.active_torque_limit_nm == 8.0
    rec = _records(100)
    est = np.zeros(100, wire.ESTIMATE_DTYPE)
    est["tau_ankle_nm"] = np.arange(100)
    link.record("s1", sess["id"], rec[:50], est[:50], 0)
    link.robot_gone("s1", float(rec["t_s"][49]), "robot gone")
    link.record("s1", sess["id"], rec[50:], est[50:], 50)      # dropped: interrupted
    assert link.sync()
    assert store.session_info(sess["id"])["status"] == "interrupted"
    link.robot_back("s1")
    link.record("s1", sess["id"], rec[50:], est[50:], 50)
    assert link.sync()
    assert store.session_info(sess["id"])["status"] == "live"
    link.stop()
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], np.arange(100))
    np.testing.assert_allclose(data["tau_ankle_nm"], np.arange(100))


# --- the publisher's schedule ------------------------------------------------------------------


def test_publisher_schedule_is_absolute_so_oversleep_does_not_accumulate():
    from estimation.sim.pacer import FakeClock
    from server.live.robot.robot_sim import publish_paced

    clock = FakeClock(seed=1, oversleep_s=0.0004)    # every sleep overshoots up to 0.4 ms
    released = []

    class Pub:
        def put_records(self, seq, records):
            released.append((seq, clock.now))

    class Source:
        dt_s = 0.0005

        def take(self, n):
            clock.work(0.00005)                       # 50 us of work per frame
            return _records(n)

    stats = publish_paced(Pub(), Source(), samples_per_frame=4, max_samples=40000,
                          clock=clock, sleep=clock.sleep)
    assert stats["samples"] == 40000 and stats["frames"] == 10000
    t = np.array([r[1] for r in released])
    due = (np.arange(10000) + 1) * 4 * 0.0005
    lateness = t - due
    assert lateness.min() >= 0.0                       # never early
    assert lateness.max() < 0.0004 + 0.00005 + 1e-12   # one wake-up's jitter, not a sum
    assert abs(t[-1] - 20.0) < 0.001                   # 20 s of schedule: no drift
    assert [r[0] for r in released[:3]] == [0, 4, 8]


def test_frames_read_after_the_robots_token_went_are_recorded_before_the_interruption(store):
    """The samples and the liveliness message come through two channels, and a worker may
    read the token's end before the robot's last frames: those are still recorded, then
    the session is interrupted (pipeline.GONE_GRACE_S later)."""
    subject = store.create_subject({"code": "S10", "body_mass_kg": 60, "foot_length_m": 0.25,
                                    "affected_side": "right"})
    sess = store.start_session(subject["id"], "g1", "kalman", {})
    worker = Worker(FakeTransport(), store=store, poll_s=0.05).start()
    key, alive = wire.key(wire.SAMPLES_KEY, "g1"), wire.key(wire.ALIVE_KEY, "g1")
    rec = _records(400)
    try:
        worker.on_alive(alive, True)
        for i in range(0, 380, 20):
            worker.on_samples(key, wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 20]))
        wait_until(lambda: "g1" in worker.robots and worker.robots["g1"].session is not None
                   and worker.robots["g1"].samples >= 380, timeout=10, what="recording")
        worker.on_alive(alive, False)                      # the token's end, read first
        worker.on_samples(key, wire.encode_records(wire.KIND_SAMPLES, 380, rec[380:]))
        wait_until(lambda: store.session_info(sess["id"])["status"] == "interrupted",
                   timeout=10, what="interrupted")
    finally:
        worker.stop()
    seq = store.read_samples(sess["id"])["seq"]
    np.testing.assert_array_equal(seq, np.arange(400))
    info = store.get_session(sess["id"], compute_stale=False)
    assert [e["payload"] for e in info["events"] if e["kind"] == "interrupted"] == [
        {"reason": "robot gone"}]
