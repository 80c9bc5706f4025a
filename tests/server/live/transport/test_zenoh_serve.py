"""``talus serve --simulate`` against a plain Zenoh client with no credential.

The stack runs as a subprocess, as a user starts it. A zenoh-python client with no
certificate, on the router endpoint the stack prints and over plain tcp on the same port,
sees no ``talus/**`` sample and gets no ok answer to a stop on sim-1's command key; sim-1's
controller, as the API shows it, keeps taking commands and not idle. A stop through the
API is then answered ok with mode idle.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request

import pytest

from tests.server.live.conftest import ROOT, free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

PASSWORD = "zenoh-plane-test-Pw-71"
STOP = b'{"v":1,"stop":true}'


def _call(base: str, path: str, token: str | None = None, body: dict | None = None):
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    data = None
    if body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    req = urllib.request.Request(base + "/api/v1" + path, data=data, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"null")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    data = tmp_path_factory.mktemp("serve")
    port = free_port()
    env = {k: v for k, v in os.environ.items()
           if k not in ("TALUS_SECRET_KEY",) and not k.startswith("TALUS_ZENOH_")}
    env.update(TALUS_ADMIN_PASSWORD=PASSWORD, PYTHONUNBUFFERED="1")
    log = open(data / "serve.log", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--simulate",
                             "--port", str(port), "--data-dir", str(data)],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        endpoint, token = None, None
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            text = (data / "serve.log").read_text()
            m = re.search(r"Zenoh router on (\S+)", text)
            endpoint = m.group(1) if m else None
            if endpoint and token is None:
                token = _login(base)
            if token and _call(base, "/robots/sim-1/controller", token)[0] == 200:
                break
            time.sleep(0.3)
        else:
            raise RuntimeError("the stack did not start:\n" + (data / "serve.log").read_text())
        yield {"base": base, "endpoint": endpoint, "token": token, "log": data / "serve.log",
               "data": data, "env": env, "port": port}
    finally:
        _stop(proc, log)


def _login(base: str) -> str | None:
    """The admin's bearer token, or None while the server is not up yet."""
    form = urllib.parse.urlencode({"username": "admin", "password": PASSWORD}).encode()
    try:
        with urllib.request.urlopen(base + "/api/v1/auth/token", form, timeout=5) as r:
            return json.load(r)["access_token"]
    except (urllib.error.URLError, OSError):
        return None


def _stop(proc: subprocess.Popen, log) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    log.close()


def _plain(endpoint: str):
    """A plain zenoh-python client (no TLS settings, no certificate), or None if Zenoh
    refuses to open it (it reached no router)."""
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    try:
        return zenoh.open(conf)
    except zenoh.ZError:
        return None


def test_serve_prints_a_mutual_tls_router_endpoint(stack):
    assert stack["endpoint"].startswith("tls/127.0.0.1:"), stack["endpoint"]
    assert "mutual TLS" in stack["log"].read_text()


def test_talus_health_asks_the_stack_on_its_port(stack):
    """The container's HEALTHCHECK (``talus health``) finds the port the stack was given."""
    ok = subprocess.run([sys.executable, "-m", "server.cli", "health", "--data-dir",
                         str(stack["data"])], cwd=ROOT, env=stack["env"], capture_output=True,
                        text=True, timeout=30)
    assert ok.returncode == 0, ok.stderr
    assert f"http://127.0.0.1:{stack['port']}/api/v1/health" in ok.stdout


def test_a_client_without_credential_sees_nothing_and_cannot_stop_sim_1(stack):
    port = stack["endpoint"].rsplit(":", 1)[1]
    sessions = [(ep, _plain(ep)) for ep in (stack["endpoint"], f"tcp/127.0.0.1:{port}")]
    try:
        seen: list[str] = []
        ok_answers = []
        for _, s in sessions:
            if s is None:
                continue
            s.declare_subscriber("talus/**", lambda sample: seen.append(str(sample.key_expr)))
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            for _, s in sessions:
                if s is None:
                    continue
                for reply in s.get("talus/robots/sim-1/command", payload=STOP, timeout=0.5):
                    if reply.ok is not None:
                        ok_answers.append(reply.ok.payload.to_bytes())
            time.sleep(0.2)
        assert seen == [] and ok_answers == []
        status, state = _call(stack["base"], "/robots/sim-1/controller", stack["token"])
        assert status == 200 and state["accepts_commands"] is True
        assert state["mode"] != "idle", state
        assert time.time() - state["received"] < 3.0     # still fresh: the robot runs
    finally:
        for _, s in sessions:
            if s is not None:
                s.close()
    status, answer = _call(stack["base"], "/robots/sim-1/command", stack["token"],
                           {"v": 1, "stop": True})
    assert status == 200 and answer["ok"] is True and answer["mode"] == "idle", answer


def test_a_clinic_api_joins_the_router_with_its_identity_and_commands_a_robot(tmp_path):
    """``talus serve --zenoh-config api.json5`` (no --simulate, as docs/deployment.md runs
    it) reaches a robot over the router's mutual TLS and rules: its controller state shows
    in the API and a stop is answered ok with mode idle."""
    import zenoh

    from server.live.robot import controller as wc
    from server.live.robot.robot_control import ControllerEndpoint, SimController
    from server.live.robot.robot_sim import SimSource
    from server.live.transport import pki, zenoh_tls
    from server.live.transport.zenoh_config import build_config

    d = pki.init(tmp_path / "pki")
    for kind, name in (("router", None), ("api", None), ("robot", "robot-1")):
        pki.issue(d, kind, name)
    zport = free_port()
    ep = f"tls/127.0.0.1:{zport}"
    router = zenoh.open(build_config("router", config_file=str(zenoh_tls.write(
        tmp_path / "router.json5", zenoh_tls.router_config(d, [ep]))), lab_bench=False))
    robot = zenoh.open(build_config("client", config_file=str(zenoh_tls.write(
        tmp_path / "robot-1.json5", zenoh_tls.client_config(d, pki.find(d, "robot", "robot-1"),
                                                            [ep]))), lab_bench=False))
    api_conf = zenoh_tls.write(tmp_path / "api.json5",
                               zenoh_tls.client_config(d, pki.find(d, "api"), [ep]))
    data = tmp_path / "data"     # robot-1 is not in the store: --identities vouches for it
    ctl = SimController(SimSource("mockup-test2"))
    ctl.prime()
    endpoint = ControllerEndpoint(robot, "robot-1", ctl)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TALUS_ZENOH_")}
    env.update(TALUS_ADMIN_PASSWORD=PASSWORD, TALUS_SECRET_KEY="k" * 48, PYTHONUNBUFFERED="1")
    log = open(tmp_path / "serve.log", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--port", str(port),
                             "--data-dir", str(data), "--zenoh-config", str(api_conf),
                             "--identities", str(d)],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        token, status = None, 0
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and status != 200:
            endpoint.flush(force=True)
            token = token or _login(base)
            if token:
                try:
                    status, state = _call(base, "/robots/robot-1/controller", token)
                except (urllib.error.URLError, OSError):
                    pass
            time.sleep(0.3)
        assert status == 200, (tmp_path / "serve.log").read_text()
        assert state["accepts_commands"] is True
        ctl.apply(wc.Command("set", mode="active-1"))
        status, answer = _call(base, "/robots/robot-1/command", token, {"v": 1, "stop": True})
        assert status == 200 and answer["mode"] == "idle", answer
        assert ctl.current().mode == "idle"
    finally:
        _stop(proc, log)
        endpoint.close()
        robot.close()
        router.close()
