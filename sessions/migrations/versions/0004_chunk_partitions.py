"""Sample chunks: a ``created_at`` column; on PostgreSQL the table becomes partitioned by
month on it (``sessions.partitions``). SQLite only gains the column.

Existing chunks take their session's ``started_at``. On PostgreSQL the old table is renamed,
the partitioned one made with the same columns, index, foreign key and id sequence, the
rows copied over and the old table dropped, all in the migration's transaction.

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

from sessions import partitions

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

COLUMNS = "id, session_id, seq0, seq1, n, t0_s, t1_s, codec, data"


def upgrade() -> None:
    conn = op.get_bind()
    if conn.dialect.name != "postgresql":
        with op.batch_alter_table("chunks") as batch:
            batch.add_column(sa.Column("created_at", sa.DateTime(timezone=True), nullable=False,
                                       server_default=sa.text("CURRENT_TIMESTAMP")))
        op.execute("UPDATE chunks SET created_at = (SELECT started_at FROM sessions "
                   "WHERE sessions.id = chunks.session_id)")
        return
    op.execute("ALTER TABLE chunks RENAME TO chunks_unpartitioned")
    op.execute("ALTER INDEX ix_chunks_session_t0 RENAME TO ix_chunks_unpartitioned_session_t0")
    op.execute("ALTER TABLE chunks_unpartitioned RENAME CONSTRAINT chunks_pkey "
               "TO chunks_unpartitioned_pkey")
    op.execute("ALTER SEQUENCE chunks_id_seq OWNED BY NONE")
    op.execute("""
        CREATE TABLE chunks (
            id BIGINT NOT NULL DEFAULT nextval('chunks_id_seq'),
            session_id INTEGER NOT NULL REFERENCES sessions (id),
            seq0 BIGINT NOT NULL,
            seq1 BIGINT NOT NULL,
            n INTEGER NOT NULL,
            t0_s DOUBLE PRECISION NOT NULL,
            t1_s DOUBLE PRECISION NOT NULL,
            codec VARCHAR(16) NOT NULL,
            data BYTEA NOT NULL,
            created_at TIMESTAMP WITH TIME ZONE NOT NULL DEFAULT CURRENT_TIMESTAMP,
            CONSTRAINT chunks_pkey PRIMARY KEY (id, created_at)
        ) PARTITION BY RANGE (created_at)""")
    op.execute("ALTER SEQUENCE chunks_id_seq OWNED BY chunks.id")
    op.execute("CREATE INDEX ix_chunks_session_t0 ON chunks (session_id, t0_s)")
    oldest = conn.execute(sa.text(
        "SELECT min(s.started_at) FROM chunks_unpartitioned c "
        "JOIN sessions s ON s.id = c.session_id")).scalar()
    partitions.ensure_months(conn, since=oldest)
    op.execute(f"INSERT INTO chunks ({COLUMNS}, created_at) SELECT "
               f"{', '.join('c.' + c.strip() for c in COLUMNS.split(','))}, s.started_at "
               f"FROM chunks_unpartitioned c JOIN sessions s ON s.id = c.session_id")
    op.execute("DROP TABLE chunks_unpartitioned")


def downgrade() -> None:
    conn = op.get_bind()
    if conn.dialect.name != "postgresql":
        with op.batch_alter_table("chunks") as batch:
            batch.drop_column("created_at")
        return
    op.execute("ALTER TABLE chunks RENAME TO chunks_partitioned")
    op.execute("ALTER INDEX ix_chunks_session_t0 RENAME TO ix_chunks_partitioned_session_t0")
    op.execute("ALTER TABLE chunks_partitioned RENAME CONSTRAINT chunks_pkey "
               "TO chunks_partitioned_pkey")
    op.execute("ALTER SEQUENCE chunks_id_seq OWNED BY NONE")
    op.execute("""
        CREATE TABLE chunks (
            id BIGINT NOT NULL DEFAULT nextval('chunks_id_seq') PRIMARY KEY,
            session_id INTEGER NOT NULL REFERENCES sessions (id),
            seq0 BIGINT NOT NULL, seq1 BIGINT NOT NULL, n INTEGER NOT NULL,
            t0_s DOUBLE PRECISION NOT NULL, t1_s DOUBLE PRECISION NOT NULL,
            codec VARCHAR(16) NOT NULL, data BYTEA NOT NULL)""")
    op.execute("ALTER SEQUENCE chunks_id_seq OWNED BY chunks.id")
    op.execute("CREATE INDEX ix_chunks_session_t0 ON chunks (session_id, t0_s)")
    op.execute(f"INSERT INTO chunks ({COLUMNS}) SELECT {COLUMNS} FROM chunks_partitioned")
    op.execute("DROP TABLE chunks_partitioned CASCADE")
