"""Shared fixtures: the real HYCOM extracts, small synthetic files, stores and live servers."""

import functools
import os
import pty
import subprocess
import sys
import tempfile
from contextlib import ExitStack
from pathlib import Path

import httpx._transports.default
import pytest

from app.config import Settings
from tests.harness import REPO, STORE_KINDS, LiveServer, OxigraphServer, built_once, running

# The database fixtures (SQLite, and PostgreSQL when WAITR_TEST_DATABASE_URL is set).
pytest_plugins = ["tests.db_helpers"]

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
    """A small synthetic HYCOM file: 6 daily steps over the eastern Gulf (written once per run)."""
    from app.ingest.synth import write_synthetic

    def build(folder: Path) -> None:
        write_synthetic(folder / "small.nc", seed=3, frames=6, hours_per_frame=24.0, **SMALL_BOX)

    return built_once(tmp_path_factory, "small-synth", build) / "small.nc"


# httpx's module-level calls (httpx.get and the like) build a client, and with it an SSL
# context that loads every CA certificate, for each request: about 25 ms of CPU with OpenSSL 3,
# over thousands of requests, all plain HTTP on loopback. One context per setting serves them.
httpx._transports.default.create_ssl_context = functools.cache(
    httpx._transports.default.create_ssl_context
)

# The prepared planner inputs off in every app and `waitr` child of the tests (hundreds of
# servers, each spending seconds of CPU on inputs no test of it asks for): the tests of them
# (tests/api/test_warmup.py) turn it on, and the Docker test's container keeps the default.
os.environ.setdefault("WAITR_WARM_INPUTS", "false")

# Where `waitr` run by the tests records its ingest jobs unless a test names a database:
# never the developer's own ./var/waitr.db.
CLI_DATABASE = Path(tempfile.mkdtemp(prefix="waitr-cli-jobs-")) / "jobs.db"


def cli_env(env: dict[str, str] | None) -> dict[str, str]:
    """The environment of a `waitr` child: this one's, the test's additions, a job database."""
    return {"WAITR_DATABASE_URL": f"sqlite:///{CLI_DATABASE}", **os.environ, **(env or {})}


def recorded_jobs(database: str) -> list:
    """The ingest jobs recorded in a database, newest first."""
    from app.db import make_engine, session_factory
    from app.ingest.job_store import list_jobs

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


def pytest_addoption(parser):
    """--fast: the tier `make check` runs; --full-matrix: every store with every database (see
    the README's Tests)."""
    parser.addoption(
        "--fast",
        action="store_true",
        help="the fast tier: no slow, Docker or process tests, and the store x database matrix on "
        "the embedded store and SQLite only",
    )
    parser.addoption(
        "--full-matrix",
        action="store_true",
        help="run the store x database tests on the remote store with PostgreSQL too",
    )


# Parameter values that only repeat a test on another store or database (the store and
# database fixtures' own): the fast tier keeps the embedded store and SQLite.
SECOND_BACKENDS = {"remote", "postgresql"}


def _longest_files_first(items) -> None:
    """Files with Docker tests, then files with slow ones, then the rest, each file's tests in
    their own order: the workers of `make test` take a file at a time in this order, so the
    longest start first instead of ending the run alone."""

    def file_of(item) -> str:
        return item.nodeid.split("::")[0]

    rank: dict[str, int] = {}
    for item in items:
        kind = (
            0 if item.get_closest_marker("docker") else 1 if item.get_closest_marker("slow") else 2
        )
        rank[file_of(item)] = min(kind, rank.get(file_of(item), 2))
    items.sort(key=lambda item: rank[file_of(item)])


def _backends(item, *, joint: bool) -> set[str]:
    """The second stores and databases a test is parametrised on; with joint, also those a
    single parameter names together, as ("remote", "postgresql")."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    names: set[str] = set()
    for value in params.values():
        parts = value if joint and isinstance(value, tuple) else (value,)
        names.update(part for part in parts if isinstance(part, str))
    return names & SECOND_BACKENDS


def pytest_collection_modifyitems(config, items):
    """The longest files first; leave out (reported as deselected) the remote store with
    PostgreSQL unless --full-matrix, and with --fast what the fast tier does not run."""
    _longest_files_first(items)
    fast, full = config.getoption("--fast"), config.getoption("--full-matrix")
    kept, dropped = [], []
    for item in items:
        slow = any(item.get_closest_marker(name) for name in ("slow", "docker", "process"))
        if fast:
            leave_out = bool(slow or _backends(item, joint=True))
        else:
            # Each store is tested with SQLite, and each database with the embedded store:
            # the two are independent, and the fourth corner repeats the other three.
            # A test that names the pair in one parameter chose that corner on purpose.
            leave_out = not full and _backends(item, joint=False) == SECOND_BACKENDS
        (dropped if leave_out else kept).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = kept
