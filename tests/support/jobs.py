"""Following an identification job (``POST .../profiles/identify`` answers 202 and a
``Location``) to its end, as a client does."""

from __future__ import annotations

import time
from typing import Any

FINISHED = ("done", "failed")


def follow(client: Any, response: Any, headers: dict[str, str],
           give_up_s: float = 300.0) -> dict[str, Any]:
    """The finished job of a 202 ``response``: GET its ``Location`` until it is done or
    failed. In-process (a TestClient over an app) it first waits on the app's executor, so
    one GET is enough; over HTTP it polls. ``give_up_s`` only stops a hung run."""
    assert response.status_code == 202, response.text
    location = response.headers["location"]
    assert location == f"/api/v1/identification-jobs/{response.json()['id']}"
    jobs = getattr(getattr(getattr(client, "app", None), "state", None), "identify_jobs", None)
    if jobs is not None:
        jobs.wait(response.json()["id"], give_up_s)
    # a client with a base_url under /api/v1 (httpx) takes the path after it
    path = location if "/api/v1" not in str(getattr(client, "base_url", "")) \
        else location.removeprefix("/api/v1")
    stop = time.monotonic() + give_up_s
    while True:
        r = client.get(path, headers=headers)
        assert r.status_code == 200, r.text
        job = r.json()
        if job["state"] in FINISHED or time.monotonic() > stop:
            return job
        time.sleep(0.1)
