"""The TLS + access-control configuration of docs/deployment.md, as printed there, works.

The CA and certificates come from the openssl commands in that document. The router and
client JSON5 files are the document's own blocks, with paths and port replaced.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import threading

import pytest

from tests.server.live.conftest import ROOT, free_port

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

DOC = ROOT / "docs" / "deployment.md"


def _blocks() -> dict[str, str]:
    text = DOC.read_text()
    out = {}
    for body in re.findall(r"```json5\n(.*?)```", text, re.S):
        m = re.match(r"// talus: (\S+)\n", body)
        if m:
            out[m.group(1)] = body[m.end():]
    shell = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    out["certs.sh"] = shell
    return out


def _configs(tmp_path, port: int) -> dict[str, str]:
    blocks = _blocks()
    subprocess.run(["bash", "-ec", blocks["certs.sh"]], cwd=tmp_path, check=True,
                   capture_output=True)
    paths = {}
    for name, body in blocks.items():
        if not name.endswith(".json5"):
            continue
        body = body.replace("/etc/talus/tls", str(tmp_path)).replace(":7447", f":{port}")
        body = body.replace("tls/0.0.0.0:", "tls/127.0.0.1:")
        path = tmp_path / name
        path.write_text(body)
        paths[name] = str(path)
    robot = open(paths["robot-1.json5"]).read()
    for who in ("worker",):
        path = tmp_path / f"{who}.json5"
        path.write_text(robot.replace("robot-1.pem", f"{who}.pem")
                        .replace("robot-1.key", f"{who}.key"))
        paths[f"{who}.json5"] = str(path)
    return paths


def test_tls_router_with_access_control(tmp_path):
    import zenoh

    from server.live.zenoh_config import build_config
    port = free_port()
    paths = _configs(tmp_path, port)
    router = zenoh.open(build_config("router", config_file=paths["router.json5"]))
    worker = zenoh.open(build_config("client", config_file=paths["worker.json5"]))
    robot = zenoh.open(build_config("client", config_file=paths["robot-1.json5"]))
    try:
        got: list[str] = []
        cond = threading.Condition()

        def on(sample):
            with cond:
                got.append(str(sample.key_expr))
                cond.notify_all()
        worker.declare_subscriber("talus/robots/**", on)
        # Publish until the subscription has reached the router (no fixed sleep).
        with cond:
            for _ in range(100):
                robot.put("talus/robots/robot-2/samples", b"spoofed")      # denied
                robot.put("talus/robots/robot-1/estimates", b"forged")     # denied
                robot.put("talus/robots/robot-1/samples", b"ok")           # allowed
                if cond.wait_for(lambda: got, timeout=0.1):
                    break
            robot.put("talus/robots/robot-2/samples", b"spoofed")
            robot.put("talus/robots/robot-1/samples", b"ok")
            cond.wait_for(lambda: len(got) >= 2, timeout=5)
        assert got and set(got) == {"talus/robots/robot-1/samples"}
    finally:
        robot.close()
        worker.close()
        router.close()
