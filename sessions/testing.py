"""Throw-away stores for tests, on SQLite or, with ``TALUS_TEST_DATABASE_URL``, PostgreSQL.

On PostgreSQL each store lives in a fresh schema (``talus_test_<random>``) selected
through the connection's ``search_path`` and dropped afterwards, so test runs of
several engineers on one server do not see each other.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import quote

import numpy as np
import sqlalchemy as sa

ENV = "TALUS_TEST_DATABASE_URL"

#: The thesis's mock-up profile (DESIGN.md) and a plausible subject.
EXAMPLE_PROFILE = {
    "inertia_kg_m2": 0.0281, "damping_nm_s_per_rad": 0.761, "stiffness_nm_per_rad": 1.2,
    "gravity": {"mass_kg": 0.272, "com_distance_m": 0.047},
    "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                 "stick_velocity_rad_s": 0.05}}
EXAMPLE_SUBJECT = {"code": "S01", "body_mass_kg": 70.0, "foot_length_m": 0.26,
                   "affected_side": "left"}


def env_database_url() -> str | None:
    return os.environ.get(ENV) or None


@contextmanager
def temporary_database_url() -> Iterator[str]:
    """A URL for an empty store (SQLite file in a temp dir, or a fresh PostgreSQL schema)."""
    base = env_database_url()
    if not base:
        with tempfile.TemporaryDirectory(prefix="talus-store-") as d:
            yield f"sqlite:///{d}/talus.sqlite3"
        return
    schema = f"talus_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
        sep = "&" if "?" in base else "?"
        yield f"{base}{sep}options={quote(f'-csearch_path={schema}')}"
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        admin.dispose()


@contextmanager
def temporary_store(**kwargs) -> Iterator:
    """An open, migrated, empty :class:`sessions.store.Store`, closed and removed after."""
    from sessions.store import open_store
    with temporary_database_url() as url:
        store = open_store(database_url=url, **kwargs)
        try:
            yield store
        finally:
            store.close()


def synthetic_stream(n: int, seed: int = 0, t0: float = 0.0, seq0: int = 0):
    """A 2 kHz stream like the mock-up's: seq, samples, estimates (seeded noise)."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / 2000.0
    theta = 0.3 * np.sin(2 * np.pi * 0.4 * t) + 2e-4 * rng.standard_normal(n)
    theta_dot = 0.3 * 2 * np.pi * 0.4 * np.cos(2 * np.pi * 0.4 * t) + 5e-3 * rng.standard_normal(n)
    tau_robot = 20.0 * (0.1 * np.sin(2 * np.pi * 0.4 * t) - theta) + 0.05 * rng.standard_normal(n)
    tau_ext = -1.2 * theta + 0.5 * np.sin(2 * np.pi * 1.1 * t) + 0.02 * rng.standard_normal(n)
    tau_ankle = tau_ext + 0.1 * rng.standard_normal(n)
    samples = {"t_s": t, "theta_rad": theta, "theta_dot_rad_s": theta_dot,
               "tau_robot_nm": tau_robot, "theta_ref_rad": 0.1 * np.sin(2 * np.pi * 0.4 * t),
               "tau_ext_nm": tau_ext}
    estimates = {"tau_ankle_nm": tau_ankle, "tau_passive_nm": -1.2 * theta,
                 "tau_active_nm": tau_ankle + 1.2 * theta,
                 "tau_ankle_std_nm": 0.05 + 0.001 * rng.standard_normal(n)}
    return seq0 + np.arange(n, dtype=np.int64), samples, estimates
