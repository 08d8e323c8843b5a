"""Plan owners: the API key that made a plan; Idempotency-Keys scoped to their owner.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 00:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add plan.owner_key_id; make Idempotency-Keys unique per owner."""
    # Plans made before keys existed belong to nobody: only admins may change them.
    op.add_column(
        "plan",
        sa.Column("owner_key_id", sa.String(36), server_default="", nullable=False),
    )
    op.drop_index(op.f("ix_plan_idempotency_key"), table_name="plan")
    op.create_index(
        op.f("ix_plan_owner_key_id_idempotency_key"),
        "plan",
        ["owner_key_id", "idempotency_key"],
        unique=True,
    )


def downgrade() -> None:
    """Drop what upgrade added (fails if two owners used one Idempotency-Key)."""
    op.drop_index(op.f("ix_plan_owner_key_id_idempotency_key"), table_name="plan")
    op.create_index(op.f("ix_plan_idempotency_key"), "plan", ["idempotency_key"], unique=True)
    # In place, as in 0002: a batch copy of plan would cascade-delete its steps and holds.
    with op.batch_alter_table("plan", recreate="never") as batch:
        batch.drop_column("owner_key_id")
