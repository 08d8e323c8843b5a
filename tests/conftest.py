"""Shared fixtures: the real HYCOM extracts, small synthetic files, stores and live servers."""

import os
import pty
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack, contextmanager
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


# Where `waitr` run by the tests records its ingest jobs unless a test names a database:
# never the developer's own ./var/waitr.db.
CLI_DATABASE = Path(tempfile.mkdtemp(prefix="waitr-cli-jobs-")) / "jobs.db"


def cli_env(env: dict[str, str] | None) -> dict[str, str]:
    """The environment of a `waitr` child: this one's, the test's additions, a job database."""
    return {"WAITR_DATABASE_URL": f"sqlite:///{CLI_DATABASE}", **os.environ, **(env or {})}


def recorded_jobs(database: str) -> list:
    """The ingest jobs recorded in a database, newest first."""
    from app.db import list_jobs, make_engine, session_factory

    engine = make_engine(database)
    try:
        with session_factory(engine)() as session:
            return list_jobs(session=session)
    finally:
        engine.dispose()


def waitr_on_a_terminal(*args, env: dict[str, str], stdout=subprocess.PIPE):
    """Start `waitr ARGS` with stderr on a pseudo-terminal: (process, the terminal's fd)."""
    leader, follower = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", *map(str, args)],
        cwd=REPO,
        env=cli_env(env),
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=follower,
    )
    os.close(follower)
    return process, leader


def read_terminal(leader: int, until: bytes | None = None) -> bytes:
    """What the child writes to its terminal, until it closes it (or until appears)."""
    seen = b""
    while until is None or until not in seen:
        try:
            data = os.read(leader, 4096)
        except OSError:  # EIO: the child has closed the terminal
            break
        if not data:
            break
        seen += data
    return seen


def run_waitr(*args, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run `waitr ARGS` in a subprocess, as a user would, with extra environment variables."""
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *map(str, args)],
        cwd=REPO,
        env=cli_env(env),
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


START_TIMEOUT_S = 300


class OxigraphServer:
    """`oxigraph serve` (the oxigraph package) on a free loopback port, as a child process."""

    def __init__(self, location: Path | None = None, *, timeout_s: float | None = None) -> None:
        self.location = location  # None: in memory
        self.timeout_s = timeout_s
        self.process: subprocess.Popen | None = None
        self.url = ""

    def __enter__(self) -> "OxigraphServer":
        binary = Path(sys.executable).with_name("oxigraph")
        binary = str(binary) if binary.exists() else shutil.which("oxigraph")
        if binary is None:
            pytest.fail("the `oxigraph` server is missing: install the dev dependencies")
        log = tempfile.TemporaryFile()
        # A port can be taken between free_port() and the server's bind: try another.
        for _ in range(5):
            port = free_port()
            args = [binary, "serve", "--bind", f"127.0.0.1:{port}"]
            if self.location is not None:
                args += ["--location", str(self.location)]
            if self.timeout_s is not None:
                args += ["--timeout-s", f"{self.timeout_s:g}"]
            self.process = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=log)
            self.url = f"http://127.0.0.1:{port}"
            if self._answers():
                return self
        log.seek(0)
        raise RuntimeError(f"oxigraph serve did not start: {log.read().decode()[-2000:]}")

    def _answers(self) -> bool:
        """Wait until the server answers a query (False if it exited first)."""
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and self.process.poll() is None:
            try:
                query = {"query": "ASK {}"}
                if httpx.get(self.url + "/query", params=query, timeout=1).status_code == 200:
                    return True
            except httpx.HTTPError:
                time.sleep(0.02)
        self.__exit__()
        return False

    def clear(self) -> None:
        """Remove every graph (DROP ALL)."""
        done = httpx.post(self.url + "/update", data={"update": "DROP ALL"}, timeout=60)
        done.raise_for_status()

    def __exit__(self, *exc) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


@pytest.fixture(scope="session")
def oxigraph_server(tmp_path_factory):
    """One `oxigraph serve` for the whole session, on disk in a temporary folder."""
    with OxigraphServer(tmp_path_factory.mktemp("oxigraph")) as server:
        yield server


@pytest.fixture
def remote_url(oxigraph_server) -> str:
    """The session's Oxigraph server, emptied for this test: its base URL."""
    oxigraph_server.clear()
    return oxigraph_server.url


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
        # The demo start ingests a week of data first: a minute and more on a busy machine.
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.05)
        raise RuntimeError(f"the live server did not start within {START_TIMEOUT_S} s")

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


STORE_KINDS = ["embedded", "remote"]


@contextmanager
def running(settings: Settings, store_kind: str):
    """The app on a live server; "remote": over an `oxigraph serve` of the same storage."""
    from app.main import create_app

    with ExitStack() as stack:
        if store_kind == "remote" and not settings.store_url.startswith("http"):
            url = settings.store_url
            location = Path(url.removeprefix("oxigraph:")) if url != "memory:" else None
            oxigraph = stack.enter_context(OxigraphServer(location))
            settings = settings.model_copy(update={"store_url": oxigraph.url})
        yield stack.enter_context(LiveServer(create_app(settings)))


@pytest.fixture(params=STORE_KINDS)
def live(request, tmp_path):
    """Start a live server on fresh storage: live(**setting overrides) -> LiveServer.

    Each test runs twice: on the embedded store, and on a RemoteStore over an `oxigraph serve`
    of its own that opens the same storage (store_url oxigraph:PATH, or memory:).
    """
    with ExitStack() as stack:

        def start(**overrides) -> LiveServer:
            settings = make_settings(tmp_path, **overrides)
            return stack.enter_context(running(settings, request.param))

        yield start


def pytest_report_header(config):
    """Say which database the PostgreSQL tests use, or why they skip."""
    url = os.environ.get("WAITR_TEST_DATABASE_URL")
    if url:
        return f"postgres tests: {url}"
    return "postgres tests: skipped (no WAITR_TEST_DATABASE_URL)"
