"""docs/deployment.md's clinic set-up, as printed there, works.

Its ``sh`` block (``talus pki`` making the CA, the identities, the router's config with the
generated rules and each client's config) runs with the paths, the router's name and the
port replaced; the router and the clients then load the files it wrote.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading

import pytest

from tests.server.live.conftest import ROOT, free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

DOC = ROOT / "docs" / "deployment.md"


def _run_the_docs_commands(tmp_path, port: int) -> None:
    shell = re.search(r"```sh\n(.*?)```", DOC.read_text(), re.S).group(1)
    shell = (shell.replace("/etc/talus", str(tmp_path)).replace("zenoh.clinic.lan", "localhost")
             .replace(":7447", f":{port}").replace("tls/0.0.0.0:", "tls/127.0.0.1:"))
    prelude = f'talus() {{ "{sys.executable}" -m server.cli "$@"; }}\n'
    done = subprocess.run(["bash", "-ec", prelude + shell], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr


def test_the_documented_clinic_set_up(tmp_path):
    import zenoh

    from server.live.transport.zenoh_config import build_config
    port = free_port()
    _run_the_docs_commands(tmp_path, port)
    keys = sorted(p.name for p in (tmp_path / "pki").glob("*.key"))
    assert keys == ["api-api.key", "ca.key", "robot-robot-1.key", "robot-robot-2.key",
                    "router-router.key", "worker-worker.key"]
    assert all((tmp_path / "pki" / k).stat().st_mode & 0o777 == 0o600 for k in keys)
    router = zenoh.open(build_config("router", config_file=str(tmp_path / "router.json5"),
                                     lab_bench=False))
    sessions = {who: zenoh.open(build_config(
        "client", config_file=str(tmp_path / f"{who}.json5"), lab_bench=False))
        for who in ("worker", "robot-1", "robot-2")}
    try:
        got: list[tuple[str, bytes]] = []
        cond = threading.Condition()

        def on(sample):
            with cond:
                got.append((str(sample.key_expr), sample.payload.to_bytes()))
                cond.notify_all()
        sessions["worker"].declare_subscriber("talus/robots/*/samples", on)
        robot = sessions["robot-1"]
        # Publish until the subscription has reached the router (no fixed sleep).
        with cond:
            for _ in range(100):
                sessions["robot-2"].put("talus/robots/robot-1/samples", b"spoofed")  # denied
                robot.put("talus/robots/robot-1/estimates", b"forged")     # denied
                robot.put("talus/robots/robot-1/samples", b"ok")           # allowed
                if cond.wait_for(lambda: got, timeout=0.1):
                    break
            sessions["robot-2"].put("talus/robots/robot-1/samples", b"spoofed")
            robot.put("talus/robots/robot-1/samples", b"ok")
            cond.wait_for(lambda: len(got) >= 2, timeout=5)
        assert got and set(got) == {("talus/robots/robot-1/samples", b"ok")}
    finally:
        for s in sessions.values():
            s.close()
        router.close()


def test_the_router_says_the_endpoint_its_config_listens_on(tmp_path):
    """``talus router --zenoh-config router.json5`` names the file's tls/ endpoint, not the
    plain loopback default it does not listen on."""
    port = free_port()
    _run_the_docs_commands(tmp_path, port)
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "router", "--zenoh-config",
                             str(tmp_path / "router.json5")], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        line = proc.stdout.readline()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert f"listening on tls/127.0.0.1:{port}" in line, line
