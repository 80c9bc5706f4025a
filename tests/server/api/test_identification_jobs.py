"""Identification as a background job: ``POST .../profiles/identify`` answers 202
with the job and its ``Location``; the job ends done with the profile version the synchronous
fit made, or failed with the message that was the 422's; the per-user and per-process caps
answer 429 with ``Retry-After``; a job of a process that is gone reads as interrupted."""

from __future__ import annotations

import subprocess
import threading

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from sessions import identification
from sessions.store import jobs as store_jobs
from tests.support.jobs import follow
from tests.support.store import EXAMPLE_PROFILE

J = "/api/v1/identification-jobs"


def _post(client, headers, subject_id, raw, name="kv5.csv.gz", **form):
    return client.post(f"/api/v1/subjects/{subject_id}/profiles/identify",
                       data={"robot_id": "robot-job", "kind": "impedance",
                             "kv_nm_per_rad": "5", **form},
                       files={"file": (name, raw, "application/octet-stream")},
                       headers=headers)


def _undated(profile: dict) -> dict:
    """The profile without the provenance's fit date (the two fits ran at other times)."""
    out = {**profile, "provenance": {**profile["provenance"]}}
    out["provenance"]["identified"] = {part: {k: v for k, v in fit.items() if k != "date"}
                                       for part, fit in profile["provenance"]["identified"]
                                       .items()}
    return out


def test_a_job_makes_the_profile_the_synchronous_fit_made(client, auth, subject, store, users,
                                                          recordings_dir):
    store.add_profile(subject["id"], "robot-job", EXAMPLE_PROFILE)
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    r = _post(client, auth["therapist"], subject["id"], raw)
    assert r.status_code == 202, r.text
    queued = r.json()
    assert queued["state"] in ("queued", "running", "done") and queued["profile"] is None
    assert queued["subject_id"] == subject["id"] and queued["robot_id"] == "robot-job"
    assert queued["kind"] == "impedance" and queued["method"] == "auto"
    assert queued["upload_bytes"] == len(raw) and queued["filename"] == "kv5.csv.gz"
    job = follow(client, r, auth["therapist"])
    assert job["state"] == "done" and job["progress"] == 1.0 and job["error"] is None
    assert job["message"] == "done: profile version 2 on robot-job"
    # the old synchronous path on the same upload and base profile
    profile, recording, quality = identification.identify_upload(
        raw, "kv5.csv.gz", "impedance", 5.0, 0.0, EXAMPLE_PROFILE, method="auto")
    out = job["profile"]
    assert _undated(out["profile"]) == _undated(profile) and out["recording"] == recording
    assert out["fit_quality"] == quality
    assert out["id"] == store.get_profile(subject["id"], "robot-job")["id"]
    assert out["version"] == 2 and out["source"] == "identification:impedance"
    assert out["created_by"] == job["created_by"] == users["therapist"]["id"]
    audit = [(e["action"], e["username"], e["detail"]) for e in store.audit_entries(200)
             if e["target"] == f"subject:{subject['id']}"]
    assert ("identify", "therapist-1", {"identification_job": job["id"],
                                        "robot_id": "robot-job", "kind": "impedance"}) in audit
    assert ("create", "therapist-1", {"profile": out["id"], "robot_id": "robot-job",
                                      "version": 2}) in audit


def test_the_stages_are_reported_as_progress(recordings_dir):
    raw = (recordings_dir / "ankle-identification-kv5.csv.gz").read_bytes()
    heard: list[tuple[float, str]] = []
    identification.identify_upload(raw, "kv5.csv.gz", "impedance", 5.0, 0.0, None,
                                   progress=lambda f, m: heard.append((f, m)))
    assert [f for f, _ in heard] == [0.05, 0.3, 0.85]
    assert heard[0][1] == "decoding the recording" and heard[1][1].startswith("fitting")
    assert heard[2][1] == "fitted"


def test_a_file_that_is_not_a_recording_fails_the_job_with_the_message(client, auth,
                                                                       subject, store):
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256))
    job = follow(client, _post(client, auth["therapist"], subject["id"], png, name="x.png"),
                 auth["therapist"])
    assert job["state"] == "failed" and job["profile"] is None and job["finished_at"]
    assert job["error"].startswith("file: ") and job["message"] == "failed"
    assert store.list_profiles(subject["id"]) == []


