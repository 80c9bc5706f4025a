"""``talus health`` finds the port ``talus serve`` really listens on (server/cli/listening.py).

A real ``talus serve`` (no ``--simulate``: it is up in seconds) on a free port that is not
8000, as the container's HEALTHCHECK would meet it after ``--port 9000``: the record is
written once the socket is bound, ``talus health`` reads it and asks ``/api/v1/health``, and
the record is gone after SIGTERM, when ``talus health`` says so and exits 1.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from server.cli import listening
from server.cli.main import main
from tests.server.live.conftest import ROOT, free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("TALUS_") or k == "TALUS_ZENOH_INSECURE_LAB_BENCH"}
    env.update(TALUS_SECRET_KEY="health-test-" + "k" * 40, PYTHONUNBUFFERED="1", **extra)
    return env


def _health(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", "health", *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize("runtime_dir", ["unset", "set", "unwritable"])
def test_health_asks_the_port_serve_listens_on(tmp_path, runtime_dir):
    """The record goes to TALUS_RUNTIME_DIR, or the data folder if it is unset or cannot be
    written there (``--read-only``, another ``--user``): talus health looks in both."""
    data, run = tmp_path / "data", tmp_path / "run"
    if runtime_dir == "unwritable":
        run.write_text("")              # a file where the directory should be
    env = _env(**({} if runtime_dir == "unset" else {"TALUS_RUNTIME_DIR": str(run)}))
    record = (run if runtime_dir == "set" else data) / listening.FILENAME
    port = free_port()
    assert port != 8000
    log = open(tmp_path / "serve.log", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1",
                             "--port", str(port), "--data-dir", str(data)],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not record.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert record.exists(), (tmp_path / "serve.log").read_text()
        info = json.loads(record.read_text())
        assert info["pid"] == proc.pid and info["port"] == port
        ok = _health("--data-dir", str(data), env=env)
        assert ok.returncode == 0, ok.stderr
        assert f"http://127.0.0.1:{port}/api/v1/health" in ok.stdout and "ok" in ok.stdout
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        log.close()
    assert proc.returncode == 0 and not record.exists()
    gone = _health("--data-dir", str(data), env=env)
    assert gone.returncode == 1 and "no talus serve has recorded" in gone.stderr
    assert "Traceback" not in gone.stderr


def test_health_says_why_it_fails(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("TALUS_RUNTIME_DIR", raising=False)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    port = free_port()                  # nothing listens on it
    (tmp_path / listening.FILENAME).write_text(json.dumps(
        {"pid": dead.pid, "host": "0.0.0.0", "port": port}))
    assert main(["health", "--data-dir", str(tmp_path)]) == 1
    assert f"(pid {dead.pid}) is not running" in capsys.readouterr().err
    assert main(["health", "--url", f"http://127.0.0.1:{port}/api/v1/health",
                 "--timeout", "2"]) == 1
    assert f"no answer from http://127.0.0.1:{port}/api/v1/health" in capsys.readouterr().err
    assert main(["health", "--url", "file:///etc/passwd"]) == 1
    assert "not an http(s) URL" in capsys.readouterr().err


def test_the_record_is_looked_for_in_the_runtime_dir_then_the_data_dir(tmp_path,
                                                                       monkeypatch):
    monkeypatch.setenv("TALUS_RUNTIME_DIR", str(tmp_path / "run"))
    assert listening.record_paths(tmp_path / "data") == [tmp_path / "run" / "serve.json",
                                                         tmp_path / "data" / "serve.json"]
    monkeypatch.delenv("TALUS_RUNTIME_DIR")
    assert listening.record_paths(None) == []


@pytest.mark.parametrize(("host", "url"), [
    ("0.0.0.0", "http://127.0.0.1:9000/api/v1/health"),
    ("::", "http://[::1]:9000/api/v1/health"),
    ("10.0.0.11", "http://10.0.0.11:9000/api/v1/health"),
    ("::1", "http://[::1]:9000/api/v1/health"),
    ("localhost", "http://localhost:9000/api/v1/health"),
])
def test_a_wildcard_address_is_asked_on_loopback(host, url):
    assert listening.health_url(host, 9000) == url
