"""The relational database: engine, ORM models, sessions and migrations.

Also the two things every repository's writes share (app.holds.repository for plans and holds,
app.ingest.job_store for ingest jobs): begin_write and require_aware.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from sqlalchemy import (
    JSON,
    CheckConstraint,
    DateTime,
    Dialect,
    Engine,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
    literal_column,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB, ExcludeConstraint
from sqlalchemy.engine import make_url
from sqlalchemy.orm import (
    DeclarativeBase,
    Mapped,
    Session,
    mapped_column,
    relationship,
    sessionmaker,
)
from sqlalchemy.schema import DDL
from sqlalchemy.types import TypeDecorator

from app.errors import InvalidRequestError

# The root of the source tree: alembic.ini and migrations/ live there.
PROJECT_ROOT = Path(__file__).resolve().parent.parent
MIGRATIONS_DIR = PROJECT_ROOT / "migrations"

# Execution option that makes the next SQLite transaction on a connection start with
# BEGIN IMMEDIATE (see make_engine); other dialects ignore it.
SQLITE_BEGIN_IMMEDIATE = "waitr_sqlite_begin_immediate"

# Long enough for a queue of writers holding plans one after another, short enough that a
# stuck writer surfaces as an error rather than a hung request.
SQLITE_BUSY_TIMEOUT_S = 30.0

# Fixed key of the PostgreSQL advisory lock that serialises migrations when several
# replicas start at once.
MIGRATION_LOCK_KEY = 0x57A17_0001
# Advisory lock of taking holds: shared by each transaction that takes holds, exclusive for a
# plan request's last attempt, which plans and holds without letting anyone in between.
HOLDS_LOCK_KEY = 0x57A17_0002

PLAN_STATUSES = ("active", "released")
RESERVATION_STATUSES = ("held", "released", "expired")
JOB_STATUSES = ("queued", "running", "succeeded", "failed")
EXCLUSION_CONSTRAINT = "ex_reservation_held_overlap"

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """The current time as a timezone-aware UTC datetime."""
    return datetime.now(UTC)


def new_id() -> str:
    """A new random UUID as a string, the primary key of plans, reservations and jobs."""
    return str(uuid.uuid4())


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware datetime stored as UTC and always returned as aware UTC.

    SQLite has no time zone type, so values are stored there as naive UTC and the zone is
    put back on the way out; PostgreSQL stores timestamptz and returns it in the session's
    zone, which is converted back to UTC. Naive datetimes are refused rather than guessed.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Convert an aware datetime to UTC (naive UTC on SQLite)."""
        if value is None:
            return None
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware (UTC) datetime")
        value = value.astimezone(UTC)
        if dialect.name == "sqlite":
            return value.replace(tzinfo=None)
        return value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Return the stored value as an aware UTC datetime."""
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


# JSONB on PostgreSQL so analysts can index and query plan bodies; JSON text elsewhere.
JSONType = JSON().with_variant(JSONB(), "postgresql")


class Base(DeclarativeBase):
    """Declarative base of every table, with stable constraint names for migrations."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSONType}


def _status_check(values: tuple[str, ...]) -> CheckConstraint:
    allowed = ", ".join(f"'{v}'" for v in values)
    return CheckConstraint(f"status IN ({allowed})", name="status")