def _friction_run_csv(amplitude_nm: float) -> bytes:
    from sessions.recording_csv import format_bytes
    from tests.estimation.identify.friction_plants import run
    cols = run(amplitude_nm=amplitude_nm, duration_s=30.0, seed=3)
    keep = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad")
    return b"".join(format_bytes({k: cols[k] for k in keep}))


def test_a_refused_fit_fails_naming_the_perturbation_that_would_do(client, auth, subject,
                                                                   store):
    store.add_profile(subject["id"], "robot-job", EXAMPLE_PROFILE)
    job = follow(client, _post(client, auth["therapist"], subject["id"],
                               _friction_run_csv(3.0), name="f.csv"), auth["therapist"])
    assert job["state"] == "failed", job
    assert "barely moves" in job["error"] and "N m peak" in job["error"]
    assert len(store.list_profiles(subject["id"])) == 1


def test_unknown_job_and_unknown_subject_are_404(client, auth):
    for role in ("admin", "therapist", "clinician"):
        r = client.get(f"{J}/2147483647", headers=auth[role])
        assert r.status_code == 404 and "identification job" in r.json()["detail"]
    r = _post(client, auth["therapist"], 2_147_483_000, b"t_s\n0\n", name="x.csv")
    assert r.status_code == 404 and "subject" in r.json()["detail"]


def test_roles(client, auth, subject, store):
    r = _post(client, auth["clinician"], subject["id"], b"t_s\n0\n", name="x.csv")
    assert r.status_code == 403                    # the clinician only reads
    r = _post(client, {}, subject["id"], b"t_s\n0\n", name="x.csv")
    assert r.status_code == 401
    r = _post(client, auth["therapist"], subject["id"], b"t_s\n0\n", name="x.csv")
    job = follow(client, r, auth["therapist"])
    for role in ("admin", "clinician"):            # whoever reads the subject's profiles
        got = client.get(f"{J}/{job['id']}", headers=auth[role])
        assert got.status_code == 200 and got.json()["id"] == job["id"]
    assert client.get(f"{J}/{job['id']}").status_code == 401
    reads = [e for e in store.audit_entries(200) if e["username"] == "clinician-1"
             and e["detail"].get("identification_job") == job["id"]]
    assert reads and reads[0]["action"] == "read"
    assert reads[0]["target"] == f"subject:{subject['id']}"


@pytest.fixture()
def blocked_fit(monkeypatch):
    """identify_upload blocks until ``release`` is set (so jobs stay queued or running)."""
    release = threading.Event()
    real = identification.identify_upload

    def slow(*args, **kwargs):
        release.wait(120)
        return real(*args, **kwargs)

    monkeypatch.setattr(identification, "identify_upload", slow)
    yield release
    release.set()


def test_the_per_user_cap_answers_429_with_retry_after(settings, store, users, auth, subject,
                                                       blocked_fit):
    app = create_app(settings.model_copy(update={"identify_jobs_per_user": 2,
                                                 "identify_workers": 1}),
                     store=store, web=False)
    with TestClient(app) as c:
        first = [_post(c, auth["therapist"], subject["id"], b"t_s\n0\n", name="x.csv")
                 for _ in range(2)]
        assert [r.status_code for r in first] == [202, 202]
        r = _post(c, auth["therapist"], subject["id"], b"t_s\n0\n", name="x.csv")
        assert r.status_code == 429, r.text
        assert int(r.headers["retry-after"]) >= 1 and "at most 2" in r.json()["detail"]
        # another user is not held back by the therapist's jobs
        r = _post(c, auth["admin"], subject["id"], b"t_s\n0\n", name="x.csv")
        assert r.status_code == 202
        blocked_fit.set()
        for r in first:
            assert follow(c, r, auth["therapist"])["state"] == "failed"
        r = _post(c, auth["therapist"], subject["id"], b"t_s\n0\n", name="x.csv")
        assert r.status_code == 202                    # room again once they ended
        follow(c, r, auth["therapist"])


