"""The daily robot check over the API: run on the simulated robot or from an uploaded
recording, stored as versions with the difference from the last, read by any role.

The simulated robot's friction is known (the thesis's, or scaled, or stronger one way), so
the check must recover it each way within 5 % and the foot-plate's gravity torque within
0.1 N m."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from estimation.identify.robot_check import gravity_of, simulate_robot_check
from estimation.profile import MOCKUP_PROFILE
from sessions.recording_csv import format_bytes

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _within(result, static_true, coulomb_true, asym=0.0):
    f = result["friction"]
    for way, k in (("+", 1.0 + asym), ("-", 1.0 - asym)):
        assert f[way]["static_nm"] == pytest.approx(static_true * k, rel=0.05)
        assert f[way]["coulomb_nm"] == pytest.approx(coulomb_true * k, rel=0.05)
    assert abs(result["gravity_torque_nm"] - gravity_of(MOCKUP_PROFILE)) < 0.1


def test_checks_recover_the_robot_and_keep_its_history(client, auth):
    robot = "robot-check-1"
    fr = MOCKUP_PROFILE.friction
    r = client.post(f"/api/v1/robots/{robot}/checks", json={"simulate": {"seed": 2}},
                    headers=auth["therapist"])
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["version"] == 1 and first["source"] == "simulated"
    assert first["result"]["difference"] == {}
    _within(first["result"], fr.static_nm, fr.coulomb_nm)
    # the grease has gone cold: friction 25 % up, and 20 % stronger in dorsiflexion
    r = client.post(f"/api/v1/robots/{robot}/checks",
                    json={"simulate": {"seed": 3, "friction_scale": 1.25,
                                       "friction_asymmetry": 0.2}}, headers=auth["admin"])
    assert r.status_code == 201, r.text
    second = r.json()["result"]
    _within(second, 1.25 * fr.static_nm, 1.25 * fr.coulomb_nm, asym=0.2)
    d = second["difference"]
    assert d["friction+.static_nm"] == pytest.approx(1.25 * 1.2 * fr.static_nm
                                                      - first["result"]["friction"]["+"]
                                                      ["static_nm"], abs=0.25)
    # (plantarflexion: 1.25 x 0.8, back where it was)
    assert abs(d["friction-.coulomb_nm"]) < 0.1 < d["friction+.coulomb_nm"]
    # any role reads the history; a clinician may not run a check
    r = client.get(f"/api/v1/robots/{robot}/checks", headers=auth["clinician"])
    assert r.status_code == 200 and [c["version"] for c in r.json()] == [1, 2]
    r = client.post(f"/api/v1/robots/{robot}/checks", json={"simulate": {}},
                    headers=auth["clinician"])
    assert r.status_code == 403


@pytest.mark.parametrize("body", [{"simulate": {"friction_scale": 0}},
                                  {"simulate": {"friction_scale": 0.5}},
                                  {"simulate": {"friction_asymmetry": 0.3}},
                                  {"simulate": {"seed": -1}}, {"simulate": "yes"}, {}])
def test_a_bad_request_is_refused_by_field(client, auth, body):
    r = client.post("/api/v1/robots/robot-check-2/checks", json=body,
                    headers=auth["therapist"])
    assert r.status_code == 422, r.text
    assert client.get("/api/v1/robots/robot-check-2/checks",
                      headers=auth["therapist"]).json() == []


def test_a_recording_of_the_check_on_the_real_robot(tmp_path, capsys):
    """A real robot's run of the protocol, checked and stored by ``talus robot-check``; the
    API lists it beside the simulated ones."""
    from server.cli.main import main
    from sessions.store import open_store
    res = simulate_robot_check(seed=4, friction_scale=0.8)
    c = res.columns
    cols = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm")}
    cols["phase"] = np.asarray(c["phase"])
    rec = tmp_path / "check.csv.gz"
    rec.write_bytes(gzip.compress(b"".join(format_bytes(cols))))
    data = tmp_path / "data"
    assert main(["robot-check", str(rec), "--robot", "robot-check-3", "--data-dir", str(data),
                 "--json"]) == 0
    out = capsys.readouterr()
    assert "stored version 1 of robot robot-check-3" in out.err
    fr = MOCKUP_PROFILE.friction
    _within(json.loads(out.out), 0.8 * fr.static_nm, 0.8 * fr.coulomb_nm)
    assert open_store(data).list_robot_checks("robot-check-3")[0]["source"] == "recording"
    # a recording that is no robot check: no phase column, refused in words
    del cols["phase"]
    bad = tmp_path / "x.csv"
    bad.write_bytes(b"".join(format_bytes(cols)))
    assert main(["robot-check", str(bad)]) == 2
    assert "needs the recording's phase column" in capsys.readouterr().err


def test_the_check_on_the_robot_is_refused_while_a_session_records(client, auth, store,
                                                                  subject):
    """The check moves the robot on its own: never under a recording session (409), and
    the refused start is audited."""
    robot = "robot-check-live"
    sess = store.start_session(subject["id"], robot, "kalman")
    try:
        r = client.post(f"/api/v1/robots/{robot}/checks", json={"on_robot": True},
                        headers=auth["therapist"])
        assert r.status_code == 409, r.text
        assert f"recording session {sess['id']}" in r.json()["detail"]
        audit = [e for e in store.audit_entries(50) if e["action"] == "robot_check_start"
                 and e["target"] == f"robot:{robot}"]
        assert audit and audit[0]["detail"]["refused"] == "recording"
        # nor through the plain command route
        r = client.post(f"/api/v1/robots/{robot}/command",
                        json={"v": 1, "protocol": "robot-check"}, headers=auth["therapist"])
        assert r.status_code == 409 and "recording session" in r.json()["detail"], r.text
        assert client.get(f"/api/v1/robots/{robot}/checks",
                          headers=auth["therapist"]).json() == []
        r = client.post(f"/api/v1/robots/{robot}/checks", json={"on_robot": True},
                        headers=auth["clinician"])
        assert r.status_code == 403
    finally:
        store.stop_session(sess["id"])


def test_simulate_or_on_robot_not_both(client, auth):
    r = client.post("/api/v1/robots/robot-check-2/checks",
                    json={"on_robot": True, "simulate": {}}, headers=auth["therapist"])
    assert r.status_code == 422, r.text


@pytest.fixture
def subject_robot(app):
    """A simulated robot with a subject (``rc-api``) taking commands over loopback Zenoh,
    and the app's command client on a second session."""
    import socket
    import time

    from server.live.robot.command_client import ControllerClient
    from server.live.robot.robot_control import ControllerEndpoint, SimController
    from server.live.robot.robot_sim import SimSource
    from server.live.transport.zenoh_config import open_session
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    service = open_session("peer", listen=[ep])
    robot = open_session("peer", connect=[ep])
    ctl = SimController(SimSource("ankle-test3", friction_scale=0.1))
    ctl.prime()
    endpoint = ControllerEndpoint(robot, "rc-api", ctl)
    client = ControllerClient(service)
    app.state.talus_controller_client = client
    deadline = time.monotonic() + 10
    while client.latest("rc-api") is None and time.monotonic() < deadline:
        endpoint.flush(force=True)
        time.sleep(0.05)
    yield {"ctl": ctl, "client": client}
    del app.state.talus_controller_client
    client.close()
    endpoint.close()
    robot.close()
    service.close()


