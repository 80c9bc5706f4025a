"""Start the real stack (``python -m server.cli.stack --simulate``) for browser tests and the
browser benchmark, and drive Debian's chromium with Playwright."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
PASSWORD = "browser-test-pw-1"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


def free_port() -> int:
    from server.cli.stack import free_port as fp
    return fp()


def wait_http(url: str, timeout_s: float = 60.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"the stack exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except (urllib.error.URLError, ConnectionError, OSError):
            time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer in {timeout_s} s")


@contextmanager
def running_stack(extra_args: list[str] | None = None, log_name: str = "stack.log"):
    """Yield ``(base_url, data_dir)`` of a stack on a free 127.0.0.1 port."""
    port = free_port()
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="talus-browser-") as data_dir:
        env = {k: v for k, v in os.environ.items() if k != "TALUS_SECRET_KEY"}
        env.update(TALUS_ADMIN_PASSWORD=PASSWORD, PYTHONUNBUFFERED="1")
        log = open(ARTIFACTS / log_name, "w")
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli.stack", "--simulate", "--host", "127.0.0.1",
             "--port", str(port), "--data-dir", data_dir, *(extra_args or [])],
            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        base = f"http://127.0.0.1:{port}"
        try:
            wait_http(base + "/api/v1/health", timeout_s=180.0, proc=proc)
            yield base, Path(data_dir)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()


def api_token(base: str, username: str = "admin", password: str = PASSWORD) -> str:
    body = urllib.parse.urlencode({"username": username, "password": password}).encode()
    req = urllib.request.Request(base + "/api/v1/auth/token", data=body)
    with urllib.request.urlopen(req) as r:
        return json.load(r)["access_token"]


def api_get(base: str, path: str, token: str, raw: bool = False):
    req = urllib.request.Request(base + "/api/v1" + path,
                                 headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req) as r:
        data = r.read()
    return data if raw else json.loads(data)


def api_post(base: str, path: str, token: str, body: dict) -> tuple[int, dict]:
    """``(status, JSON body)`` of a POST, an error status included (a test asserts it)."""
    req = urllib.request.Request(base + "/api/v1" + path, data=json.dumps(body).encode(),
                                 headers={"Authorization": f"Bearer {token}",
                                          "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


def launch(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def login(page, base: str, username: str = "admin", next_path: str = "/live") -> None:
    page.goto(f"{base}/login?next={urllib.parse.quote(next_path, safe='')}")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    page.click("#login-button")
    page.wait_for_url(f"{base}{next_path}*")


@contextmanager
def bench_app():
    """The real app in this process, for the browser benchmarks: a store in a temporary
    directory with one therapist, a Zenoh router session feeding the live hub, uvicorn on a
    free port. Yields ``(base URL, the therapist's token, the router's endpoint)``; stops
    the server, the hub, the router session and the store after."""
    import secrets
    import threading

    import uvicorn

    from server.app import create_app
    from server.auth import security
    from server.dashboard import include_web
    from server.dashboard.live_feed import LiveHub
    from server.live.transport import zenoh_config
    from server.settings import load_settings
    from sessions.store import open_store

    with tempfile.TemporaryDirectory() as data_dir:
        settings = load_settings(secret_key=secrets.token_urlsafe(48), data_dir=data_dir)
        store = open_store(data_dir=data_dir)
        user = store.create_user("bench", security.hash_password("granite orbit"), "therapist")
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        zsession = zenoh_config.open_session("router", listen=[endpoint], lab_bench=True)
        app = create_app(settings, store=store)
        if not hasattr(app.state, "talus_web_settings"):
            include_web(app, settings)
        app.state.talus_live_hub = LiveHub(zsession).start()
        port = free_port()
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                               log_level="warning", ws="websockets-sansio"))
        th = threading.Thread(target=server.run, daemon=True)
        th.start()
        while not server.started:
            time.sleep(0.05)
        try:
            yield (f"http://127.0.0.1:{port}", security.create_token(settings, user["id"],
                                                                    "therapist"), endpoint)
        finally:
            server.should_exit = True
            th.join(timeout=5)
            app.state.talus_live_hub.stop()
            zsession.close()
            store.close()

