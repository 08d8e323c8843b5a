"""Initial schema: agents, plans and their steps, reservations, ingest jobs, API keys.

Revision ID: 0001
Revises:
Create Date: 2025-01-01 00:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0001"
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Frozen copies of the types in app.db: a migration must not change when the models do.
TZ = sa.DateTime(timezone=True)
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    """Create every table; on PostgreSQL also the no-overlapping-holds constraint."""
    op.create_table(
        "agent",
        sa.Column("id", sa.String(200), nullable=False),
        sa.Column("speed_mps", sa.Float(), nullable=False),
        sa.Column("observation_radius_km", sa.Float(), nullable=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_agent")),
    )
    op.create_table(
        "plan",
        sa.Column("id", sa.String(36), nullable=False),
        sa.Column("planner", sa.String(50), nullable=False),
        sa.Column("dataset", sa.String(200), nullable=True),
        sa.Column("kg_version", sa.String(200), nullable=True),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("request", JSON, nullable=True),
        sa.Column("response", JSON, nullable=True),
        sa.CheckConstraint("status IN ('active', 'released')", name=op.f("ck_plan_status")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_plan")),
    )
    op.create_table(
        "plan_step",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("plan_id", sa.String(36), nullable=False),
        sa.Column("agent_id", sa.String(200), nullable=False),
        sa.Column("step_index", sa.Integer(), nullable=False),
        sa.Column("frame_index", sa.Integer(), nullable=False),
        sa.Column("frame_time", TZ, nullable=False),
        sa.Column("waypoint", sa.String(2048), nullable=False),
        sa.Column("lat", sa.Float(), nullable=False),
        sa.Column("lon", sa.Float(), nullable=False),
        sa.Column("expected_events", sa.Float(), nullable=False),
        sa.Column("hazard_exposure", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(
            ["agent_id"], ["agent.id"], name=op.f("fk_plan_step_agent_id_agent")
        ),
        sa.ForeignKeyConstraint(
            ["plan_id"], ["plan.id"], name=op.f("fk_plan_step_plan_id_plan"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_plan_step")),
        sa.UniqueConstraint(
            "plan_id",
            "agent_id",
            "step_index",
            name=op.f("uq_plan_step_plan_id_agent_id_step_index"),
        ),
    )
    op.create_table(
        "reservation",
        sa.Column("id", sa.String(36), nullable=False),
        sa.Column("plan_id", sa.String(36), nullable=False),
        sa.Column("agent_id", sa.String(200), nullable=False),
        sa.Column("waypoint", sa.String(2048), nullable=False),
        sa.Column("start", TZ, nullable=False),
        sa.Column("end", TZ, nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("expires_at", TZ, nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.CheckConstraint(
            "status IN ('held', 'released', 'expired')", name=op.f("ck_reservation_status")
        ),
        sa.CheckConstraint('start < "end"', name=op.f("ck_reservation_interval")),
        sa.ForeignKeyConstraint(
            ["agent_id"], ["agent.id"], name=op.f("fk_reservation_agent_id_agent")
        ),
        sa.ForeignKeyConstraint(
            ["plan_id"], ["plan.id"], name=op.f("fk_reservation_plan_id_plan"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_reservation")),
    )
    op.create_index(op.f("ix_reservation_waypoint_status"), "reservation", ["waypoint", "status"])
    op.create_index(op.f("ix_reservation_agent_id"), "reservation", ["agent_id"])
    op.create_index(op.f("ix_reservation_plan_id"), "reservation", ["plan_id"])
    if op.get_bind().dialect.name == "postgresql":
        # btree_gist supplies GiST "=" for text. The constraint is the guarantee that holds
        # across replicas: two held reservations of one waypoint never overlap in time.
        op.execute("CREATE EXTENSION IF NOT EXISTS btree_gist")
        op.execute(
            "ALTER TABLE reservation ADD CONSTRAINT ex_reservation_held_overlap "
            "EXCLUDE USING gist (waypoint WITH =, tstzrange(start, \"end\", '[)') WITH &&) "
            "WHERE (status = 'held')"
        )
    op.create_table(
        "ingest_job",
        sa.Column("id", sa.String(36), nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("progress", sa.Float(), nullable=False),
        sa.Column("source", sa.Text(), nullable=False),
        sa.Column("dataset", sa.String(200), nullable=True),
        sa.Column("counts", JSON, nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("updated_at", TZ, nullable=False),
        sa.Column("finished_at", TZ, nullable=True),
        sa.CheckConstraint(
            "status IN ('queued', 'running', 'succeeded', 'failed')",
            name=op.f("ck_ingest_job_status"),
        ),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name=op.f("ck_ingest_job_progress")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_ingest_job")),
    )
    op.create_table(
        "api_key",
        sa.Column("id", sa.String(36), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("role", sa.String(20), nullable=False),
        sa.Column("key_hash", sa.String(128), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("revoked_at", TZ, nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_key")),
        sa.UniqueConstraint("key_hash", name=op.f("uq_api_key_key_hash")),
    )


def downgrade() -> None:
    """Drop every table (btree_gist stays: other databases objects may use it)."""
    op.drop_table("api_key")
    op.drop_table("ingest_job")
    op.drop_index(op.f("ix_reservation_plan_id"), table_name="reservation")
    op.drop_index(op.f("ix_reservation_agent_id"), table_name="reservation")
    op.drop_index(op.f("ix_reservation_waypoint_status"), table_name="reservation")
    op.drop_table("reservation")
    op.drop_table("plan_step")
    op.drop_table("plan")
    op.drop_table("agent")
