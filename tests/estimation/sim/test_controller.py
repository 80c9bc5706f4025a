"""The simulated robot obeys commands between blocks.

References: the impedance law of eq. 3.5 in closed form on the emitted samples, the
protocol's phase table, the subject's modes (sec. 5.1), and the run's own determinism.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimation.model import MAX_TORQUE_NM
from estimation.sim import Simulation
from estimation.sim.controller import (
    FIELD_BV,
    FIELD_KV,
    FIELD_MODE,
    FIELD_PROTOCOL,
    ControllerError,
    check_torque_limit,
    control_torque_nm,
)
from estimation.sim.protocols import PROTOCOLS

DT = 0.0005


def _law(block: dict, start: int = 0) -> np.ndarray:
    """Eq. 3.5 on the emitted (measured) angle and velocity, saturated at 23 N m."""
    sl = slice(start, None)
    tau = control_torque_nm(block["kv_nm_per_rad"][sl], block["bv_nm_s_per_rad"][sl],
                            block["theta_ref_rad"][sl], block["theta_rad"][sl],
                            block["theta_dot_rad_s"][sl]) + block["tau_perturbation_nm"][sl]
    return np.clip(tau, -MAX_TORQUE_NM, MAX_TORQUE_NM)


def test_protocol_phases_are_reported_from_their_first_sample():
    sim = Simulation("mockup-test2", seed=0)
    sim.run_all()
    changes = sim.pop_controller_changes()
    table = PROTOCOLS["mockup-test2"].phase_table()
    assert [c.seq for c in changes] == [round(p["start_s"] / DT) for p in table]
    assert [c.kv_nm_per_rad for c in changes] == [30.0, 60.0, 90.0]
    assert {(c.mode, c.bv_nm_s_per_rad, c.protocol) for c in changes} == \
        {("passive", 5.0, "mockup-test2")}
    assert [c.phase for c in changes] == ["1", "2", "3"]
    assert sim.pop_controller_changes() == []


def test_phase_changes_inside_blocks_of_any_size_have_the_same_seq():
    whole = Simulation("ankle-test1", seed=2)
    whole.run_all()
    cut = Simulation("ankle-test1", seed=2)
    got = []
    while not cut.done:
        cut.step(777)
        got += cut.pop_controller_changes()
    assert got == whole.pop_controller_changes()
    assert [(c.seq, c.mode) for c in got] == [(0, "passive"), (24000, "active-1")]


@pytest.mark.parametrize("kv", [0.0, 60.0, 90.0])
def test_robot_torque_follows_the_commanded_kv_from_the_next_sample(kv):
    sim = Simulation("mockup-test2", seed=1)
    before = sim.step(3001)
    sim.pop_controller_changes()
    state = sim.command(kv_nm_per_rad=kv)
    after = sim.step(4000)
    # the state names the first sample under it, and only that sample on has the new gain
    assert state.seq == 3001 and state.t_s == pytest.approx(3001 * DT)
    assert sim.pop_controller_changes() == [state]
    assert after["t_s"][0] == pytest.approx(state.t_s)
    assert np.all(after["kv_nm_per_rad"] == kv) and np.all(after["bv_nm_s_per_rad"] == 5.0)
    assert np.all(before["kv_nm_per_rad"] == 30.0)
    # the robot torque is eq. 3.5 with the new K_v at every sample from the next one
    np.testing.assert_allclose(after["tau_robot_true_nm"], _law(after), rtol=0, atol=1e-9)
    np.testing.assert_allclose(after["tau_robot_true_nm"][0],
                               kv * (after["theta_ref_rad"][0] - after["theta_rad"][0])
                               - 5.0 * after["theta_dot_rad_s"][0], atol=1e-9)


def test_kv_zero_takes_the_robot_torque_to_a_fifth_of_kv_60():
    sim = Simulation("mockup-test2", seed=0)
    sim.step(1000)
    rms = {}
    for kv in (60.0, 0.0):
        sim.command(kv_nm_per_rad=kv)
        b = sim.step(8000)
        rms[kv] = float(np.sqrt(np.mean(b["tau_robot_nm"][2000:] ** 2)))
    assert rms[0.0] <= rms[60.0] / 5.0, rms


def test_the_subject_follows_the_commanded_mode():
    """Sec. 5.1: active-1 holds 0 rad, active-2 moves opposite the reference, active-3
    with it; passive has no voluntary torque."""
    out = {}
    for mode in ("passive", "active-1", "active-2", "active-3"):
        sim = Simulation("ankle-test1", seed=1)
        sim.step(1000)
        sim.command(mode=mode, kv_nm_per_rad=30.0)
        b = sim.step(16000)
        th, ref = b["theta_true_rad"][4000:], b["theta_ref_rad"][4000:]
        out[mode] = (th, ref, b["tau_voluntary_true_nm"][4000:])
        assert set(b["phase"]) == {mode}
    th, ref, vol = out["passive"]
    assert np.all(vol == 0.0) and np.corrcoef(th, ref)[0, 1] > 0.3
    th, ref, vol = out["active-1"]
    assert np.max(np.abs(th)) < 0.01 and np.max(np.abs(vol)) > 1.0
    th, ref, _ = out["active-2"]
    assert np.corrcoef(th, ref)[0, 1] < -0.8
    th, ref, _ = out["active-3"]
    assert np.corrcoef(th, ref)[0, 1] > 0.8
    assert np.sqrt(np.mean(th ** 2)) > 2 * np.sqrt(np.mean(out["passive"][0] ** 2))


def test_a_protocol_phase_followed_by_a_mode_command_switches_the_subject():
    sim = Simulation("ankle-test1", seed=3)
    sim.step(2000)
    assert sim.controller.mode == "passive" and sim.controller.protocol == "ankle-test1"
    st = sim.command(mode="active-2")
    assert (st.mode, st.kv_nm_per_rad, st.bv_nm_s_per_rad, st.protocol) == \
        ("active-2", 30.0, 5.0, None)
    b = sim.step(40000)       # past the protocol's end: manual control never ends
    assert len(b["t_s"]) == 40000 and not sim.done
    assert set(b["phase"]) == {"active-2"}


def test_stop_turns_the_torque_off_at_the_next_sample():
    sim = Simulation("mockup-test1", seed=0)
    sim.step(1234)
    st = sim.stop()
    b = sim.step(2000)
    assert (st.seq, st.mode, st.kv_nm_per_rad, st.bv_nm_s_per_rad) == (1234, "idle", 0.0, 0.0)
    assert np.all(b["tau_robot_true_nm"] == 0.0) and np.all(b["theta_ref_rad"] == 0.0)
    # idle takes no gains without a mode
    with pytest.raises(ControllerError) as exc:
        sim.command(kv_nm_per_rad=30.0)
    assert exc.value.field == FIELD_MODE
    with pytest.raises(ControllerError) as exc:
        sim.command(mode="idle", kv_nm_per_rad=30.0)
    assert exc.value.field == FIELD_KV
    st = sim.command(mode="passive", kv_nm_per_rad=30.0, bv_nm_s_per_rad=2.0)
    b = sim.step(100)
    np.testing.assert_allclose(b["tau_robot_true_nm"], _law(b), atol=1e-9)


@pytest.mark.parametrize("kwargs,field", [
    ({"kv_nm_per_rad": -1.0}, FIELD_KV), ({"kv_nm_per_rad": 150.5}, FIELD_KV),
    ({"kv_nm_per_rad": float("nan")}, FIELD_KV), ({"bv_nm_s_per_rad": 21.0}, FIELD_BV),
    ({"bv_nm_s_per_rad": -0.1}, FIELD_BV), ({"mode": "sprint"}, FIELD_MODE),
    ({"kv_nm_per_rad": True}, FIELD_KV),
])
def test_bad_commands_are_refused_naming_the_field_and_change_nothing(kwargs, field):
    sim = Simulation("mockup-test2", seed=0)
    sim.step(500)
    before = sim.controller
    with pytest.raises(ControllerError) as exc:
        sim.command(**kwargs)
    assert exc.value.field == field and field in str(exc.value)
    assert sim.controller == before
    assert [c.seq for c in sim.pop_controller_changes()] == [0]


def test_a_command_over_the_torque_limit_at_the_current_reference_is_refused():
    sim = Simulation("mockup-test2", seed=0)
    sim.step(1000)
    sim.stop()                   # the mock-up's spring takes the angle back towards 0
    sim.step(9000)               # t = 5 s: the thesis sine is at its 0.174 rad peak
    theta, w = float(sim._state[0]), float(sim._state[1])
    ref = 0.174 * np.sin(2 * np.pi * 0.25 * 10000 * DT)
    need = abs(150.0 * (ref - theta) - 5.0 * w)
    assert need > MAX_TORQUE_NM          # the reference makes K_v 150 too much here
    with pytest.raises(ControllerError) as exc:
        sim.command(mode="passive", kv_nm_per_rad=150.0)
    assert exc.value.field == FIELD_KV and "23 N m" in str(exc.value)
    assert sim.controller.mode == "idle"
    assert abs(60.0 * (ref - theta) - 5.0 * w) < MAX_TORQUE_NM
    assert sim.command(mode="passive", kv_nm_per_rad=60.0).kv_nm_per_rad == 60.0
    # the same check, pure: identification's 7.7 N m random torque counts
    assert check_torque_limit("identification", 5.0, 0.0, 0.0, 0.1, 0.0) == \
        pytest.approx(0.5 + 7.7)
    with pytest.raises(ControllerError):
        check_torque_limit("identification", 150.0, 0.0, 0.0, 0.11, 0.0)


def test_identification_mode_holds_zero_with_its_random_torque():
    sim = Simulation("ankle-test1", seed=0)
    sim.step(100)
    st = sim.command(mode="identification", kv_nm_per_rad=5.0, bv_nm_s_per_rad=0.0)
    b = sim.step(40000)          # one manual segment (20 s): its peak is 7.7 N m
    assert st.phase == "identification"
    assert np.all(b["theta_ref_rad"] == 0.0)
    assert np.max(np.abs(b["tau_perturbation_nm"])) == pytest.approx(7.7)
    np.testing.assert_allclose(b["tau_robot_true_nm"], _law(b), atol=1e-9)


def test_start_protocol_runs_it_from_the_next_sample():
    sim = Simulation("mockup-test2", seed=0)
    sim.step(100)
    sim.command(kv_nm_per_rad=10.0)
    sim.step(100)
    sim.pop_controller_changes()
    st = sim.start_protocol("mockup-test1")
    assert (st.seq, st.protocol, st.phase, st.kv_nm_per_rad) == (200, "mockup-test1", "1", 90.0)
    b = sim.step(24000 + 10)       # one pass of mockup-test1 (12 s) and past its end
    assert len(b["t_s"]) == 24000 and sim.done
    np.testing.assert_allclose(b["theta_ref_rad"][:5],
                               0.174 * np.sin(2 * np.pi * 0.25 * np.arange(5) * DT))
    for bad in ("no-such-protocol", "ankle-test1"):
        with pytest.raises(ControllerError) as exc:
            sim.start_protocol(bad)
        assert exc.value.field == FIELD_PROTOCOL


def test_hold_keeps_the_robot_running_after_the_protocol():
    sim = Simulation("mockup-test1", seed=0, hold=True)
    b = sim.step(24000 + 4000)
    assert len(b["t_s"]) == 28000 and not sim.done
    changes = sim.pop_controller_changes()
    assert [(c.seq, c.protocol, c.mode, c.kv_nm_per_rad) for c in changes] == \
        [(0, "mockup-test1", "passive", 90.0), (24000, None, "passive", 90.0)]
    np.testing.assert_allclose(b["theta_ref_rad"][24000:],
                               0.174 * np.sin(2 * np.pi * 0.25 * np.arange(24000, 28000) * DT),
                               atol=1e-12)


def test_commands_at_the_same_samples_give_the_same_run_whatever_the_blocks():
    def run(block: int) -> dict:
        sim = Simulation("ankle-test2", seed=7)
        parts = []
        for seq, cmd in ((3000, {"mode": "active-2"}), (9000, {"kv_nm_per_rad": 40.0}),
                         (15000, {"mode": "active-3", "bv_nm_s_per_rad": 3.0})):
            while sim.samples_produced < seq:
                parts.append(sim.step(min(block, seq - sim.samples_produced)))
            sim.command(**cmd)
        parts.append(sim.step(5000))
        return {c: np.concatenate([p[c] for p in parts]) for c in ("theta_rad", "tau_robot_nm")}

    a, b = run(200), run(1333)
    for c in a:
        np.testing.assert_array_equal(a[c], b[c])