def test_the_per_process_cap_answers_429_and_shutdown_fails_queued_jobs(
        settings, store, users, auth, subject, blocked_fit):
    app = create_app(settings.model_copy(update={"identify_jobs_total": 2,
                                                 "identify_workers": 1}),
                     store=store, web=False)
    with TestClient(app) as c:
        a = _post(c, auth["therapist"], subject["id"], b"t_s\n0\n", name="x.csv")
        b = _post(c, auth["admin"], subject["id"], b"t_s\n0\n", name="x.csv")
        assert (a.status_code, b.status_code) == (202, 202)
        r = _post(c, auth["admin"], subject["id"], b"t_s\n0\n", name="x.csv")
        assert r.status_code == 429 and "retry-after" in r.headers
        jobs = app.state.identify_jobs

        def release_once_closing():                     # the running one may then finish
            while not jobs.closed:
                threading.Event().wait(0.01)
            blocked_fit.set()

        threading.Thread(target=release_once_closing, daemon=True).start()
    # the app stopped: the job still queued behind the running one was failed
    states = {store.get_identification_job(x.json()["id"])["state"] for x in (a, b)}
    assert states == {"failed"}
    errors = [store.get_identification_job(x.json()["id"])["error"] for x in (a, b)]
    assert any(e.startswith("interrupted: the server stopped") for e in errors), errors


def _orphan(store, subject, runner_pid: int, runner_id: str) -> int:
    job = store.create_identification_job(subject["id"], "robot-job", kind="impedance",
                                          method="auto", kv_nm_per_rad=5, bv_nm_s_per_rad=0,
                                          filename="x.csv", upload_bytes=1,
                                          runner_id=runner_id, max_unfinished=1)
    import sqlalchemy as sa

    from sessions.models import IdentificationJob
    with store.write() as s:
        s.execute(sa.update(IdentificationJob).where(IdentificationJob.id == job["id"])
                  .values(runner_pid=runner_pid, state="running"))
    return job["id"]


@pytest.mark.integration
def test_a_job_left_running_by_a_dead_process_reads_as_interrupted(client, auth, subject,
                                                                   store):
    gone = subprocess.Popen(["true"])
    gone.wait()
    job_id = _orphan(store, subject, gone.pid, "some-runner")
    r = client.get(f"{J}/{job_id}", headers=auth["clinician"])
    assert r.status_code == 200
    assert r.json()["state"] == "failed" and r.json()["error"].startswith("interrupted")
    # this process, but an executor that was closed
    import os
    closed = store_jobs.register_runner()
    store_jobs.unregister_runner(closed)
    job_id = _orphan(store, subject, os.getpid(), closed)
    assert store.get_identification_job(job_id)["error"].startswith("interrupted")
    # a live runner's job is left alone
    live = store_jobs.register_runner()
    try:
        job_id = _orphan(store, subject, os.getpid(), live)
        assert store.get_identification_job(job_id)["state"] == "running"
    finally:
        store_jobs.unregister_runner(live)


def test_the_openapi_document_gives_the_202_the_429_and_the_job_route(app):
    doc = app.openapi()
    post = doc["paths"]["/api/v1/subjects/{subject_id}/profiles/identify"]["post"]
    job_ref = "#/components/schemas/IdentificationJobPublic"
    assert set(post["responses"]) == {"202", "401", "403", "404", "408", "422", "429"}
    accepted = post["responses"]["202"]
    assert accepted["content"]["application/json"]["schema"]["$ref"] == job_ref
    assert accepted["headers"]["Location"]["required"] is True
    assert accepted["links"]["GetIdentificationJob"]["parameters"] == {
        "job_id": "$response.body#/id"}
    busy = post["responses"]["429"]
    assert busy["headers"]["Retry-After"]["schema"] == {"type": "integer", "minimum": 1}
    get = doc["paths"]["/api/v1/identification-jobs/{job_id}"]["get"]
    assert set(get["responses"]) == {"200", "401", "403", "404", "422"}
    assert get["responses"]["200"]["content"]["application/json"]["schema"]["$ref"] == job_ref
    job = doc["components"]["schemas"]["IdentificationJobPublic"]
    assert job["properties"]["state"]["enum"] == ["queued", "running", "done", "failed"]
    assert job["properties"]["progress"]["minimum"] == 0
    assert job["properties"]["progress"]["maximum"] == 1
