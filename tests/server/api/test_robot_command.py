"""POST /api/v1/robots/{id}/command against a real simulated controller over loopback Zenoh:
roles, audit, the robot's acknowledged state, 409 (also the robot's own refusal), 422
naming the field, 504."""

from __future__ import annotations

import json
import socket
import time

import pytest

from estimation.sim.controller import ControllerState
from server.live.robot import controller as wc
from server.live.robot.command_client import ControllerClient
from server.live.robot.robot_control import ControllerEndpoint, SimController
from server.live.robot.robot_sim import SimSource
from server.live.transport.zenoh_config import open_session

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def zenoh_robot(app):
    """A simulated robot's controller (``cmd-1``) and the app's client, two peer sessions."""
    ep = f"tcp/127.0.0.1:{_free_port()}"
    service = open_session("peer", listen=[ep])
    robot = open_session("peer", connect=[ep])
    ctl = SimController(SimSource("mockup-test2"))
    ctl.prime()
    endpoint = ControllerEndpoint(robot, "cmd-1", ctl)
    client = ControllerClient(service)
    app.state.talus_controller_client = client
    deadline = time.monotonic() + 10
    while client.latest("cmd-1") is None and time.monotonic() < deadline:
        endpoint.flush(force=True)
        time.sleep(0.05)
    yield {"ctl": ctl, "endpoint": endpoint, "robot": robot, "service": service,
           "client": client}
    del app.state.talus_controller_client
    client.close()
    endpoint.close()
    robot.close()
    service.close()


def _audit(store, target):
    return [e for e in store.audit_entries(200) if e["action"] == "command"
            and e["target"] == target]


@pytest.mark.parametrize("role", ["therapist", "admin"])
def test_a_therapist_or_admin_command_is_taken_acknowledged_and_audited(
        client, auth, store, zenoh_robot, role):
    ctl = zenoh_robot["ctl"]
    before = len(_audit(store, "robot:cmd-1"))
    r = client.post("/api/v1/robots/cmd-1/command", headers=auth[role],
                    json={"mode": "passive", "k_v_nm_per_rad": 60})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["ok"] is True and body["k_v_nm_per_rad"] == 60.0 and body["mode"] == "passive"
    assert isinstance(body["seq"], int) and body["robot_id"] == "cmd-1"
    # the robot's own controller says the same, from that seq
    state = ctl.current()
    assert (state.seq, state.kv_nm_per_rad) == (body["seq"], 60.0)
    entries = _audit(store, "robot:cmd-1")
    assert len(entries) == before + 1
    assert entries[0]["detail"]["outcome"] == "answered" and entries[0]["detail"]["ok"] is True
    assert entries[0]["detail"]["command"]["k_v_nm_per_rad"] == 60
    assert entries[0]["username"] == f"{role}-1"
    # and the last state is served to any role
    got = client.get("/api/v1/robots/cmd-1/controller", headers=auth["clinician"]).json()
    assert got["k_v_nm_per_rad"] == 60.0 and got["accepts_commands"] is True


def test_a_clinician_may_not_command(client, auth, store, zenoh_robot):
    before = zenoh_robot["ctl"].current()
    n = len(_audit(store, "robot:cmd-1"))
    r = client.post("/api/v1/robots/cmd-1/command", headers=auth["clinician"],
                    json={"k_v_nm_per_rad": 10})
    assert r.status_code == 403
    r = client.post("/api/v1/robots/cmd-1/command", json={"k_v_nm_per_rad": 10})
    assert r.status_code == 401
    assert zenoh_robot["ctl"].current() == before
    assert len(_audit(store, "robot:cmd-1")) == n


@pytest.mark.parametrize("body,field", [
    ({"k_v_nm_per_rad": -1}, "k_v_nm_per_rad"), ({"k_v_nm_per_rad": 151}, "k_v_nm_per_rad"),
    ({"b_v_nm_s_per_rad": 25}, "b_v_nm_s_per_rad"), ({"mode": "sprint"}, "mode"),
    ({"v": 2, "k_v_nm_per_rad": 3}, "v"), ({"kv": 3}, "kv"),
])
def test_bad_commands_are_422_naming_the_field(client, auth, zenoh_robot, body, field):
    r = client.post("/api/v1/robots/cmd-1/command", headers=auth["therapist"], json=body)
    assert r.status_code == 422
    assert any(field in d["loc"] for d in r.json()["detail"]), r.json()


def test_the_robots_own_refusal_is_409_naming_its_field(client, auth, store, zenoh_robot):
    """A valid request the robot refuses is a conflict with its state, not a bad body."""
    r = client.post("/api/v1/robots/cmd-1/command", headers=auth["therapist"],
                    json={"protocol": "ankle-test1"})       # the ankle set-up, not the mock-up
    assert r.status_code == 409
    d = r.json()["detail"]
    assert d.startswith("robot cmd-1 refused the command: ") and d.endswith("(field protocol)")
    assert _audit(store, "robot:cmd-1")[0]["detail"]["ok"] is False


def test_a_robot_that_takes_no_commands_is_409(client, auth, store, zenoh_robot):
    r = client.post("/api/v1/robots/nobody-here/command", headers=auth["therapist"],
                    json={"k_v_nm_per_rad": 10})
    assert r.status_code == 409
    # a robot whose controller state says it takes none (a bridge, say)
    pub = zenoh_robot["robot"].declare_publisher(wc.CONTROLLER_KEY.format(robot_id="bridged"))
    client_z = zenoh_robot["client"]
    deadline = time.monotonic() + 10
    while client_z.latest("bridged") is None and time.monotonic() < deadline:
        pub.put(wc.controller_message(
            "bridged", ControllerState(5, 0.0025, "passive", 30.0, 5.0, None, "passive"), False))
        time.sleep(0.05)
    r = client.post("/api/v1/robots/bridged/command", headers=auth["therapist"],
                    json={"k_v_nm_per_rad": 10})
    assert r.status_code == 409 and "takes no commands" in r.json()["detail"]
    assert _audit(store, "robot:bridged")[0]["detail"]["outcome"] == "no_robot"


def test_a_robot_that_does_not_answer_is_504(client, auth, zenoh_robot):
    def silent(query) -> None:
        time.sleep(1.5)        # answers nothing, too late
    q = zenoh_robot["robot"].declare_queryable(wc.COMMAND_KEY.format(robot_id="mute"), silent)
    try:
        time.sleep(0.2)
        r = client.post("/api/v1/robots/mute/command", headers=auth["therapist"],
                        json={"k_v_nm_per_rad": 10})
        assert r.status_code == 504
    finally:
        q.undeclare()


def test_controllers_lists_the_last_states(client, auth, zenoh_robot):
    got = client.get("/api/v1/robots/controllers", headers=auth["clinician"]).json()
    assert got["cmd-1"]["type"] == "controller"
    assert json.loads(wc.controller_message("cmd-1", got["cmd-1"], True))["robot_id"] == "cmd-1"
