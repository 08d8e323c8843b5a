"""Idempotency keys of plan requests, plan revisions for their graphs, an expiry index.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 00:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | Sequence[str] | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add plan.idempotency_key (unique), request_hash, revision, graph_revision; index expiry."""
    op.add_column("plan", sa.Column("idempotency_key", sa.String(200), nullable=True))
    op.add_column("plan", sa.Column("request_hash", sa.String(64), nullable=True))
    # Existing plans start at revision 0 with no graph revision: the sweep rewrites their
    # graphs once.
    op.add_column(
        "plan", sa.Column("revision", sa.Integer(), server_default=sa.text("0"), nullable=False)
    )
    op.add_column("plan", sa.Column("graph_revision", sa.Integer(), nullable=True))
    op.create_index(op.f("ix_plan_idempotency_key"), "plan", ["idempotency_key"], unique=True)
    op.create_index(
        op.f("ix_reservation_status_expires_at"), "reservation", ["status", "expires_at"]
    )


def downgrade() -> None:
    """Drop what upgrade added."""
    op.drop_index(op.f("ix_reservation_status_expires_at"), table_name="reservation")
    op.drop_index(op.f("ix_plan_idempotency_key"), table_name="plan")
    # ALTER TABLE ... DROP COLUMN in place (SQLite 3.35+): batch mode would copy the table,
    # and dropping the old copy would cascade-delete every plan's steps and reservations.
    with op.batch_alter_table("plan", recreate="never") as batch:
        batch.drop_column("graph_revision")
        batch.drop_column("revision")
        batch.drop_column("request_hash")
        batch.drop_column("idempotency_key")
