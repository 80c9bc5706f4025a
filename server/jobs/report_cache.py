"""Report rendering with bounded concurrency and a cache.

A report PDF takes a second or more of CPU (matplotlib) and a database connection while
its data is read; forty at once took 388 s of CPU, gigabytes of memory and every pooled
connection (then 500s). :class:`ReportGate` (one per API process) bounds that:

- **at most** ``report_workers`` **renders at once**; one more is answered 429 with
  ``Retry-After: report_retry_after_s`` at once, without touching the store beyond the
  cheap key below (no queue that holds threads and connections while it waits);
- **a cache** of the last ``report_cache_entries`` PDFs. Only reports of completed
  sessions are kept: a completed session is read-only (no mark, alert or phase joins it),
  so its report is fixed by its id, its end and its subject's record, which form the key
  (``ended_at`` and the whole subject row: an edited subject renders afresh). A progress
  report is kept while all of the subject's sessions are completed, keyed by the subject
  row and every session's id and end. A hit is served without a render, and without the
  render limit.

Every download is still audited by its route.
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

from fastapi import HTTPException, status


class ReportsBusy(HTTPException):
    """Every render slot is taken (answered 429 with ``Retry-After``)."""

    def __init__(self, retry_after_s: int):
        super().__init__(status.HTTP_429_TOO_MANY_REQUESTS,
                         detail=f"reports are being rendered for others: retry in "
                                f"{retry_after_s} s",
                         headers={"Retry-After": str(retry_after_s)})


def fingerprint(*parts) -> str:
    """A stable digest of JSON-able parts (datetimes as text)."""
    text = json.dumps(parts, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class ReportGate:
    """At most ``workers`` renders at once, and an LRU cache of ``entries`` PDFs."""

    def __init__(self, workers: int, entries: int, retry_after_s: int):
        self._slots = threading.BoundedSemaphore(workers)
        self._cache: OrderedDict[Hashable, bytes] = OrderedDict()
        self._lock = threading.Lock()
        self.entries = entries
        self.retry_after_s = retry_after_s
        #: renders done, cache hits served, requests refused busy (for tests and logs)
        self.renders = self.hits = self.refused = 0

    def get(self, key: Hashable | None, render: Callable[[], bytes]) -> bytes:
        """The cached PDF of ``key`` (None: never cached), or ``render()`` in a free slot
        (else :class:`ReportsBusy`)."""
        if key is not None:
            with self._lock:
                data = self._cache.get(key)
                if data is not None:
                    self._cache.move_to_end(key)
                    self.hits += 1
                    return data
        if not self._slots.acquire(blocking=False):
            with self._lock:
                self.refused += 1
            raise ReportsBusy(self.retry_after_s)
        try:
            data = render()
        finally:
            self._slots.release()
        with self._lock:
            self.renders += 1
            if key is not None:
                self._cache[key] = data
                while len(self._cache) > self.entries:
                    self._cache.popitem(last=False)
        return data


_made = threading.Lock()


def report_gate(app, settings) -> ReportGate:
    """The app's gate, made on first use."""
    gate = getattr(app.state, "talus_report_gate", None)
    if gate is None:
        with _made:
            gate = getattr(app.state, "talus_report_gate", None)
            if gate is None:
                gate = ReportGate(settings.report_workers, settings.report_cache_entries,
                                  int(settings.report_retry_after_s))
                app.state.talus_report_gate = gate
    return gate
