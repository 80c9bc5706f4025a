"""Identification jobs: an upload's identification as a row with a state and a progress.

A job is ``queued`` when the API accepts the upload, ``running`` while a worker thread of
that API process fits it, and ends ``done`` (with the new profile version) or ``failed``
(with the message a synchronous call would have answered as a 422). The upload itself is
never stored: it stays in the memory of the process that accepted it until the job runs.

**A job of a dead process reads as failed.** The row names its runner (host, pid and the
id of the executor, :func:`register_runner`). When a ``queued`` or ``running`` job is read
(or counted against the per-user cap) and its runner is gone, it becomes ``failed`` with
``error`` "interrupted: ...": on this host the runner is gone when its process is, or, in
this very process, when its executor has been closed; a runner on another host is taken
for gone when the job has not changed for :data:`JOB_STALE_AFTER_S`.

**At most** ``max_unfinished`` queued or running jobs per user:
:meth:`JobsMixin.create_identification_job` counts them under a lock on the user's row (the
writer's lock on SQLite), so two requests at once cannot both pass, and raises
:class:`~sessions.errors.LimitReached` (the API's 429) beyond.
"""

from __future__ import annotations

import os
import re
import socket
import threading
import uuid
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession

from sessions import audit
from sessions.errors import LimitReached
from sessions.models import IdentificationJob, ProfileVersion, Subject, User, utcnow
from sessions.store.base import StoreBase, row
from sessions.store.recovery import _pid_alive
from sessions.store.subjects import _profile

#: A job of a runner on another host that has not changed for this long is taken as lost.
JOB_STALE_AFTER_S = 3600.0
UNFINISHED = ("queued", "running")
INTERRUPTED = ("interrupted: the API process that held this job stopped before it "
               "finished; upload the recording again")

_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
_live_runners: set[str] = set()
_runners_lock = threading.Lock()


def register_runner() -> str:
    """A new runner id for an executor of this process (live until unregistered)."""
    runner = uuid.uuid4().hex
    with _runners_lock:
        _live_runners.add(runner)
    return runner


def unregister_runner(runner: str) -> None:
    with _runners_lock:
        _live_runners.discard(runner)


def _runner_gone(job: IdentificationJob, now) -> bool:
    if job.runner_host == socket.gethostname()[:255]:
        if job.runner_pid == os.getpid():
            with _runners_lock:
                return job.runner_id not in _live_runners
        return not _pid_alive(job.runner_pid)
    return now - job.updated_at > timedelta(seconds=JOB_STALE_AFTER_S)