def test_the_check_on_the_robot_answers_202_and_holds_off_sessions(client, auth, store,
                                                                  subject, subject_robot):
    """202 with the run's progress; while it runs no session starts on the robot and no
    second check; a stop mid-check fails it and stores nothing."""
    import time
    robot = "rc-api"
    r = client.post(f"/api/v1/robots/{robot}/checks", json={"on_robot": True},
                    headers=auth["therapist"])
    assert r.status_code == 202, r.text
    run = r.json()
    assert (run["status"], run["phase"]) == ("running", "park-low")
    assert run["ramp_nm_per_s"] == pytest.approx(5.0, rel=0.01)     # no check, no profile yet
    assert subject_robot["ctl"].current().protocol == "robot-check"
    r = client.post("/api/v1/sessions", json={"subject_id": subject["id"], "robot_id": robot,
                                              "estimator": "kalman"},
                    headers=auth["therapist"])
    assert r.status_code == 409 and "robot check runs" in r.json()["detail"], r.text
    r = client.post(f"/api/v1/robots/{robot}/checks", json={"on_robot": True},
                    headers=auth["admin"])
    assert r.status_code == 409 and "already runs" in r.json()["detail"]
    client.post(f"/api/v1/robots/{robot}/command", json={"v": 1, "stop": True},
                headers=auth["therapist"])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        run = client.get(f"/api/v1/robots/{robot}/checks/run",
                         headers=auth["clinician"]).json()
        if run["status"] != "running":
            break
        time.sleep(0.1)
    assert run["status"] == "failed" and "nothing stored" in run["error"], run
    assert client.get(f"/api/v1/robots/{robot}/checks", headers=auth["therapist"]).json() == []
