"""Database fixtures and factories shared by the database tests.

Load with ``pytest_plugins = ["tests.db_helpers"]``. Every test gets a database of its own:
a fresh SQLite file under tmp_path, and, when WAITR_TEST_DATABASE_URL is set, a fresh
PostgreSQL schema (dropped afterwards), so tables left in the CI database by earlier runs,
or by other test sessions running at the same time, never meet these tests.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import Engine, create_engine
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker

from app.db import make_engine, session_factory, upgrade
from app.holds.model import AgentSpec, HoldRequest, PlanSpec, StepSpec
from app.holds.repository import hold_plan

PG_ENV = "WAITR_TEST_DATABASE_URL"
PG_SKIP_REASON = (
    f"PostgreSQL tests need {PG_ENV}, e.g. postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
T0 = datetime(2025, 6, 1, tzinfo=UTC)
WP = "https://w3id.org/waitr/id/waypoint/"


def hours(n: float) -> datetime:
    """T0 plus n hours."""
    return T0 + timedelta(hours=n)


def sqlite_url(tmp_path: Path) -> str:
    """A URL of a SQLite file that does not exist yet (nor does its folder)."""
    return f"sqlite:///{tmp_path / 'var' / 'waitr.db'}"


def postgres_base_url() -> str:
    """The PostgreSQL URL of the test run, or skip the test saying why."""
    url = os.environ.get(PG_ENV)
    if not url:
        pytest.skip(PG_SKIP_REASON)
    return url


@contextmanager
def postgres_schema_url(base_url: str) -> Iterator[str]:
    """A URL whose connections see only a new, empty schema; the schema is dropped after."""
    schema = f"waitr_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            # In public, not in the throwaway schema: DROP SCHEMA ... CASCADE would take the
            # extension, and every constraint built on it, with it.
            try:
                conn.exec_driver_sql("CREATE EXTENSION IF NOT EXISTS btree_gist SCHEMA public")
            except DBAPIError:
                # Another test session created it at the same moment.
                pass
            conn.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
        # Only the new schema on the search path: an alembic_version table left in public
        # by another run must stay invisible.
        url = make_url(base_url).update_query_dict({"options": f"-csearch_path={schema}"})
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.exec_driver_sql(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def empty_db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """The URL of an empty database, once for SQLite and once for PostgreSQL."""
    if request.param == "sqlite":
        yield sqlite_url(tmp_path)
        return
    with postgres_schema_url(postgres_base_url()) as url:
        yield url


@pytest.fixture
def db_url(empty_db_url: str) -> str:
    """The URL of a database migrated to head."""
    upgrade(empty_db_url)
    return empty_db_url


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    """An engine on a migrated database."""
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture
def sessions(engine: Engine) -> sessionmaker[Session]:
    """The application's session factory on a migrated database."""
    return session_factory(engine)


@pytest.fixture
def session(sessions: sessionmaker[Session]) -> Iterator[Session]:
    """One session on a migrated database."""
    with sessions() as s:
        yield s


def agent(agent_id: str = "auv-1") -> AgentSpec:
    """An agent spec with plausible values."""
    return AgentSpec(id=agent_id, speed_mps=1.5, observation_radius_km=55.6)


def steps_for(holds: Sequence[HoldRequest]) -> list[StepSpec]:
    """One step per hold, numbered per agent, at the start of the hold."""
    counters: dict[str, int] = {}
    steps = []
    for hold in holds:
        k = counters.get(hold.agent_id, 0)
        counters[hold.agent_id] = k + 1
        steps.append(
            StepSpec(
                agent_id=hold.agent_id,
                step_index=k,
                frame_index=k,
                frame_time=hold.start,
                waypoint=hold.waypoint,
                lat=27.0 + k * 0.1,
                lon=-90.0,
                expected_events=1.0,
                hazard_exposure=0.0,
            )
        )
    return steps


def hold(agent_id: str, waypoint: str, start: float, end: float, **kwargs: object) -> HoldRequest:
    """A hold of WP+waypoint for [hours(start), hours(end))."""
    return HoldRequest(agent_id, WP + waypoint, hours(start), hours(end), **kwargs)  # type: ignore[arg-type]


def make_plan(
    session: Session,
    holds: Sequence[HoldRequest],
    *,
    ttl_s: int = 3600,
    now: datetime | None = None,
    replaces_plan_id: str | None = None,
    planner: str = "waitr",
):
    """hold_plan with agents and steps derived from holds."""
    agents = [agent(a) for a in sorted({h.agent_id for h in holds} or {"auv-1"})]
    return hold_plan(
        session=session,
        plan=PlanSpec(planner=planner, dataset="gulf", kg_version="v1", request={"n": 1}),
        agents=agents,
        steps=steps_for(holds),
        holds=holds,
        ttl_s=ttl_s,
        replaces_plan_id=replaces_plan_id,
        now=now or T0,
    )
