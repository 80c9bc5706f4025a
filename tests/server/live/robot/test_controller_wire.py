"""The controller's JSON on the wire (docs/protocol.md): state messages, commands, answers."""

from __future__ import annotations

import json

import pytest

from estimation.sim import Simulation
from estimation.sim.controller import ControllerError, ControllerState
from server.live.robot import controller as wc

STATE = ControllerState(48000, 24.0, "active-2", 60.0, 5.0, None, "active-2")


def test_state_message_has_the_documented_fields_and_round_trips():
    raw = wc.controller_message("r1", STATE, True)
    obj = json.loads(raw)
    assert obj == {"v": 1, "type": "controller", "robot_id": "r1", "seq": 48000, "t_s": 24.0,
                   "mode": "active-2", "k_v_nm_per_rad": 60.0, "b_v_nm_s_per_rad": 5.0,
                   "protocol": None, "phase": "active-2", "accepts_commands": True}
    assert tuple(obj) == wc.STATE_FIELDS
    parsed = wc.parse_controller(raw, robot_id="r1")
    assert parsed == obj
    assert wc.state_from_fields(parsed) == STATE
    # a message made from the parsed dict is the same bytes
    assert wc.controller_message("r1", parsed, True) == raw


@pytest.mark.parametrize("change,field", [
    ({"v": 2}, "v"), ({"type": "status"}, "type"), ({"robot_id": "a/b"}, "robot_id"),
    ({"seq": -1}, "seq"), ({"seq": 1.5}, "seq"), ({"seq": True}, "seq"),
    ({"t_s": "x"}, "t_s"), ({"mode": "run"}, "mode"), ({"k_v_nm_per_rad": -3}, "k_v_nm_per_rad"),
    ({"b_v_nm_s_per_rad": None}, "b_v_nm_s_per_rad"), ({"protocol": 3}, "protocol"),
    ({"phase": 7}, "phase"), ({"accepts_commands": "yes"}, "accepts_commands"),
])
def test_a_bad_state_message_is_refused_naming_the_field(change, field):
    obj = {**json.loads(wc.controller_message("r1", STATE, False)), **change}
    with pytest.raises(wc.ControllerMessageError) as exc:
        wc.parse_controller(json.dumps(obj).encode())
    assert exc.value.field == field


def test_state_message_for_another_robot_or_not_json_is_refused():
    with pytest.raises(wc.ControllerMessageError) as exc:
        wc.parse_controller(wc.controller_message("r1", STATE, True), robot_id="r2")
    assert exc.value.field == "robot_id"
    for bad in (b"\xff\xfe", b"{", b"[1]", b"NaN"):
        with pytest.raises(wc.ControllerMessageError) as exc:
            wc.parse_controller(bad)
        assert exc.value.field == "payload"


@pytest.mark.parametrize("payload,expected", [
    ({"v": 1, "k_v_nm_per_rad": 60}, wc.Command("set", None, 60.0, None)),
    ({"v": 1, "mode": "active-2", "k_v_nm_per_rad": 60, "b_v_nm_s_per_rad": 5},
     wc.Command("set", "active-2", 60.0, 5.0)),
    ({"v": 1, "b_v_nm_s_per_rad": 20}, wc.Command("set", None, None, 20.0)),
    ({"v": 1, "k_v_nm_per_rad": 0}, wc.Command("set", None, 0.0, None)),
    ({"v": 1, "k_v_nm_per_rad": 150}, wc.Command("set", None, 150.0, None)),
    ({"v": 1, "mode": "idle"}, wc.Command("set", "idle")),
    ({"v": 1, "protocol": "ankle-test1"}, wc.Command("protocol", protocol="ankle-test1")),
    ({"v": 1, "stop": True}, wc.Command("stop")),
])
def test_good_commands_parse_and_round_trip(payload, expected):
    cmd = wc.parse_command(json.dumps(payload).encode(), protocols=["ankle-test1"])
    assert cmd == expected
    assert wc.parse_command(cmd.to_json()) == cmd


@pytest.mark.parametrize("payload,field", [
    (b"not json", "payload"), (b"\xc3\x28", "payload"), (b"[1, 2]", "payload"),
    (b'"k_v"', "payload"), (b"", "payload"), (b'{"v": 1}', "payload"),
    (b'{"k_v_nm_per_rad": 60}', "v"), (b'{"v": 2, "k_v_nm_per_rad": 60}', "v"),
    (b'{"v": true, "k_v_nm_per_rad": 60}', "v"),
    (b'{"v": 1, "k_v_nm_per_rad": -1}', "k_v_nm_per_rad"),
    (b'{"v": 1, "k_v_nm_per_rad": 150.01}', "k_v_nm_per_rad"),
    (b'{"v": 1, "k_v_nm_per_rad": "60"}', "k_v_nm_per_rad"),
    (b'{"v": 1, "k_v_nm_per_rad": NaN}', "payload"),
    (b'{"v": 1, "b_v_nm_s_per_rad": 20.5}', "b_v_nm_s_per_rad"),
    (b'{"v": 1, "b_v_nm_s_per_rad": -0.5}', "b_v_nm_s_per_rad"),
    (b'{"v": 1, "mode": "sprint"}', "mode"), (b'{"v": 1, "mode": 3}', "mode"),
    (b'{"v": 1, "protocol": "nope"}', "protocol"), (b'{"v": 1, "protocol": ""}', "protocol"),
    (b'{"v": 1, "protocol": "ankle-test1", "k_v_nm_per_rad": 3}', "k_v_nm_per_rad"),
    (b'{"v": 1, "stop": false}', "stop"), (b'{"v": 1, "stop": true, "mode": "idle"}', "mode"),
    (b'{"v": 1, "kv": 60}', "kv"),
])
def test_bad_commands_are_refused_naming_the_field(payload, field):
    with pytest.raises(wc.CommandError) as exc:
        wc.parse_command(payload, protocols=["ankle-test1"])
    assert exc.value.field == field
    answer, state = wc.answer_command("r1", payload, lambda cmd: STATE,
                                      protocols=["ankle-test1"])
    obj = json.loads(answer)
    assert state is None and obj["ok"] is False and obj["field"] == field
    assert field in obj["error"]
    assert wc.parse_answer(answer) == obj