def printable(text: str, limit: int) -> str:
    """``text`` with control characters escaped (PostgreSQL's text refuses NUL; an upload's
    header or name may hold anything), cut to ``limit`` characters."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", text)[:limit]


def _fail(job: IdentificationJob, error: str, now) -> None:
    job.state = "failed"
    job.error = printable(error, 4000)
    job.message = "failed"
    job.updated_at = job.finished_at = now


def _reap(job: IdentificationJob, now) -> bool:
    """Fail ``job`` if it is unfinished and its runner is gone; whether it did."""
    if job.state in UNFINISHED and _runner_gone(job, now):
        _fail(job, INTERRUPTED, now)
        return True
    return False


def _job(s: OrmSession, j: IdentificationJob) -> dict[str, Any]:
    profile = s.get(ProfileVersion, j.profile_id) if j.profile_id is not None else None
    return {"id": j.id, "subject_id": j.subject_id, "robot_id": j.robot_id, "kind": j.kind,
            "method": j.method, "kv_nm_per_rad": j.kv_nm_per_rad,
            "bv_nm_s_per_rad": j.bv_nm_s_per_rad, "filename": j.filename,
            "upload_bytes": j.upload_bytes, "state": j.state, "progress": j.progress,
            "message": j.message, "profile": _profile(profile) if profile else None,
            "error": j.error, "created_by": j.created_by, "created_at": j.created_at,
            "started_at": j.started_at, "finished_at": j.finished_at}


class JobsMixin(StoreBase):
    """Identification jobs (see the module)."""

    def create_identification_job(self, subject_id: int, robot_id: str, *, kind: str,
                                  method: str, kv_nm_per_rad: float, bv_nm_s_per_rad: float,
                                  filename: str, upload_bytes: int, runner_id: str,
                                  max_unfinished: int, by: Any = None) -> dict[str, Any]:
        """A ``queued`` job (NotFound for a missing subject, LimitReached over the cap)."""
        now = utcnow()
        with self.write() as s:
            row(s, Subject, subject_id, "subject")
            user_id = getattr(by, "id", None)
            if user_id is not None:
                row(s, User, user_id, "user", lock=True)     # one creation at a time
                mine = s.scalars(sa.select(IdentificationJob).where(
                    IdentificationJob.created_by == user_id,
                    IdentificationJob.state.in_(UNFINISHED))).all()
                unfinished = [j for j in mine if not _reap(j, now)]
                if len(unfinished) >= max_unfinished:
                    raise LimitReached(f"you have {len(unfinished)} identification jobs "
                                       f"queued or running (at most {max_unfinished}): wait "
                                       f"for one to finish")
            j = IdentificationJob(
                subject_id=subject_id, robot_id=robot_id, kind=kind, method=method,
                kv_nm_per_rad=float(kv_nm_per_rad), bv_nm_s_per_rad=float(bv_nm_s_per_rad),
                filename=printable(filename, 200), upload_bytes=int(upload_bytes),
                state="queued",
                progress=0.0, message="queued", runner_host=socket.gethostname()[:255],
                runner_pid=os.getpid(), runner_id=runner_id, created_by=user_id,
                created_at=now, updated_at=now)
            s.add(j)
            s.flush()
            audit.record(s, by, "identify", f"subject:{subject_id}",
                         {"identification_job": j.id, "robot_id": robot_id, "kind": kind})
            return _job(s, j)

    def get_identification_job(self, job_id: int) -> dict[str, Any]:
        """The job (NotFound if absent); an unfinished job of a gone runner is failed first."""
        with self.read() as s:
            j = row(s, IdentificationJob, job_id, "identification job")
            if not (j.state in UNFINISHED and _runner_gone(j, utcnow())):
                return _job(s, j)
        with self.write() as s:
            j = row(s, IdentificationJob, job_id, "identification job", lock=True)
            _reap(j, utcnow())
            return _job(s, j)

    def start_identification_job(self, job_id: int, message: str) -> bool:
        """``queued`` -> ``running``; False if the job is no longer queued."""
        with self.write() as s:
            j = row(s, IdentificationJob, job_id, "identification job", lock=True)
            if j.state != "queued":
                return False
            j.state, j.message, j.progress = "running", printable(message, 500), 0.0
            j.started_at = j.updated_at = utcnow()
            return True

    def set_identification_job_progress(self, job_id: int, progress: float,
                                        message: str) -> None:
        with self.write() as s:
            j = row(s, IdentificationJob, job_id, "identification job", lock=True)
            if j.state == "running":
                j.progress = min(1.0, max(0.0, float(progress)))
                j.message = printable(message, 500)
                j.updated_at = utcnow()

    def finish_identification_job(self, job_id: int, profile_id: int, message: str) -> None:
        with self.write() as s:
            j = row(s, IdentificationJob, job_id, "identification job", lock=True)
            j.state, j.progress, j.profile_id = "done", 1.0, profile_id
            j.message = printable(message, 500)
            j.updated_at = j.finished_at = utcnow()

    def fail_identification_job(self, job_id: int, error: str) -> None:
        with self.write() as s:
            j = row(s, IdentificationJob, job_id, "identification job", lock=True)
            if j.state in UNFINISHED:
                _fail(j, error, utcnow())
