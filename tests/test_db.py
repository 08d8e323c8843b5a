"""The database layer: engine settings, UTC datetimes, migrations, the exclusion constraint."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from datetime import UTC, datetime, timedelta, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import event, inspect, select, text
from sqlalchemy.exc import IntegrityError, StatementError

from app.db import (
    EXCLUSION_CONSTRAINT,
    PROJECT_ROOT,
    SQLITE_BEGIN_IMMEDIATE,
    Agent,
    Base,
    IngestJob,
    current_revision,
    downgrade,
    make_engine,
    session_factory,
    upgrade,
)

pytest.register_assert_rewrite("tests.db_helpers")
from tests.db_helpers import T0, hours, make_plan, sqlite_url  # noqa: E402

pytest_plugins = ["tests.db_helpers"]

TABLES = {"agent", "plan", "plan_step", "reservation", "ingest_job", "api_key"}


def _tables(engine) -> set[str]:
    return set(inspect(engine).get_table_names()) - {"alembic_version"}


# --- engine -------------------------------------------------------------------------------


def test_sqlite_engine_creates_folder_and_sets_pragmas(tmp_path):
    url = sqlite_url(tmp_path)
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 5000
        assert (tmp_path / "var" / "waitr.db").exists()
    finally:
        engine.dispose()


def test_sqlite_memory_engine_works():
    engine = make_engine("sqlite://")
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("SELECT 1").scalar() == 1
    finally:
        engine.dispose()


def _begins(engine) -> list[str]:
    seen: list[str] = []

    @event.listens_for(engine, "before_cursor_execute")
    def _record(conn, cursor, statement, parameters, context, executemany):
        if statement.startswith("BEGIN"):
            seen.append(statement)

    return seen


@pytest.mark.parametrize("empty_db_url", ["sqlite"], indirect=True)
def test_sqlite_reads_begin_deferred_and_holds_begin_immediate(engine):
    seen = _begins(engine)
    sessions = session_factory(engine)
    with sessions() as s:
        s.scalars(select(Agent)).all()
    assert seen == ["BEGIN"]
    seen.clear()
    with sessions() as s:
        make_plan(s, [])
    assert seen == ["BEGIN IMMEDIATE"]


@pytest.mark.parametrize("empty_db_url", ["sqlite"], indirect=True)
def test_sqlite_begin_immediate_waits_for_the_writer(engine):
    first = engine.connect().execution_options(**{SQLITE_BEGIN_IMMEDIATE: True})
    first.begin()
    done = threading.Event()

    def second_writer():
        with engine.connect().execution_options(**{SQLITE_BEGIN_IMMEDIATE: True}) as conn:
            with conn.begin():
                done.set()

    thread = threading.Thread(target=second_writer)
    thread.start()
    try:
        # The write lock is taken at BEGIN: the second writer waits (busy timeout) rather
        # than reading a state the first is about to change.
        assert not done.wait(0.5)
    finally:
        first.commit()
        first.close()
    thread.join(10)
    assert done.is_set()


# --- datetimes ----------------------------------------------------------------------------


def test_datetimes_come_back_aware_utc(sessions):
    cest = timezone(timedelta(hours=2))
    local = datetime(2025, 6, 1, 14, 30, tzinfo=cest)
    with sessions() as s:
        s.add(IngestJob(id="j1", status="queued", progress=0.0, source="x", created_at=local))
        s.commit()
    with sessions() as s:
        job = s.get(IngestJob, "j1")
        assert job.created_at == local
        assert job.created_at.tzinfo is UTC
        assert job.created_at.hour == 12
        # Comparisons in SQL go through the same conversion.
        found = s.scalars(select(IngestJob).where(IngestJob.created_at < local + timedelta(1)))
        assert [j.id for j in found] == ["j1"]


def test_naive_datetimes_are_refused(sessions):
    with sessions() as s:
        s.add(IngestJob(id="j2", status="queued", progress=0.0, source="x",
                        created_at=datetime(2025, 6, 1)))  # fmt: skip
        with pytest.raises(StatementError, match="naive datetime"):
            s.commit()


# --- migrations ---------------------------------------------------------------------------


def test_migrations_upgrade_downgrade_upgrade(empty_db_url):
    engine = make_engine(empty_db_url)
    try:
        assert _tables(engine) == set()
        assert current_revision(engine) is None
        upgrade(empty_db_url)
        assert _tables(engine) == TABLES
        assert current_revision(engine) == "0004"
        indexes = {ix["name"] for ix in inspect(engine).get_indexes("reservation")}
        assert {
            "ix_reservation_waypoint_status",
            "ix_reservation_agent_id",
            "ix_reservation_plan_id",
            "ix_reservation_status_expires_at",
        } <= indexes
        plan_indexes = {ix["name"]: ix for ix in inspect(engine).get_indexes("plan")}
        assert plan_indexes["ix_plan_owner_key_id_idempotency_key"]["unique"]
        upgrade(empty_db_url)  # already at head: nothing to do
        downgrade(empty_db_url)
        assert _tables(engine) == set()
        assert current_revision(engine) is None
        upgrade(empty_db_url)
        assert _tables(engine) == TABLES
    finally:
        engine.dispose()


def test_migrations_0002_0003_keep_plans_and_their_holds_both_ways(empty_db_url):
    engine = make_engine(empty_db_url)
    count = "SELECT (SELECT count(*) FROM plan), (SELECT count(*) FROM plan_step), " + (
        "(SELECT count(*) FROM reservation)"
    )
    try:
        upgrade(empty_db_url, "0001")
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO agent VALUES ('auv-1', 1.0, NULL, :t)"), {"t": T0})
            conn.execute(
                text(
                    "INSERT INTO plan (id, planner, status, created_at) "
                    "VALUES ('p1', 'waitr', 'active', :t)"
                ),
                {"t": T0},
            )
            conn.execute(
                text(
                    "INSERT INTO plan_step (plan_id, agent_id, step_index, frame_index, "
                    "frame_time, waypoint, lat, lon, expected_events, hazard_exposure) "
                    "VALUES ('p1', 'auv-1', 0, 0, :t, 'w', 25.0, -90.0, 0, 0)"
                ),
                {"t": T0},
            )
            conn.execute(
                text(
                    'INSERT INTO reservation (id, plan_id, agent_id, waypoint, start, "end", '
                    "status, expires_at, created_at) "
                    "VALUES ('r1', 'p1', 'auv-1', 'w', :a, :b, 'held', :b, :a)"
                ),
                {"a": T0, "b": hours(1)},
            )
        upgrade(empty_db_url)
        with engine.connect() as conn:
            assert tuple(conn.execute(text(count)).one()) == (1, 1, 1)
            key = conn.execute(text("SELECT idempotency_key FROM plan")).scalar_one()
            assert key is None
        # The downgrade drops the columns in place: steps and holds must survive it.
        downgrade(empty_db_url, "0001")
        assert current_revision(engine) == "0001"
        with engine.connect() as conn:
            assert tuple(conn.execute(text(count)).one()) == (1, 1, 1)
        columns = {c["name"] for c in inspect(engine).get_columns("plan")}
        assert not {"idempotency_key", "owner_key_id"} & columns
        upgrade(empty_db_url)
        assert current_revision(engine) == "0004"
    finally:
        engine.dispose()


def test_migrations_match_models(engine):
    with engine.connect() as conn:
        diff = compare_metadata(
            MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata
        )
    assert diff == []


@pytest.mark.process
def test_replicas_upgrading_together_all_succeed(empty_db_url):
    # Processes, as replicas are: Alembic's context is process-global, not thread-safe.
    code = "import sys; from app.db import upgrade; upgrade(sys.argv[1])"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, empty_db_url],
            cwd=PROJECT_ROOT,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4)
    ]
    for proc in procs:
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr
    engine = make_engine(empty_db_url)
    try:
        assert current_revision(engine) == "0004"
        assert _tables(engine) == TABLES
    finally:
        engine.dispose()


def _alembic(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "alembic", *args],
        cwd=PROJECT_ROOT,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.process
def test_alembic_command_line_takes_x_url_then_settings(tmp_path):
    x_db = tmp_path / "x" / "cli.db"
    done = _alembic("-x", f"url=sqlite:///{x_db}", "upgrade", "head", env={})
    assert done.returncode == 0, done.stderr
    settings_db = tmp_path / "s" / "settings.db"
    done = _alembic("upgrade", "head", env={"WAITR_DATABASE_URL": f"sqlite:///{settings_db}"})
    assert done.returncode == 0, done.stderr
    for path in (x_db, settings_db):
        engine = make_engine(f"sqlite:///{path}")
        try:
            assert current_revision(engine) == "0004"
        finally:
            engine.dispose()


# --- the PostgreSQL exclusion constraint ----------------------------------------------------

INSERT = text(
    'INSERT INTO reservation (id, plan_id, agent_id, waypoint, start, "end", status, '
    "expires_at, created_at) VALUES (:id, 'p1', 'a1', :wp, :start, :end, :status, :exp, :now)"
)


def _insert(conn, rid: str, start: float, end: float, status: str = "held", wp: str = "w1"):
    conn.execute(
        INSERT,
        {
            "id": rid,
            "wp": wp,
            "start": hours(start),
            "end": hours(end),
            "status": status,
            "exp": hours(100),
            "now": T0,
        },
    )


@pytest.mark.parametrize("empty_db_url", ["postgresql"], indirect=True)
def test_postgres_exclusion_constraint(engine):
    with engine.begin() as conn:
        names = conn.execute(
            text("SELECT conname FROM pg_constraint WHERE contype = 'x'")
        ).scalars()
        assert EXCLUSION_CONSTRAINT in set(names)
        conn.execute(text("INSERT INTO agent VALUES ('a1', 1.0, NULL, :now)"), {"now": T0})
        conn.execute(
            text(
                "INSERT INTO plan (id, planner, status, created_at) "
                "VALUES ('p1', 'waitr', 'active', :now)"
            ),
            {"now": T0},
        )
        _insert(conn, "r1", 0, 2)
        _insert(conn, "r2", 2, 3)  # touching [0,2) and [2,3): no overlap
        _insert(conn, "r3", 1, 2, status="released")  # overlapping but not held
        _insert(conn, "r4", 1, 2, status="expired")
        _insert(conn, "r5", 0, 3, wp="w2")  # another waypoint
    with pytest.raises(IntegrityError) as caught, engine.begin() as conn:
        _insert(conn, "r6", 1, 2.5)
    assert caught.value.orig.sqlstate == "23P01"
    with pytest.raises(IntegrityError), engine.begin() as conn:
        # Releasing a hold is fine, re-holding it over a live one is not.
        conn.execute(text("UPDATE reservation SET status = 'held' WHERE id = 'r3'"))
    with engine.begin() as conn:
        held = conn.execute(
            text("SELECT id FROM reservation WHERE status = 'held' ORDER BY id")
        ).scalars()
        assert list(held) == ["r1", "r2", "r5"]
