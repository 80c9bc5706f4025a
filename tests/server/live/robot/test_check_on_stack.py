"""The daily robot check run on the streaming simulated robot of ``talus serve --simulate``,
started through the API: a new version, source ``robot``, that reads the robot's true
friction each way and its gravity torque."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request

import pytest

from tests.browser._stack import ARTIFACTS, api_get, api_token, running_stack

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def _post(base: str, path: str, token: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(base + "/api/v1" + path, data=json.dumps(body).encode(),
                                 headers={"Authorization": f"Bearer {token}",
                                          "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


def test_the_robot_check_on_the_streaming_robot_reads_its_friction_and_gravity():
    from estimation.identify.robot_check import default_robot_profile, gravity_of
    from estimation.sim.plant import THESIS_FRICTION
    from server.cli.stack import FRICTION_SCALE, SIM_ROBOT
    with running_stack(log_name="stack-robot-check.log") as (base, _data):
        token = api_token(base)
        # the robot answers commands once its controller is up
        deadline = time.monotonic() + 60
        while True:
            code, got = _post(base, f"/robots/{SIM_ROBOT}/checks", token, {"on_robot": True})
            if code != 409 or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        assert code == 202, got
        assert got["status"] == "running" and got["phase"] == "park-low"
        assert got["ramp_nm_per_s"] == pytest.approx(
            (THESIS_FRICTION.static_nm * FRICTION_SCALE + 0.125) / 0.8, abs=0.01)
        # a second start while it runs is refused
        again, msg = _post(base, f"/robots/{SIM_ROBOT}/checks", token, {"on_robot": True})
        assert again == 409 and "already runs" in msg["detail"]
        seen = set()
        deadline = time.monotonic() + got["duration_s"] + 40
        while time.monotonic() < deadline:
            run = api_get(base, f"/robots/{SIM_ROBOT}/checks/run", token)
            seen.add(run["phase"])
            if run["status"] in ("done", "failed"):
                break
            time.sleep(0.5)
        assert run["status"] == "done", run
        assert {"ramp-up", "ramp-down", "sweep"} <= seen
        checks = api_get(base, f"/robots/{SIM_ROBOT}/checks", token)
        assert checks[-1]["source"] == "robot" and checks[-1]["id"] == run["check"]["id"]
        result = checks[-1]["result"]
        (ARTIFACTS / "robot-check-stack.json").write_text(json.dumps(checks[-1], indent=1))
        for way in ("+", "-"):
            f = result["friction"][way]
            assert f["coulomb_nm"] == pytest.approx(
                THESIS_FRICTION.coulomb_nm * FRICTION_SCALE, rel=0.05), way
            assert f["static_nm"] == pytest.approx(
                THESIS_FRICTION.static_nm * FRICTION_SCALE, rel=0.05), way
        assert result["gravity_torque_nm"] == pytest.approx(
            gravity_of(default_robot_profile()), abs=0.1)
        # the robot went back to its subject, idle
        state = api_get(base, f"/robots/{SIM_ROBOT}/controller", token)
        assert state["mode"] == "idle" and state["protocol"] is None
        audit = api_get(base, "/audit?action=robot_check_start", token)
        assert any(a["target"] == f"robot:{SIM_ROBOT}" for a in audit)
