"""A store with the small synthetic scenario ingested by the real CLI, copied per test."""

import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO


def run_cli(*args, env=None, check=True):
    """Run `waitr ...` in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *map(str, args)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        check=check,
    )


@pytest.fixture(scope="session")
def ingested_kg(tmp_path_factory, small_synth):
    """An on-disk store holding the small synthetic data set 'small'."""
    import os

    folder = tmp_path_factory.mktemp("ingested")
    env = {**os.environ, "WAITR_STORE_URL": f"oxigraph:{folder / 'kg'}"}
    run_cli("ingest", small_synth, "--dataset", "small", env=env)
    return folder / "kg"


@pytest.fixture
def served(live, ingested_kg, tmp_path, empty_db_url):
    """A live server over a fresh copy of the ingested store, on SQLite and on PostgreSQL."""
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    return live(store_url=f"oxigraph:{copy}", database_url=empty_db_url)
