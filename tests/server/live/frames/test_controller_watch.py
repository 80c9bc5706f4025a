"""The worker's view of a robot's controller: phases to the sample, K_v and mode alerts.

The reference is the simulator's own controller log: states stamped with the first sample
under them, and the samples' ``t_s`` from the same run.
"""

from __future__ import annotations

import numpy as np

from estimation.sim import Simulation
from estimation.sim.controller import ControllerState
from server.live.frames.controller_watch import ALERT_KV, ALERT_MODE, ControllerWatch
from server.live.robot import controller as wc


def _watch():
    phases, alerts = [], []
    w = ControllerWatch("r1", alert=lambda *a: alerts.append(a),
                        phase=lambda sid, st, seq, t, new: phases.append((sid, st, seq, t, new)))
    return w, phases, alerts


def _msg(state: ControllerState) -> bytes:
    return wc.controller_message("r1", state, True)


def _run(sim: Simulation, w: ControllerWatch, n: int, frame: int = 20, send_early=True):
    """Simulate ``n`` samples; give the watch the frames and the state messages (before
    their samples with ``send_early``, one frame after them otherwise)."""
    t_all = []
    late = []
    for _ in range(n // frame):
        block = sim.step(frame)
        first = sim.samples_produced - frame
        changes = sim.pop_controller_changes()
        if send_early:
            for st in changes:
                w.on_message(_msg(st))
        w.on_frame(first, block["t_s"])
        for st in late:
            w.on_message(_msg(st))
        late = [] if send_early else changes
        t_all.append(block["t_s"])
    return np.concatenate(t_all)


def test_phases_start_at_the_sample_the_robot_names_early_or_late():
    for early in (True, False):
        sim = Simulation("mockup-test2", seed=0)
        w, phases, _ = _watch()
        _run(sim, w, 1000, send_early=early)        # before any session
        w.set_session(7, None)
        t0 = _run(sim, w, 1000, send_early=early)
        sim.command(kv_nm_per_rad=60.0)             # at seq 2000
        t1 = _run(sim, w, 3000, send_early=early)
        sim.command(mode="passive", kv_nm_per_rad=45.0, bv_nm_s_per_rad=2.0)  # seq 5000
        t2 = _run(sim, w, 1000, send_early=early)
        got = [(sid, st.kv_nm_per_rad, st.bv_nm_s_per_rad, seq, t, new)
               for sid, st, seq, t, new in phases]
        assert got == [(7, 30.0, 5.0, 1000, t0[0], True), (7, 60.0, 5.0, 2000, t1[0], True),
                       (7, 45.0, 2.0, 5000, t2[0], True)], early
        assert phases[0][1].protocol == "mockup-test2" and phases[1][1].protocol is None


def test_protocol_phase_boundaries_are_recorded_at_their_samples():
    sim = Simulation("ankle-test1", seed=1)
    w, phases, _ = _watch()
    w.set_session(3, None)
    t = _run(sim, w, 30000, frame=40)
    assert [(st.mode, seq) for _, st, seq, _, _ in phases] == [("passive", 0), ("active-1", 24000)]
    assert phases[1][3] == t[24000]


def test_a_repeat_records_nothing_and_a_state_before_the_session_opens_it():
    w, phases, _ = _watch()
    st = ControllerState(100, 0.05, "active-2", 60.0, 5.0, None, "active-2")
    w.on_message(_msg(st))
    w.on_frame(0, np.arange(200) * 0.0005)
    w.set_session(1, None)
    w.on_frame(200, (200 + np.arange(20)) * 0.0005)
    for _ in range(3):
        assert w.on_message(_msg(st)) is None          # once-a-second repeats
        w.on_frame(220, (220 + np.arange(20)) * 0.0005)
    assert [(seq, s.mode, s.kv_nm_per_rad) for _, s, seq, _, _ in phases] == \
        [(200, "active-2", 60.0)]
    assert w.state_at(150) == st and w.state_at(50) is None
    assert w.status()["mode"] == "active-2"


def test_kv_above_the_session_limit_raises_and_clears():
    w, _, alerts = _watch()
    w.set_session(1, 50.0)
    w.on_message(_msg(ControllerState(0, 0.0, "passive", 30.0, 5.0, None, "passive")))
    assert alerts == []
    w.on_message(_msg(ControllerState(10, 0.005, "passive", 60.0, 5.0, None, "passive")))
    assert [(a[0], a[1], a[4], a[5]) for a in alerts] == [(ALERT_KV, "raised", 60.0, 50.0)]
    w.on_message(_msg(ControllerState(20, 0.01, "passive", 55.0, 5.0, None, "passive")))
    assert len(alerts) == 1                              # still above: no new alert
    w.on_message(_msg(ControllerState(30, 0.015, "passive", 40.0, 5.0, None, "passive")))
    assert [(a[0], a[1]) for a in alerts][-1] == (ALERT_KV, "cleared")
    w.on_message(_msg(ControllerState(40, 0.02, "passive", 90.0, 5.0, None, "passive")))
    w.set_session(None, None)                            # session ends: no limit
    assert [(a[0], a[1]) for a in alerts][-2:] == [(ALERT_KV, "raised"), (ALERT_KV, "cleared")]


def test_mode_change_outside_a_session_raises_until_a_session_starts():
    w, _, alerts = _watch()
    w.on_message(_msg(ControllerState(0, 0.0, "passive", 30.0, 5.0, "p", "1")))
    w.on_message(_msg(ControllerState(5, 0.0, "passive", 40.0, 5.0, None, "passive")))
    assert alerts == []                                  # a gain change is not a mode change
    w.on_message(_msg(ControllerState(10, 0.005, "active-3", 40.0, 5.0, None, "active-3")))
    assert [(a[0], a[1]) for a in alerts] == [(ALERT_MODE, "raised")]
    assert "passive" in alerts[0][-1] and "active-3" in alerts[0][-1]
    w.set_session(4, None)
    assert [(a[0], a[1]) for a in alerts] == [(ALERT_MODE, "raised"), (ALERT_MODE, "cleared")]
    w.on_message(_msg(ControllerState(20, 0.01, "active-1", 40.0, 5.0, None, "active-1")))
    assert len(alerts) == 2                              # inside a session: no alert


def test_a_protocols_own_phases_raise_no_mode_alert():
    w, _, alerts = _watch()
    sim = Simulation("ankle-test1", seed=0, loop=True)
    _run(sim, w, 50000, frame=200)                        # passive -> active-1 -> passive ...
    assert [st.mode for st in w.states] == ["passive", "active-1", "passive"]
    assert alerts == []
    sim.command(mode="active-3")
    _run(sim, w, 400)
    assert [(a[0], a[1]) for a in alerts] == [(ALERT_MODE, "raised")]


def test_bad_messages_are_counted_not_raised():
    w, phases, alerts = _watch()
    for bad in (b"x", b"{}", _msg(ControllerState(0, 0, "idle", 0, 0)).replace(b"r1", b"r2")):
        assert w.on_message(bad) is None
    assert w.rejected == 3 and w.status() is None and not phases and not alerts


def test_the_same_mode_and_gains_under_a_new_label_is_recorded_but_opens_no_phase():
    w, phases, _ = _watch()
    w.set_session(2, None)
    w.on_message(_msg(ControllerState(0, 0.0, "passive", 30.0, 5.0, "ankle-test3", "passive")))
    w.on_frame(0, np.arange(100) * 0.0005)
    w.on_message(_msg(ControllerState(100, 0.05, "passive", 30.0, 5.0, None, "passive")))
    w.on_message(_msg(ControllerState(150, 0.075, "active-1", 30.0, 5.0, None, "active-1")))
    w.on_frame(100, (100 + np.arange(100)) * 0.0005)
    assert [(seq, st.protocol, st.mode, new) for _, st, seq, _, new in phases] == \
        [(0, "ankle-test3", "passive", True), (100, None, "passive", False),
         (150, None, "active-1", True)]


def test_the_clock_keeps_a_frames_times_whether_they_can_change_or_not():
    """A frame's read-only times (a view of its bytes) are kept as they are; writable ones
    are copied, so changing the caller's array later changes no recorded time."""
    w = ControllerWatch("r1")
    w.set_session(7, None)
    frozen = np.frombuffer((np.arange(10) * 0.0005).tobytes())
    w.on_frame(0, frozen, 1.0)
    mine = (10 + np.arange(10)) * 0.0005
    w.on_frame(10, mine, 1.0)
    mine[:] = -1.0
    assert w.time_of(3) == 3 * 0.0005 + 1.0 and w.time_of(12) == 12 * 0.0005 + 1.0
    assert w.time_of(20) is None


def test_without_a_session_the_clock_keeps_no_times():
    """The times place states within a session only: none are kept before one, and the
    session's states are placed from its first frame on (the phase gets that frame's time)."""
    phases = []
    w = ControllerWatch("r1", phase=lambda *a: phases.append(a))
    w.on_frame(0, np.arange(10) * 0.0005)
    assert w.time_of(3) is None and w._end_seq == 10
    w.on_message(_msg(ControllerState(5, 0.0025, "passive", 10.0, 1.0)))
    assert phases == []
    w.set_session(3, None)
    w.on_frame(10, (10 + np.arange(10)) * 0.0005)
    assert w.time_of(12) == 12 * 0.0005 and w.time_of(3) is None
    assert len(phases) == 1 and phases[0][0] == 3 and phases[0][2] == 10
    assert phases[0][3] == 10 * 0.0005
