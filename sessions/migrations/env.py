"""Alembic environment: run on the connection the store hands over (see sessions.db)."""

from __future__ import annotations

from alembic import context

from sessions.db import include_name
from sessions.models import Base

config = context.config
connection = config.attributes.get("connection")
if connection is None:  # pragma: no cover - only the store runs migrations
    raise RuntimeError("run migrations through sessions.db.migrate(), not the alembic CLI")

context.configure(connection=connection, target_metadata=Base.metadata,
                  render_as_batch=connection.dialect.name == "sqlite",
                  include_name=include_name)
with context.begin_transaction():
    context.run_migrations()
