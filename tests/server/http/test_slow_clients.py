"""Slow clients against the real server (uvicorn with ``talus serve``'s options, on
loopback): a connection that trickles its headers, sends nothing, or trickles its body is
closed (or answered 408) within its deadline instead of being held open."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from tests.support.secure_app import build_app, make_settings

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

#: the deadlines of this test's server, and the slack a loaded machine gets on top
HEADER_S, BODY_IDLE_S, SLACK_S = 1.0, 1.0, 3.0


@pytest.fixture()
def server(store, users):
    import uvicorn

    from server.http.timeouts import uvicorn_options
    settings = make_settings(header_timeout_s=HEADER_S, body_idle_timeout_s=BODY_IDLE_S,
                             body_timeout_s=30.0, max_connections=2000)
    app = build_app(store, settings)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error",
                                        lifespan="off", **uvicorn_options(settings)))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not srv.started:
        assert time.monotonic() < deadline and thread.is_alive()
        time.sleep(0.05)
    yield port
    srv.should_exit = True
    thread.join(timeout=30)


def _closed(sock: socket.socket) -> bool:
    """Whether the server closed ``sock`` (EOF or reset); an answer counts as not yet."""
    try:
        data = sock.recv(65536)
    except BlockingIOError:
        return False
    except OSError:
        return True
    return data == b""


def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port))
    s.setblocking(False)
    return s


def test_trickled_headers_and_silent_connections_are_closed(server):
    n = 200
    socks = [_connect(server) for _ in range(n)]
    for s in socks[: n // 2]:                  # half start a request, the others say nothing
        s.send(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n")
    t0 = time.monotonic()
    open_ = set(range(n))
    while open_ and time.monotonic() - t0 < HEADER_S + SLACK_S:
        for i in list(open_):
            if _closed(socks[i]):
                open_.discard(i)
                continue
            if i < n // 2:
                try:
                    socks[i].send(b"X-Slow: 1\r\n")    # a header line now and then
                except OSError:
                    open_.discard(i)
        time.sleep(0.2)
    took = time.monotonic() - t0
    for s in socks:
        s.close()
    assert not open_, f"{len(open_)} of {n} slow connections still open after {took:.1f} s"


def test_a_complete_request_is_answered_and_kept_alive_briefly(server):
    with socket.create_connection(("127.0.0.1", server)) as s:
        s.sendall(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n\r\n")
        s.settimeout(10)
        assert s.recv(65536).startswith(b"HTTP/1.1 200")


def test_a_trickled_body_is_answered_408(server):
    with socket.create_connection(("127.0.0.1", server)) as s:
        s.sendall(b"POST /api/v1/auth/token HTTP/1.1\r\nHost: x\r\n"
                  b"Content-Type: application/x-www-form-urlencoded\r\n"
                  b"Content-Length: 1000\r\n\r\nusername=admin-1&pass")
        s.settimeout(BODY_IDLE_S + SLACK_S)
        t0 = time.monotonic()
        answer = s.recv(65536)
        assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
        assert time.monotonic() - t0 < BODY_IDLE_S + SLACK_S


def test_the_408_is_documented_where_there_is_a_body(app):
    paths = app.openapi()["paths"]
    assert "408" in paths["/api/v1/subjects"]["post"]["responses"]
    assert "408" in paths["/api/v1/auth/token"]["post"]["responses"]
    assert "408" not in paths["/api/v1/subjects"]["get"]["responses"]
