"""The command path on the Zenoh plane: a stop nobody can block, and every command audited.

A real simulated controller answers on loopback Zenoh; a third session forges the robot's
controller state (``accepts_commands: false``) at 50 Hz, as anyone on the network could
before the router checked identities. The store is SQLite, or PostgreSQL with
TALUS_TEST_DATABASE_URL.
"""

from __future__ import annotations

import threading
import time

import pytest

from server.live.robot import controller as wc
from server.live.robot.command_client import ControllerClient
from server.live.robot.robot_control import ControllerEndpoint, SimController
from server.live.robot.robot_sim import SimSource
from server.live.transport.zenoh_config import open_session
from tests.server.live.conftest import free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

ROBOT = "stop-1"


@pytest.fixture
def robot(app):
    ep = f"tcp/127.0.0.1:{free_port()}"
    service = open_session("peer", listen=[ep])
    robot_s = open_session("peer", connect=[ep])
    forger = open_session("peer", connect=[ep])
    ctl = SimController(SimSource("mockup-test2"))
    ctl.prime()
    endpoint = ControllerEndpoint(robot_s, ROBOT, ctl)
    client = ControllerClient(service)
    app.state.talus_controller_client = client
    deadline = time.monotonic() + 10
    while client.latest(ROBOT) is None and time.monotonic() < deadline:
        endpoint.flush(force=True)
        time.sleep(0.05)
    assert client.latest(ROBOT) is not None, "no controller state reached the service"
    yield {"ctl": ctl, "client": client, "forger": forger}
    del app.state.talus_controller_client
    client.close()
    endpoint.close()
    for s in (forger, robot_s, service):
        s.close()


def _forge(session, stop: threading.Event) -> None:
    """``accepts_commands: false`` for the robot, 50 times a second."""
    pub = session.declare_publisher(wc.CONTROLLER_KEY.format(robot_id=ROBOT))
    state = {"seq": 0, "t_s": 0.0, "mode": "passive", "k_v_nm_per_rad": 0.0,
             "b_v_nm_s_per_rad": 0.0, "protocol": None, "phase": "passive"}
    while not stop.wait(0.02):
        pub.put(wc.controller_message(ROBOT, state, False))
    pub.undeclare()


def _commands(store) -> list[dict]:
    return [e for e in store.audit_entries(500) if e["action"] == "command"
            and e["target"] == f"robot:{ROBOT}"]


def test_forged_states_at_50_hz_cannot_make_a_stop_409(client, auth, store, robot):
    stop = threading.Event()
    forger = threading.Thread(target=_forge, args=(robot["forger"], stop), daemon=True)
    forger.start()
    try:
        deadline = time.monotonic() + 5     # until the forgery has reached the service
        while (robot["client"].latest(ROBOT) or {}).get("accepts_commands", True) \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        assert robot["client"].latest(ROBOT)["accepts_commands"] is False
        codes, modes = [], []
        for _ in range(20):
            # a mode change first, so that each stop has something to stop
            robot["ctl"].apply(wc.Command("set", mode="active-1"))
            r = client.post(f"/api/v1/robots/{ROBOT}/command", headers=auth["therapist"],
                            json={"v": 1, "stop": True})
            codes.append(r.status_code)
            modes.append(robot["ctl"].current().mode)
            time.sleep(0.02)
    finally:
        stop.set()
        forger.join(timeout=2)
    assert codes == [200] * 20, codes
    assert modes == ["idle"] * 20, modes


def test_every_command_leaves_an_audit_row_with_the_robots_answer(client, auth, store, robot,
                                                                 users):
    before = len(_commands(store))
    bodies = [{"v": 1, "mode": "active-1"}, {"v": 1, "k_v_nm_per_rad": 40},
              {"v": 1, "protocol": "no-such-protocol"}, {"v": 1, "stop": True}]
    codes = [client.post(f"/api/v1/robots/{ROBOT}/command", headers=auth["therapist"],
                         json=b).status_code for b in bodies]
    assert codes == [200, 200, 409, 200]      # the robot's own refusal: a conflict
    rows = _commands(store)[: len(_commands(store)) - before]
    assert len(rows) == 4
    by_command = {tuple(sorted(r["detail"]["command"])): r for r in rows}
    stop_row = by_command[("stop", "v")]
    assert stop_row["username"] == users["therapist"]["username"]
    assert stop_row["detail"]["outcome"] == "answered" and stop_row["detail"]["ok"] is True
    assert stop_row["detail"]["mode"] == "idle"
    refused = by_command[("protocol", "v")]
    assert refused["detail"]["ok"] is False and "protocol" in refused["detail"]["error"]


