"""A revoked, disabled or under-privileged token is refused before a byte of the body is
read (FastAPI reads a body before the route's own 401/403): the gate makes every check
the route makes. Uploads under the size limit, so only the credentials can stop them."""

from __future__ import annotations

from tests.server.http.test_body_gate import MB, _call
from tests.support.secure_app import token

UPLOAD = "/api/v1/subjects/1/profiles/identify"


def _headers(settings, user) -> dict[str, str]:
    return {"authorization": f"Bearer {token(settings, user)}",
            "content-type": "multipart/form-data; boundary=x",
            "content-length": str(6 * MB)}


def test_a_logged_out_token_is_refused_unread(app, store, settings, users):
    h = _headers(settings, users["therapist"])
    store.revoke_tokens(users["therapist"]["id"], reason="logout")
    for path in (UPLOAD, "/api/v1/subjects"):
        status, body, read = _call(app, path, h, chunks=6)
        assert status == 401 and read == 0, (path, status, read)
        assert "revoked" in body["detail"]


def test_a_disabled_account_is_refused_unread(app, store, settings, users):
    h = _headers(settings, users["therapist"])
    store.set_user_disabled(users["therapist"]["id"], True)
    status, _, read = _call(app, UPLOAD, h, chunks=6)
    assert status == 401 and read == 0


def test_a_role_that_may_not_upload_is_refused_unread(app, settings, users):
    status, body, read = _call(app, UPLOAD, _headers(settings, users["clinician"]), chunks=6)
    assert status == 403 and read == 0
    assert "may not upload" in body["detail"]


def test_a_valid_uploader_is_read(app, settings, users):
    # the same request with a good token gets through the gate (and is read by the route)
    status, _, read = _call(app, UPLOAD, _headers(settings, users["therapist"]), chunks=6)
    assert read > 0 and status not in (401, 403)
