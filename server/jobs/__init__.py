"""Work the API does off the request: :mod:`~server.jobs.identify_jobs` (identification of an
uploaded recording on a small thread pool, with progress) and
:mod:`~server.jobs.report_cache` (report PDFs rendered a few at a time, and cached once their
session is completed)."""