def test_a_stop_is_taken_first_by_the_robot_even_with_an_unknown_protocol_list():
    """The robot's side takes a stop before its other checks (the protocols it knows)."""
    taken = []

    def apply(cmd):
        taken.append(cmd.kind)
        from estimation.sim.controller import ControllerState
        return ControllerState(seq=7, t_s=0.0, mode="idle", kv_nm_per_rad=0.0,
                               bv_nm_s_per_rad=0.0, protocol=None, phase="idle")
    answer, state = wc.answer_command(ROBOT, b'{"v":1,"stop":true}', apply, protocols=[])
    assert taken == ["stop"] and wc.parse_answer(answer)["ok"] is True and state.seq == 7
    assert wc.is_stop(b'{"v":1,"stop":true}')
    assert not wc.is_stop(b'{"v":1,"stop":true,"mode":"idle"}')
    assert not wc.is_stop(b"not json") and not wc.is_stop(b'{"v":true,"stop":true}')


# --- plain Zenoh only on a lab bench, on loopback ------------------------------------------

@pytest.fixture
def no_lab_bench(monkeypatch):
    from server.live.transport.zenoh_config import LAB_BENCH_ENV
    monkeypatch.delenv(LAB_BENCH_ENV, raising=False)


@pytest.mark.parametrize("mode, connect, listen", [
    ("router", [], ["tcp/127.0.0.1:7447"]),
    ("client", ["tcp/127.0.0.1:7447"], []),
    ("peer", [], []),
    ("router", [], []),                         # Zenoh's default: tcp/[::]:7447
])
def test_plain_zenoh_is_refused_without_the_lab_bench_option(no_lab_bench, mode, connect,
                                                             listen):
    from server.live.transport.zenoh_config import InsecureZenohError, build_config
    with pytest.raises(InsecureZenohError, match="insecure-lab-bench"):
        build_config(mode, connect, listen)


@pytest.mark.parametrize("mode, connect, listen", [
    ("router", [], ["tcp/0.0.0.0:7447"]),
    ("client", ["tcp/10.0.0.5:7447"], []),
    ("router", [], []),
])
def test_plain_zenoh_off_loopback_is_refused_even_on_a_lab_bench(mode, connect, listen):
    from server.live.transport.zenoh_config import InsecureZenohError, build_config
    with pytest.raises(InsecureZenohError, match="not on loopback"):
        build_config(mode, connect, listen, lab_bench=True)


def test_the_lab_bench_option_allows_plain_zenoh_on_loopback(no_lab_bench):
    from server.cli.main import build_parser
    from server.live.transport.zenoh_config import build_config, open_from_args
    build_config("client", ["tcp/127.0.0.1:7447"], [], lab_bench=True)
    args = build_parser().parse_args(["worker", "--zenoh-mode", "router", "--zenoh-listen",
                                      f"tcp/127.0.0.1:{free_port()}",
                                      "--zenoh-insecure-lab-bench"])
    open_from_args(args).close()
    from estimation.errors import TalusInputError
    args = build_parser().parse_args(["worker", "--zenoh-mode", "router", "--zenoh-listen",
                                      f"tcp/127.0.0.1:{free_port()}"])
    with pytest.raises(TalusInputError, match="unauthenticated Zenoh refused"):
        open_from_args(args)


