"""Estimation lost from the live feed's own frames: the hub raises the high-priority alarm
within :data:`LOST_AFTER_S` (+ one poll) of the last estimate while samples still arrive,
clears it with "Estimation back" when estimates return, says nothing for a robot that never
had estimates or that fell silent itself, and the stack records both as session events."""

from __future__ import annotations

import time

import numpy as np

from server.dashboard.estimation_alarm import KIND, LOST_AFTER_S, POLL_S, session_recorder
from server.dashboard.live_feed import LiveHub
from server.live import wire

FRAME = 20            # samples a frame, 10 ms at 2 kHz
FS = 2000.0


def _frame(hub: LiveHub, robot: str, seq: int, estimate: bool) -> None:
    t = (seq + np.arange(FRAME)) / FS
    hub.ingest(robot, "samples", wire.encode_samples(seq, t, 0.0, 0.0, 0.0))
    if estimate:
        hub.ingest(robot, "estimates", wire.encode_estimates(seq, t, 1.0, 0.5, 0.5, 0.1))


def _run(hub: LiveHub, robot: str, seconds: float, seq: int, estimate: bool,
         samples: bool = True) -> tuple[int, list[tuple[float, dict]]]:
    """Paced frames for ``seconds``, the alarm checked every frame; the transitions with
    the monotonic time at which they came."""
    out = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if samples:
            _frame(hub, robot, seq, estimate)
            seq += FRAME
        out += [(time.monotonic(), a) for _, a in hub.check_estimation()]
        time.sleep(FRAME / FS)
    return seq, out


def test_lost_within_half_a_second_and_back_when_estimates_return():
    hub = LiveHub(None)
    seq, out = _run(hub, "r1", 0.3, 0, estimate=True)
    assert out == []
    assert hub.feed("r1").state()["estimation"]["ok"] is True
    t_stop = time.monotonic()
    seq, out = _run(hub, "r1", 1.0, seq, estimate=False)
    assert len(out) == 1, out
    t_raised, alert = out[0]
    assert alert["kind"] == KIND and alert["state"] == "raised" and alert["priority"] == "high"
    assert alert["message"].startswith("Estimation stopped")
    # the last estimate came with the last estimated frame, just before t_stop
    assert LOST_AFTER_S - 0.02 <= t_raised - t_stop <= LOST_AFTER_S + POLL_S + 0.1
    st = hub.feed("r1").state()["estimation"]
    assert st["ok"] is False and st["age_s"] >= LOST_AFTER_S
    # the alarm is an alert of the feed: the live page and the overview tile get it
    assert hub.feed("r1").alerts[-1]["kind"] == KIND
    seq, out = _run(hub, "r1", 0.2, seq, estimate=True)
    assert [a["state"] for _, a in out] == ["cleared"]
    back = out[0][1]
    assert back["message"].startswith("Estimation back after")
    assert 0.9 <= back["gap_s"] <= 1.3        # the 1 s without estimates, and the 0.5 s wait
    assert hub.feed("r1").state()["estimation"]["ok"] is True


def test_no_alarm_without_estimates_ever_or_when_the_robot_is_silent():
    hub = LiveHub(None)
    _, out = _run(hub, "bench", 0.8, 0, estimate=False)     # no worker estimates this robot
    assert out == []
    seq, out = _run(hub, "r2", 0.2, 0, estimate=True)
    _, out = _run(hub, "r2", 0.8, seq, estimate=False, samples=False)   # the robot itself stops
    assert out == []


def test_the_last_worker_token_gone_raises_at_once():
    hub = LiveHub(None)
    hub.workers = {"w1"}
    seq, out = _run(hub, "r3", 0.2, 0, estimate=True)
    assert out == []
    hub.workers = set()        # what _on_worker leaves when the last token is deleted
    t0 = time.monotonic()
    _, out = _run(hub, "r3", 0.2, seq, estimate=False)
    assert [a["state"] for _, a in out] == ["raised"]
    assert out[0][0] - t0 < 0.05


def test_the_transitions_become_events_of_the_live_session(tmp_path):
    from sessions.store import open_store
    store = open_store(data_dir=tmp_path)
    try:
        subject = store.create_subject({"code": "EA1", "body_mass_kg": 70, "foot_length_m": 0.26,
                                        "affected_side": "left"})
        sess = store.start_session(subject["id"], "r4", "kalman")
        hub = LiveHub(None)
        hub.on_estimation.append(session_recorder(store))
        seq, _ = _run(hub, "r4", 0.2, 0, estimate=True)
        seq, _ = _run(hub, "r4", 0.7, seq, estimate=False)
        _run(hub, "r4", 0.1, seq, estimate=True)
        events = [e for e in store.get_session(sess["id"])["events"]
                  if e["kind"].startswith("estimation")]
        assert [e["kind"] for e in events] == ["estimation_lost", "estimation_back"]
        lost, back = events
        assert lost["t_s"] is not None and back["t_s"] > lost["t_s"]
        assert back["payload"]["gap_s"] >= LOST_AFTER_S
    finally:
        store.close()
