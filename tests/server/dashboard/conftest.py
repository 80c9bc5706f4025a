"""An app with the dashboard over a temporary store, a live hub fed by hand (no Zenoh);
and the attacked service's fresh app per test (tests/support/secure_app.py), for the live
feeds' and the 3D view's access checks."""

from __future__ import annotations

import secrets

import pytest
from fastapi.testclient import TestClient

from server.auth import security
from server.dashboard.live_feed import LiveHub
from tests.support.passwords import hashed
from tests.support.secure_app import *  # noqa: F403  (fixtures: a fresh app per test)


@pytest.fixture()
def web(tmp_path):
    from server.app import create_app
    from server.dashboard import include_web
    from server.settings import load_settings
    from sessions.store import open_store

    settings = load_settings(secret_key=secrets.token_urlsafe(48), data_dir=tmp_path)
    store = open_store(data_dir=tmp_path)
    user = store.create_user("thera", hashed("granite orbit"), "therapist")
    app = create_app(settings, store=store)
    if not hasattr(app.state, "talus_web_settings"):
        include_web(app, settings)
    app.state.talus_live_hub = LiveHub(None)
    client = TestClient(app, base_url="http://testserver")
    token = security.create_token(settings, user["id"], "therapist")
    yield {"client": client, "app": app, "settings": settings, "store": store, "token": token,
           "user": user, "hub": app.state.talus_live_hub}
    viewers = getattr(app.state, "talus_viewer_hub", None)
    if viewers is not None:
        viewers.stop()
    client.close()
    store.close()
