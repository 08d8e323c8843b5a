"""The worker of an ingest job: the process that runs it, so that a successor can fail it at once.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15 00:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add ingest_job.worker (jobs recorded before it have none: their heartbeat decides)."""
    op.add_column("ingest_job", sa.Column("worker", sa.String(200), nullable=True))


def downgrade() -> None:
    """Drop what upgrade added."""
    # In place, as in 0002: a batch copy of the table is not needed to drop one column.
    with op.batch_alter_table("ingest_job", recreate="never") as batch:
        batch.drop_column("worker")
