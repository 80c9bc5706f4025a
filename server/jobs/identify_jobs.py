"""Identification jobs: the recording uploaded to ``POST .../profiles/identify`` is fitted on
a small bounded pool of threads, not in the request.

:class:`IdentifyJobs` (one per app, ``app.state.identify_jobs``) holds a
:class:`~concurrent.futures.ThreadPoolExecutor` of ``identify_workers`` threads (default 2).
:meth:`IdentifyJobs.submit` makes the job's row in the store (``queued``; at most
``identify_jobs_per_user`` unfinished per user, counted in the store so every API process
agrees) and queues the fit; the upload's bytes live only in that queued call, so they are
freed once the job has run. A process holds at most ``identify_jobs_total`` uploads at once.
Both limits raise :class:`~sessions.errors.LimitReached` (the route's 429).

A job reports its stages as progress: decoding the upload (0.05), fitting (0.3), fitted
(0.85), storing the profile (0.9), done (1.0) (:func:`sessions.identification.identify_upload`
reports the first three). It ends ``done`` with the new profile version (stored as the
synchronous route did: ``add_profile`` with the recording's provenance and the fit quality,
audited under the user who uploaded) or ``failed`` with the message that used to be the 422's
(a file that is not a recording, a run that barely moves, a method the base profile cannot
serve). :meth:`IdentifyJobs.close` (the app's shutdown) lets running fits finish and fails the
queued ones; a process that dies leaves its jobs to :mod:`sessions.store.jobs`, which reads
them as failed ("interrupted").
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from sessions.errors import LimitReached, NotFound, StoreInputError
from sessions.store.jobs import register_runner, unregister_runner

log = logging.getLogger(__name__)

#: Seconds a client is told to wait (``Retry-After``) when a job limit is reached.
RETRY_AFTER_S = 5
STOPPED = "interrupted: the server stopped before the job ran; upload the recording again"


class IdentifyJobs:
    """The app's identification executor (see the module)."""

    def __init__(self, store: Any, settings: Any):
        self.store = store
        self.settings = settings
        self.runner_id = register_runner()
        self._pool = ThreadPoolExecutor(max_workers=settings.identify_workers,
                                        thread_name_prefix="talus-identify")
        self._lock = threading.RLock()   # a cancel runs _release under it
        self._held: dict[int, Future] = {}
        self._reserved = 0
        self._closed = False

    def submit(self, subject_id: int, robot_id: str, raw: bytes, filename: str, *,
               kind: str, method: str, kv_nm_per_rad: float, bv_nm_s_per_rad: float,
               user: Any) -> dict[str, Any]:
        """The new ``queued`` job (NotFound: no subject; LimitReached: a limit)."""
        limit = self.settings.identify_jobs_total
        with self._lock:
            if self._closed:
                raise LimitReached("the server is stopping: try again shortly",
                                   retry_after_s=RETRY_AFTER_S)
            if len(self._held) + self._reserved >= limit:
                raise LimitReached(f"the server holds {limit} identification jobs (its "
                                   f"limit): try again shortly", retry_after_s=RETRY_AFTER_S)
            self._reserved += 1
        try:
            job = self.store.create_identification_job(
                subject_id, robot_id, kind=kind, method=method, kv_nm_per_rad=kv_nm_per_rad,
                bv_nm_s_per_rad=bv_nm_s_per_rad, filename=filename, upload_bytes=len(raw),
                runner_id=self.runner_id, max_unfinished=self.settings.identify_jobs_per_user,
                by=user)
        except LimitReached as exc:
            exc.retry_after_s = RETRY_AFTER_S
            raise
        finally:
            with self._lock:
                self._reserved -= 1
        params = {"subject_id": subject_id, "robot_id": robot_id, "filename": filename,
                  "kind": kind, "method": method, "kv_nm_per_rad": kv_nm_per_rad,
                  "bv_nm_s_per_rad": bv_nm_s_per_rad}
        with self._lock:
            try:
                future = self._pool.submit(self._run, job["id"], raw, params, user)
            except RuntimeError:                # closed meanwhile
                self.store.fail_identification_job(job["id"], STOPPED)
                raise LimitReached("the server is stopping: try again shortly",
                                   retry_after_s=RETRY_AFTER_S) from None
            self._held[job["id"]] = future
        future.add_done_callback(lambda _f, job_id=job["id"]: self._release(job_id))
        return job

    def _release(self, job_id: int) -> None:
        with self._lock:
            self._held.pop(job_id, None)

    def _run(self, job_id: int, raw: bytes, p: dict[str, Any], user: Any) -> None:
        from sessions import identification
        store = self.store
        if not store.start_identification_job(job_id, "decoding the recording"):
            return

        def progress(fraction: float, stage: str) -> None:
            store.set_identification_job_progress(job_id, fraction, stage)

        try:
            base = None
            try:
                base = store.get_profile(p["subject_id"], p["robot_id"])["profile"]
            except NotFound:
                pass
            profile, recording, fit_quality = identification.identify_upload(
                raw, p["filename"], p["kind"], p["kv_nm_per_rad"], p["bv_nm_s_per_rad"], base,
                method=p["method"], max_inflated_bytes=self.settings.max_inflated_bytes,
                max_inflate_ratio=self.settings.max_inflate_ratio,
                max_rows=self.settings.identify_max_rows, progress=progress)
            progress(0.9, "storing the profile")
            out = store.add_profile(p["subject_id"], p["robot_id"], profile,
                                    source=f"identification:{p['kind']}", recording=recording,
                                    fit_quality=fit_quality, by=user)
            store.finish_identification_job(
                job_id, out["id"], f"done: profile version {out['version']} on {p['robot_id']}")
        except (StoreInputError, NotFound) as exc:
            self._fail(job_id, str(exc))
        except Exception as exc:  # a bug must not leave the job running forever
            log.exception("identification job %s failed", job_id)
            self._fail(job_id, f"internal error while identifying ({type(exc).__name__}); "
                               f"see the server log")

    def _fail(self, job_id: int, error: str) -> None:
        try:
            self.store.fail_identification_job(job_id, error)
        except Exception:
            log.exception("could not record why identification job %s failed", job_id)
            self.store.fail_identification_job(job_id, "failed (the reason could not be "
                                                       "stored; see the server log)")

    def wait(self, job_id: int, timeout_s: float | None = None) -> None:
        """Block until the job this process holds has run (no-op for any other job)."""
        with self._lock:
            future = self._held.get(job_id)
        if future is not None:
            future.exception(timeout=timeout_s)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop taking jobs, let running ones finish, fail the queued ones."""
        with self._lock:
            held = dict(self._held)
            for future in held.values():
                future.cancel()                 # the queued ones; running ones go on
            self._closed = True
        self._pool.shutdown(wait=True, cancel_futures=True)
        for job_id, future in held.items():
            if future.cancelled():
                try:
                    self.store.fail_identification_job(job_id, STOPPED)
                except Exception:  # the store may be gone already
                    log.exception("could not fail identification job %s", job_id)
        unregister_runner(self.runner_id)
