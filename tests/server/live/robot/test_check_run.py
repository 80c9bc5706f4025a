"""The robot check recorded from a streaming robot (server.live.robot.check_run) over loopback
Zenoh: a real simulated robot with a subject (ankle-test3, a tenth of the thesis's
friction) paced ten times faster than real time; a stop mid-check and lost samples give a
failed run and store nothing."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from server.live.robot.check_run import CheckRun
from server.live.robot.command_client import ControllerClient
from server.live.robot.robot_control import ControllerEndpoint, SimController
from server.live.robot.robot_sim import RobotPublisher, SimSource, publish_paced
from server.live.transport.zenoh_config import open_session
from sessions.store import open_store

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

ROBOT = "rc-1"
SPEED = 10.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Dropping(RobotPublisher):
    """A robot whose link loses frames ``lose`` (frame numbers): lost samples."""

    lose: tuple[int, ...] = ()

    def put(self, payload: bytes) -> None:
        if self.frames in self.lose:
            self.frames += 1
            return
        super().put(payload)


@pytest.fixture
def robot(tmp_path):
    ep = f"tcp/127.0.0.1:{_free_port()}"
    service = open_session("peer", listen=[ep])
    session = open_session("peer", connect=[ep])
    ctl = SimController(SimSource("ankle-test3", loop=True, friction_scale=0.1))
    endpoint = ControllerEndpoint(session, ROBOT, ctl)
    pub = _Dropping(session, ROBOT, cache_s=0, samples_per_frame=20)
    stop = threading.Event()
    t = threading.Thread(target=publish_paced, args=(pub, ctl), daemon=True, kwargs=dict(
        samples_per_frame=20, stop=stop, on_frame=endpoint.on_frame,
        clock=lambda: SPEED * time.perf_counter(),
        sleep=lambda s: time.sleep(s / SPEED)))
    t.start()
    client = ControllerClient(service)
    deadline = time.monotonic() + 10
    while client.latest(ROBOT) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    store = open_store(tmp_path / "data")
    yield {"service": service, "client": client, "store": store, "ctl": ctl, "pub": pub}
    stop.set()
    t.join(5)
    client.close()
    endpoint.close()
    pub.close()
    session.close()
    service.close()


def _run(robot) -> CheckRun:
    run = CheckRun(robot["service"], robot["client"], robot["store"], ROBOT, 0.64)
    ok, why = run.start_on_robot()
    assert ok, why
    run.start()
    return run


def test_a_whole_check_is_stored_with_source_robot(robot):
    run = _run(robot)
    run.join(run.duration_s / SPEED + 30)
    assert run.status == "done", run.error
    checks = robot["store"].list_robot_checks(ROBOT)
    assert [c["source"] for c in checks] == ["robot"]
    f = checks[0]["result"]["friction"]
    for way in ("+", "-"):
        assert f[way]["static_nm"] == pytest.approx(0.388, rel=0.05)
    # back to the subject, idle
    assert robot["ctl"].current().mode == "idle" and robot["ctl"].sim.subject is not None


def test_a_stop_mid_check_fails_and_stores_nothing(robot):
    run = _run(robot)
    deadline = time.monotonic() + 20
    while run.phase != "ramp-down" and time.monotonic() < deadline:
        time.sleep(0.01)
    robot["client"].command(ROBOT, b'{"v":1,"stop":true}')
    run.join(run.duration_s / SPEED + 30)
    assert run.status == "failed"
    assert "'ramp-down' phase" in run.error and "nothing stored" in run.error
    assert robot["store"].list_robot_checks(ROBOT) == []


def test_lost_samples_fail_and_store_nothing(robot):
    pub = robot["pub"]
    pub.lose = (pub.frames + 1500,)       # a frame of the sweep (15 s in), 20 samples
    run = _run(robot)
    run.join(run.duration_s / SPEED + 30)
    assert run.status == "failed"
    assert "lost samples: 20 of the check's" in run.error
    assert robot["store"].list_robot_checks(ROBOT) == []