class Agent(Base):
    """An AUV that has appeared in a plan (upserted on every plan that names it)."""

    __tablename__ = "agent"

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    speed_mps: Mapped[float] = mapped_column(Float)
    observation_radius_km: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Plan(Base):
    """One planning result: its request, the full API response and its status."""

    __tablename__ = "plan"
    __table_args__ = (
        _status_check(PLAN_STATUSES),
        # Keys are the client's choice: each caller's keys are their own.
        Index(None, "owner_key_id", "idempotency_key", unique=True),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    planner: Mapped[str] = mapped_column(String(50))
    dataset: Mapped[str | None] = mapped_column(String(200))
    kg_version: Mapped[str | None] = mapped_column(String(200))
    status: Mapped[str] = mapped_column(String(20), default="active")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    request: Mapped[dict[str, Any] | None] = mapped_column()
    response: Mapped[dict[str, Any] | None] = mapped_column()
    # The client's Idempotency-Key, and a digest of the request first sent with it.
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_hash: Mapped[str | None] = mapped_column(String(64))
    # The API key that made the plan ("" when the service is open): planners may change only
    # their own plans.
    owner_key_id: Mapped[str] = mapped_column(String(36), default="", server_default="")
    # Grows with every change of the plan or its holds; graph_revision is the revision its
    # plan graph shows (None: unknown), so a graph left behind by a crash is found and healed.
    revision: Mapped[int] = mapped_column(Integer, default=1, server_default=text("0"))
    graph_revision: Mapped[int | None] = mapped_column(Integer)

    # selectin: a plan is nearly always read with its steps and reservations, and the API
    # serialises it after the session has committed.
    steps: Mapped[list[PlanStep]] = relationship(
        back_populates="plan",
        cascade="all, delete-orphan",
        lazy="selectin",
        order_by="[PlanStep.agent_id, PlanStep.step_index]",
    )
    reservations: Mapped[list[Reservation]] = relationship(
        back_populates="plan",
        cascade="all, delete-orphan",
        lazy="selectin",
        order_by="[Reservation.agent_id, Reservation.start]",
    )


class PlanStep(Base):
    """One step of one agent in a plan: where it is in which frame, and what it expects."""

    __tablename__ = "plan_step"
    __table_args__ = (UniqueConstraint("plan_id", "agent_id", "step_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    plan_id: Mapped[str] = mapped_column(ForeignKey("plan.id", ondelete="CASCADE"))
    agent_id: Mapped[str] = mapped_column(ForeignKey("agent.id"))
    step_index: Mapped[int] = mapped_column(Integer)
    frame_index: Mapped[int] = mapped_column(Integer)
    frame_time: Mapped[datetime] = mapped_column()
    waypoint: Mapped[str] = mapped_column(String(2048))
    lat: Mapped[float] = mapped_column(Float)
    lon: Mapped[float] = mapped_column(Float)
    expected_events: Mapped[float] = mapped_column(Float, default=0.0)
    hazard_exposure: Mapped[float] = mapped_column(Float, default=0.0)

    plan: Mapped[Plan] = relationship(back_populates="steps")


class Reservation(Base):
    """A claim of one agent on one waypoint for the half-open interval [start, end)."""

    __tablename__ = "reservation"
    __table_args__ = (
        _status_check(RESERVATION_STATUSES),
        CheckConstraint('start < "end"', name="interval"),
        Index(None, "waypoint", "status"),
        Index(None, "agent_id"),
        Index(None, "plan_id"),
        Index(None, "status", "expires_at"),
        # The database-level guarantee on PostgreSQL (created by migration 0001; declared
        # here too so metadata.create_all builds the same table).
        ExcludeConstraint(
            (literal_column("waypoint"), "="),
            (literal_column("tstzrange(start, \"end\", '[)')"), "&&"),
            name=EXCLUSION_CONSTRAINT,
            using="gist",
            where=literal_column("status = 'held'"),
        ).ddl_if(dialect="postgresql"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    plan_id: Mapped[str] = mapped_column(ForeignKey("plan.id", ondelete="CASCADE"))
    agent_id: Mapped[str] = mapped_column(ForeignKey("agent.id"))
    waypoint: Mapped[str] = mapped_column(String(2048))
    start: Mapped[datetime] = mapped_column()
    end: Mapped[datetime] = mapped_column()
    status: Mapped[str] = mapped_column(String(20), default="held")
    expires_at: Mapped[datetime] = mapped_column()
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    plan: Mapped[Plan] = relationship(back_populates="reservations")


# btree_gist gives GiST an "=" on text, which the exclusion constraint needs.
event.listen(
    Reservation.__table__,
    "before_create",
    DDL("CREATE EXTENSION IF NOT EXISTS btree_gist").execute_if(dialect="postgresql"),
)


class IngestJob(Base):
    """One ingest run started through the API or the CLI, with its progress and outcome."""

    __tablename__ = "ingest_job"
    __table_args__ = (
        _status_check(JOB_STATUSES),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    status: Mapped[str] = mapped_column(String(20), default="queued")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    source: Mapped[str] = mapped_column(Text)
    dataset: Mapped[str | None] = mapped_column(String(200))
    counts: Mapped[dict[str, Any] | None] = mapped_column()
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # Heartbeat of the worker: with several replicas, a job is only presumed dead when its
    # worker has been silent for a while, not merely because some other process restarted.
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column()
    # The process that runs the job (host, boot, pid namespace, pid, start time; None when
    # unknown): a process starting on the same host fails a dead one's jobs without waiting
    # for their heartbeat to go stale.
    worker: Mapped[str | None] = mapped_column(String(200))


class ApiKey(Base):
    """An API key: only its hash is stored; role is analyst, planner or admin."""

    __tablename__ = "api_key"

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(20))
    key_hash: Mapped[str] = mapped_column(String(128), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column()


def _configure_postgres(engine: Engine, lock_wait_s: float) -> None:
    """Bound every lock wait of the engine's sessions (PostgreSQL waits forever by default)."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        with dbapi_connection.cursor() as cursor:
            cursor.execute(f"SET lock_timeout = {int(lock_wait_s * 1000)}")
        dbapi_connection.commit()


def _configure_sqlite(engine: Engine) -> None:
    """Install the pysqlite hooks of SQLAlchemy's "Serializable isolation" recipe."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take BEGIN away from pysqlite (it would only BEGIN before DML, and always
        # DEFERRED) so the "begin" hook below decides how each transaction starts.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA foreign_keys=ON")
            # WAL: readers do not block the writer nor the writer the readers.
            cursor.execute("PRAGMA journal_mode=WAL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        # A write transaction must take the write lock at BEGIN: a deferred transaction that
        # reads and then writes can fail at once with SQLITE_BUSY (no busy wait), and two of
        # them could both pass the reservation check before either writes.
        if conn.get_execution_options().get(SQLITE_BEGIN_IMMEDIATE):
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        else:
            conn.exec_driver_sql("BEGIN")


def make_engine(url: str, lock_wait_s: float | None = None) -> Engine:
    """Create the engine for a database URL (SQLite file or memory, or PostgreSQL).

    lock_wait_s bounds how long a statement waits for a lock another transaction holds (then
    the driver raises OperationalError, which the API answers as a 503). None: SQLite's busy
    timeout of SQLITE_BUSY_TIMEOUT_S, and no bound on PostgreSQL (migrations wait their turn).
    """
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        engine = create_engine(url, pool_pre_ping=True)
        if lock_wait_s is not None:
            _configure_postgres(engine, lock_wait_s)
        return engine
    if lock_wait_s is None:
        lock_wait_s = SQLITE_BUSY_TIMEOUT_S
    database = parsed.database or ""
    if database and database != ":memory:" and not database.startswith("file:"):
        Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        # Sessions move between threads (FastAPI's pool); "timeout" is SQLite's busy
        # timeout, how long BEGIN IMMEDIATE waits for another writer.
        connect_args={"check_same_thread": False, "timeout": lock_wait_s},
    )
    _configure_sqlite(engine)
    return engine


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """A session factory whose objects stay readable after commit (the API serialises them)."""
    return sessionmaker(engine, expire_on_commit=False)


def alembic_config(url: str | None = None) -> Config:
    """An Alembic Config for this project's migrations, optionally aimed at a URL."""
    ini = PROJECT_ROOT / "alembic.ini"
    config = Config(str(ini)) if ini.exists() else Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    if url is not None:
        # ConfigParser interpolates "%"; URL-encoded options (e.g. %3D) must survive.
        config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    # Marks a programmatic run so env.py leaves the application's logging alone.
    config.attributes["programmatic"] = True
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Migrate the database at url to revision (default: the newest)."""
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Migrate the database at url down to revision (default: drop every table)."""
    command.downgrade(alembic_config(url), revision)


def current_revision(engine: Engine) -> str | None:
    """The Alembic revision the database is at, or None if it has never been migrated."""
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


# --- what every repository's writes share (app.holds.repository, app.ingest.job_store) ----------


def begin_write(session: Session) -> None:
    """Start a write transaction on session (BEGIN IMMEDIATE on SQLite)."""
    if session.in_transaction():
        # A transaction already open (normally a read) cannot become an immediate one.
        session.commit()
    session.connection(execution_options={SQLITE_BEGIN_IMMEDIATE: True})


def require_aware(value: datetime, name: str) -> datetime:
    """value, if it is timezone-aware; InvalidRequestError naming it if it is naive."""
    if value.tzinfo is None or value.utcoffset() is None:
        raise InvalidRequestError(f"{name} must be a timezone-aware (UTC) datetime: {value!r}")
    return value
