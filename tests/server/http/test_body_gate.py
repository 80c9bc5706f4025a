"""Credentials and size limits before a body is read. The app is driven at the
ASGI level with a body that counts what is read of it."""

from __future__ import annotations

import asyncio
import json

from tests.support.secure_app import token

MB = 1024 * 1024


def _call(app, path: str, headers: dict[str, str], chunks: int, chunk: bytes = b"x" * MB):
    """Run one POST through ``app``; (status, body, bytes the app read)."""
    read = 0
    sent: list[dict] = []

    async def receive():
        nonlocal read
        if read >= chunks * len(chunk):
            return {"type": "http.disconnect"}
        read += len(chunk)
        return {"type": "http.request", "body": chunk, "more_body": read < chunks * len(chunk)}

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": "POST", "scheme": "http", "path": path, "raw_path": path.encode(),
             "query_string": b"", "root_path": "", "server": ("testserver", 80),
             "client": ("127.0.0.1", 5000),
             "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()]}
    asyncio.run(app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], json.loads(body or b"null"), read


def test_an_unauthenticated_60_mb_post_is_refused_unread(app):
    for path in ("/x/identify", "/api/v1/subjects/1/profiles/identify", "/api/v1/subjects"):
        status, body, read = _call(app, path, {"content-length": str(60 * MB),
                                               "content-type": "text/csv"}, chunks=60)
        assert status == 401 and read == 0, (path, status, read)
        assert "not authenticated" in body["detail"]


def test_a_declared_size_over_the_limit_is_refused_unread(app, settings, users):
    auth = {"authorization": f"Bearer {token(settings, users['therapist'])}",
            "content-type": "application/json"}
    status, body, read = _call(app, "/api/v1/subjects",
                               {**auth, "content-length": str(MB)}, chunks=1)
    assert status == 422 and read == 0
    assert body["detail"][0]["loc"] == ["body"] and body["detail"][0]["type"] == "too_large"


def test_a_streamed_body_is_cut_at_the_limit(app, settings, users):
    """No Content-Length (chunked): read as it comes, refused as soon as it passes."""
    auth = {"authorization": f"Bearer {token(settings, users['therapist'])}",
            "content-type": "application/json", "transfer-encoding": "chunked"}
    status, body, read = _call(app, "/api/v1/subjects", auth, chunks=50, chunk=b" " * 16384)
    assert status == 422 and body["detail"][0]["type"] == "too_large"
    assert read <= settings.max_body_bytes + 16384   # not the 800 KB sent
