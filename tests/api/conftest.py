"""A store with the small synthetic scenario ingested by the real CLI, copied per test."""

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa

from app.db import make_engine, upgrade
from tests.conftest import run_waitr
from tests.harness import built_once


@pytest.fixture(scope="session")
def ingested_kg(tmp_path_factory, small_synth):
    """An on-disk store holding the small synthetic data set 'small' (built once per run)."""

    def build(folder: Path) -> None:
        store = f"oxigraph:{folder / 'kg'}"
        env = {"WAITR_STORE_URL": store}
        done = run_waitr("ingest", small_synth, "--dataset", "small", env=env)
        assert done.returncode == 0, done.stderr

    return built_once(tmp_path_factory, "ingested", build) / "kg"


@pytest.fixture
def ingested_copy(ingested_kg, tmp_path) -> str:
    """The store URL of a fresh copy of the ingested store, for this test alone."""
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    return f"oxigraph:{copy}"


@pytest.fixture
def served(live, ingested_copy, empty_db_url):
    """A live server over a fresh copy of the ingested store, on SQLite and on PostgreSQL."""
    return live(store_url=ingested_copy, database_url=empty_db_url)


@pytest.fixture
def database(empty_db_url) -> Iterator[tuple[str, sa.Engine]]:
    """A database migrated before any server starts (SQLite, PostgreSQL): its URL, an engine."""
    upgrade(empty_db_url)
    engine = make_engine(empty_db_url)
    yield empty_db_url, engine
    engine.dispose()