def test_answer_command_drives_a_simulation_and_never_raises():
    sim = Simulation("mockup-test2", seed=0)
    sim.step(100)

    def apply(cmd: wc.Command) -> ControllerState:
        if cmd.kind == "stop":
            return sim.stop()
        if cmd.kind == "protocol":
            return sim.start_protocol(cmd.protocol)
        return sim.command(cmd.mode, cmd.kv_nm_per_rad, cmd.bv_nm_s_per_rad)

    answer, state = wc.answer_command("r1", b'{"v":1,"k_v_nm_per_rad":60}', apply)
    obj = json.loads(answer)
    assert obj["ok"] is True and obj["k_v_nm_per_rad"] == 60.0 and obj["seq"] == 100
    assert obj["accepts_commands"] is True and state == sim.controller
    # the robot's own refusal (another set-up's protocol) comes back as an answer
    obj = json.loads(wc.answer_command("r1", b'{"v":1,"protocol":"ankle-test1"}', apply)[0])
    assert obj == {"ok": False, "field": "protocol", "error": obj["error"]}
    assert "ankle" in obj["error"]

    def broken(cmd):
        raise RuntimeError("driver fell over")
    obj = json.loads(wc.answer_command("r1", b'{"v":1,"stop":true}', broken)[0])
    assert obj["ok"] is False and "driver fell over" in obj["error"]

    def refusing(cmd):
        raise ControllerError("k_v_nm_per_rad", "k_v_nm_per_rad: over the torque limit")
    obj = json.loads(wc.answer_command("r1", b'{"v":1,"k_v_nm_per_rad":10}', refusing)[0])
    assert obj["field"] == "k_v_nm_per_rad"


def test_parse_answer_refuses_what_is_not_an_answer():
    for bad in (b'{"k": 1}', b'{"ok": false}', b"x"):
        with pytest.raises(wc.ControllerMessageError):
            wc.parse_answer(bad)


def test_a_driver_datagram_becomes_a_state_that_takes_no_commands():
    raw = b'{"v": 1, "seq": 120, "t_s": 0.06, "mode": "passive", "k_v_nm_per_rad": 30, ' \
          b'"b_v_nm_s_per_rad": 5}'
    got = wc.driver_state(raw, "hw-1")
    assert got == {"v": 1, "type": "controller", "robot_id": "hw-1", "seq": 120, "t_s": 0.06,
                   "mode": "passive", "k_v_nm_per_rad": 30.0, "b_v_nm_s_per_rad": 5.0,
                   "protocol": None, "phase": "passive", "accepts_commands": False}
    with_id = json.loads(raw) | {"robot_id": "hw-1", "accepts_commands": True}
    assert wc.driver_state(json.dumps(with_id), "hw-1")["accepts_commands"] is False
    for bad, field in ((json.loads(raw) | {"robot_id": "other"}, "robot_id"),
                       (json.loads(raw) | {"k_v_nm_per_rad": -1}, "k_v_nm_per_rad"),
                       ({k: v for k, v in json.loads(raw).items() if k != "seq"}, "seq")):
        with pytest.raises(wc.ControllerMessageError) as exc:
            wc.driver_state(json.dumps(bad), "hw-1")
        assert exc.value.field == field


def test_the_robot_checks_ramp_goes_with_its_protocol_only():
    from server.live.robot import controller as wcm
    cmd = wcm.parse_command({"v": 1, "protocol": "robot-check", "ramp_nm_per_s": 0.64})
    assert (cmd.protocol, cmd.ramp_nm_per_s) == ("robot-check", 0.64)
    assert wcm.parse_command(cmd.to_json()) == cmd
    for body, field in (({"v": 1, "protocol": "mockup-test2", "ramp_nm_per_s": 1}, "ramp"),
                        ({"v": 1, "mode": "passive", "ramp_nm_per_s": 1}, "ramp"),
                        ({"v": 1, "protocol": "robot-check", "ramp_nm_per_s": 50}, "ramp"),
                        ({"v": 1, "protocol": "robot-check", "ramp_nm_per_s": "x"}, "ramp")):
        with pytest.raises(wcm.CommandError, match="ramp_nm_per_s") as exc:
            wcm.parse_command(body)
        assert exc.value.field == "ramp_nm_per_s", field
