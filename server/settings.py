"""Service settings (pydantic-settings), built by :func:`load_settings`, never at import.

Environment: ``TALUS_SECRET_KEY`` (required: signs the access tokens),
``TALUS_DATA_DIR`` or ``TALUS_DATABASE_URL`` (the store), ``TALUS_TOKEN_EXPIRE_MINUTES``,
``TALUS_MAX_BODY_BYTES``, ``TALUS_MAX_UPLOAD_BYTES``, ``TALUS_LOGIN_*`` (backoff), and the
hardening settings (``TALUS_FORWARDED_ALLOW_IPS``, ``TALUS_MAX_INFLATED_BYTES``,
``TALUS_MAX_INFLATE_RATIO``, ``TALUS_API_DOCS``, ``TALUS_LIVE_STREAMS_*``,
``TALUS_VIEWERS_*``, ``TALUS_VIEWER_IDLE_S``), ``TALUS_IDENTIFY_*`` (identification jobs;
docs/deployment.md lists them all).

There is no shipped secret. A missing ``TALUS_SECRET_KEY`` is refused with a
:class:`SettingsError`, unless the data folder holds a ``secret.key`` file that the
operator made on purpose with ``talus serve --init-secret`` (mode 0600, checked).
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path
from typing import Any

from pydantic import Field, SecretStr, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

SECRET_FILE = "secret.key"
MIN_SECRET_CHARS = 32


class SettingsError(RuntimeError):
    """The service cannot start with these settings (the message says what to do)."""


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TALUS_", extra="ignore")

    secret_key: SecretStr | None = None
    data_dir: Path | None = None
    database_url: str | None = None
    token_expire_minutes: float = Field(60.0, gt=0, le=7 * 24 * 60)
    #: How long after its password login a token may still be refreshed
    #: (``POST /auth/refresh``): a long export or a coordinator's script keeps going
    #: without re-sending the password, and a stolen token dies by this time at the latest.
    session_max_hours: float = Field(12.0, gt=0, le=30 * 24)
    #: Largest JSON request body; larger ones get a 422 naming ``body``.
    max_body_bytes: int = Field(256 * 1024, gt=0)
    #: Largest identification recording upload (CSV, possibly gzipped).
    max_upload_bytes: int = Field(64 * 1024 * 1024, gt=0)
    login_user_threshold: int = Field(5, ge=1)
    login_ip_threshold: int = Field(50, ge=1)
    #: failures of one account over every address before it is slowed (but from an
    #: address it logged in from within ``login_known_address_days``: server.auth.throttle)
    login_account_threshold: int = Field(20, ge=1)
    login_known_address_days: float = Field(30.0, gt=0)
    #: slow clients (server.http.timeouts): request headers complete within this long of their
    #: first byte; each part of a body within ``body_idle_timeout_s`` of the previous
    #: one, the whole body within ``body_timeout_s``; an idle keep-alive connection
    #: closed after ``keep_alive_timeout_s``; at most ``max_connections`` connections
    #: (more are answered 503)
    header_timeout_s: float = Field(10.0, gt=0)
    body_idle_timeout_s: float = Field(10.0, gt=0)
    body_timeout_s: float = Field(300.0, gt=0)
    keep_alive_timeout_s: float = Field(5.0, gt=0)
    max_connections: int = Field(1000, ge=1)
    #: report PDFs rendered at once per process (more: 429), and PDFs of completed
    #: sessions kept (server.jobs.report_cache)
    #: sample rows an identification upload may have (its job's memory is bounded by
    #: them, not by what the upload inflates to: sessions.identification)
    identify_max_rows: int = Field(2_000_000, ge=2)
    report_workers: int = Field(2, ge=1)
    report_cache_entries: int = Field(32, ge=0)
    report_retry_after_s: float = Field(5.0, gt=0)
    login_base_delay_s: float = Field(1.0, gt=0)
    login_max_delay_s: float = Field(300.0, gt=0)
    jwt_algorithm: str = "HS256"
    # -- hardening (docs/deployment.md, "Settings") ------------------------------------------
    #: Proxies whose X-Forwarded-For/-Proto are believed (comma-separated addresses or
    #: networks, ``*`` for any); empty: none, the peer address is the client's.
    forwarded_allow_ips: str = ""
    #: Largest inflated size of a gzipped upload, and largest inflated/compressed ratio.
    max_inflated_bytes: int = Field(512 * 1024 * 1024, gt=0)
    max_inflate_ratio: float = Field(100.0, gt=1)
    #: Serve the API docs (/docs, /openapi.json) to logged-in users; off in production if
    #: wanted (the document then 404s).
    api_docs: bool = True
    #: Live WebSocket streams and 3D views: at most this many per user and in total.
    live_streams_per_user: int = Field(8, ge=1)
    live_streams_total: int = Field(64, ge=1)
    viewers_per_user: int = Field(4, ge=1)
    viewers_total: int = Field(16, ge=1)
    #: A 3D view nobody has watched for this long is stopped (its thread and port freed).
    viewer_idle_s: float = Field(60.0, gt=0)
    #: Identification jobs (``POST .../profiles/identify``): worker threads per API process,
    #: queued or running jobs per user (all processes), and uploads a process holds at once
    #: (each up to ``max_upload_bytes`` in memory until its job runs); more are a 429.
    identify_workers: int = Field(2, ge=1, le=32)
    identify_jobs_per_user: int = Field(4, ge=1)
    identify_jobs_total: int = Field(16, ge=1)


def secret_path(data_dir: str | os.PathLike) -> Path:
    return Path(data_dir).expanduser() / SECRET_FILE


def init_secret(data_dir: str | os.PathLike) -> Path:
    """Write a new random secret to ``DATA_DIR/secret.key`` (0600) if there is none."""
    from sessions.db import private_dir
    private_dir(data_dir)               # a folder Talus creates is mode 0700
    path = secret_path(data_dir)
    if path.exists():
        return path
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_urlsafe(48) + "\n")
    return path


def _read_secret_file(path: Path) -> str:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise SettingsError(f"{path} is readable by others (mode {mode:o}); "
                            f"run: chmod 600 {path}")
    return path.read_text().strip()


def load_settings(**overrides: Any) -> Settings:
    """Settings from the environment and ``overrides``; refuses to run without a secret."""
    try:
        settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        first = exc.errors()[0]
        name = ".".join(str(p) for p in first["loc"])
        raise SettingsError(f"setting TALUS_{name.upper()}: {first['msg']}") from None
    if settings.secret_key is None and settings.data_dir is not None:
        path = secret_path(settings.data_dir)
        if path.exists():
            settings.secret_key = SecretStr(_read_secret_file(path))
    if settings.secret_key is None:
        raise SettingsError(
            "no secret key: set TALUS_SECRET_KEY (at least 32 random characters, e.g. "
            "python -c 'import secrets; print(secrets.token_urlsafe(48))'), or create "
            "one in the data folder with: talus serve --init-secret --data-dir DIR")
    if len(settings.secret_key.get_secret_value()) < MIN_SECRET_CHARS:
        raise SettingsError(f"TALUS_SECRET_KEY is too short: use at least "
                            f"{MIN_SECRET_CHARS} random characters")
    return settings
