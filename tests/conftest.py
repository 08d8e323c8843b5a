"""Shared fixtures: the real HYCOM extracts, small synthetic files, stores and live servers."""

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import uvicorn

from app.config import Settings

# The database fixtures (SQLite, and PostgreSQL when WAITR_TEST_DATABASE_URL is set).
pytest_plugins = ["tests.db_helpers"]

REPO = Path(__file__).resolve().parent.parent
HYCOM_DIR = REPO.parent / "shared" / "data" / "hycom"
REAL_SMALL = HYCOM_DIR / "gulf_of_mexico_2020-11-17_fixed_cur_small.nc"
REAL_LARGE = HYCOM_DIR / "gulf_of_mexico_2020-11-17_fixed_cur.nc"
REAL_SERIES = HYCOM_DIR / "gulf_of_mexico_2020-11-01-10_5h.nc4"
REAL_FILES = [REAL_SMALL, REAL_LARGE, REAL_SERIES]

# A box of the eastern Gulf that holds the Loop Current and the shed eddy.
SMALL_BOX = {"lat_range": (23.0, 28.0), "lon_range": (-90.0, -84.0)}


@pytest.fixture(scope="session")
def hycom_dir() -> Path:
    """The folder of the real extracts (../shared/data/hycom beside the repo)."""
    if not REAL_SERIES.exists():
        pytest.fail(f"the real HYCOM extracts are missing: expected them in {HYCOM_DIR}")
    return HYCOM_DIR


@pytest.fixture(scope="session")
def small_synth(tmp_path_factory) -> Path:
    """A small synthetic HYCOM file: 6 daily steps over the eastern Gulf."""
    from app.ingest.synth import write_synthetic

    path = tmp_path_factory.mktemp("synth") / "small.nc"
    return write_synthetic(path, seed=3, frames=6, hours_per_frame=24.0, **SMALL_BOX)


def run_waitr(*args, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run `waitr ARGS` in a subprocess, as a user would, with extra environment variables."""
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *map(str, args)],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
    )


def make_settings(tmp_path: Path, **overrides) -> Settings:
    """Settings whose store and database live in tmp_path."""
    values = {
        "store_url": f"oxigraph:{tmp_path / 'kg'}",
        "database_url": f"sqlite:///{tmp_path / 'waitr.db'}",
        "demo_dir": str(tmp_path / "demo"),
    }
    values.update(overrides)
    return Settings(**values)


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """The app served by uvicorn on a loopback port, in a thread of this process."""

    def __init__(self, app) -> None:
        self.app = app
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "LiveServer":
        self.thread.start()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.05)
        raise RuntimeError("the live server did not start within 60 s")

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


@pytest.fixture
def live(tmp_path):
    """Start a live server on fresh storage: live(**setting overrides) -> LiveServer."""
    from app.main import create_app

    servers = []

    def start(**overrides) -> LiveServer:
        settings = make_settings(tmp_path, **overrides)
        server = LiveServer(create_app(settings)).__enter__()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.__exit__()


def pytest_report_header(config):
    """Say which database the PostgreSQL tests use, or why they skip."""
    url = os.environ.get("WAITR_TEST_DATABASE_URL")
    if url:
        return f"postgres tests: {url}"
    return "postgres tests: skipped (no WAITR_TEST_DATABASE_URL)"