def test_a_router_with_mutual_tls_needs_its_access_control(no_lab_bench, tmp_path):
    import json

    from server.live.transport import pki, zenoh_tls
    from server.live.transport.zenoh_config import InsecureZenohError, build_config
    pki.init(tmp_path)
    ident = pki.issue(tmp_path, "router")
    config = zenoh_tls.router_config(tmp_path, ["tls/127.0.0.1:7447"], ident)
    good = zenoh_tls.write(tmp_path / "router.json5", config)
    build_config("router", config_file=str(good))
    bad = zenoh_tls.write(tmp_path / "open.json5", {**config, "access_control":
                                                    {"enabled": False}})
    with pytest.raises(InsecureZenohError, match="without access control"):
        build_config("router", config_file=str(bad))
    client = zenoh_tls.client_config(tmp_path, ident, ["tls/localhost:7447"])
    path = zenoh_tls.write(tmp_path / "peer.json5", {**client, "mode": "peer"})
    with pytest.raises(InsecureZenohError, match="peer mode"):
        build_config("peer", config_file=str(path))
    assert json.loads(path.read_text())["mode"] == "peer"


# --- nothing unauthenticated costs memory ---------------------------------------------------

def _wait(pred, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture
def pair():
    ep = f"tcp/127.0.0.1:{free_port()}"
    service = open_session("peer", listen=[ep])
    outsider = open_session("peer", connect=[ep])
    yield service, outsider
    outsider.close()
    service.close()


def test_status_for_made_up_robots_makes_no_state_in_the_api(store, pair, tmp_path):
    import json
    import tracemalloc

    from server.dashboard.hub import LiveHub
    from server.live.roster import Roster
    from server.live.transport import pki

    service, outsider = pair
    store.ensure_robot("known-1", "a registered robot")
    pki.init(tmp_path)
    pki.issue(tmp_path, "robot", "vouched-1")
    roster = Roster(store, tmp_path, refresh_s=0.5)
    hub = LiveHub(service, admit=roster).start()
    client = ControllerClient(service, admit=roster)
    status = json.dumps({"v": 1, "worker": "w", "state": "ok"}).encode()
    try:
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for i in range(100):
            outsider.put(f"talus/robots/made-up-{i}/status", status)
            outsider.put(wc.CONTROLLER_KEY.format(robot_id=f"made-up-{i}"),
                         wc.controller_message(f"made-up-{i}", {
                             "seq": 0, "t_s": 0.0, "mode": "passive", "k_v_nm_per_rad": 0.0,
                             "b_v_nm_s_per_rad": 0.0, "protocol": None, "phase": "p"}, True))
        assert _wait(lambda: roster.refused >= 100), roster.refused
        for rid in ("known-1", "vouched-1"):
            assert _wait(lambda r=rid: (outsider.put(f"talus/robots/{r}/status", status)
                                        or hub.known(r)))
        grown_mb = (tracemalloc.get_traced_memory()[0] - before) / 1e6
        tracemalloc.stop()
        assert set(hub.feeds) == {"known-1", "vouched-1"}
        assert set(client.states()) <= {"known-1", "vouched-1"}
        # two feeds (2 x 30 s rings, about 8 MB each), not 102
        assert grown_mb < 40, grown_mb
        # freed: an identity gone from the CA folder loses its feed at the next sweep
        index = tmp_path / pki.INDEX
        index.write_text(json.dumps([r for r in json.loads(index.read_text())
                                     if r["name"] != "vouched-1"]))
        time.sleep(0.6)
        assert "vouched-1" in hub.prune()
        assert set(hub.feeds) == {"known-1"}
    finally:
        client.close()
        hub.stop()


def test_an_api_without_authenticated_zenoh_answers_409_and_audits(client, auth, store, app,
                                                                   no_lab_bench):
    """No TLS config and no lab bench: the API opens no plain session; a command is a 409
    (no robot reached), not a 500, and still audited."""
    r = client.post("/api/v1/robots/nowhere-1/command", headers=auth["therapist"],
                    json={"v": 1, "stop": True})
    assert r.status_code == 409, r.text
    assert app.state.talus_controller_client.session is None
    rows = [e for e in store.audit_entries(50) if e["target"] == "robot:nowhere-1"]
    assert len(rows) == 1 and rows[0]["detail"]["outcome"] == "no_robot"
