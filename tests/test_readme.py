"""Every shell and Python example of the README runs, in README order, as a reader would run it.

`make serve` itself serves the live examples: started from the repository with its store and
database in a temporary folder and on a free port, so the examples run unchanged but for the
address. A reader's working copy is a temporary folder with `.venv` and `../shared` linked in,
where `waitr synth gulf.nc` and the upload of `gulf.nc` meet. `curl` fails on any HTTP error
(`--fail-with-body`), and every block runs under `set -euo pipefail`.
"""

import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import REPO
from tests.harness import free_port
from tests.readme import all_blocks, blocks, runnable_blocks, substitute

pytestmark = pytest.mark.slow

# Modes that this file runs; any other mode names the test file that runs those blocks.
LIVE, CLI, REPLICAS, OPENDAP, SETUP = "live", "cli", "replicas", "opendap", "setup"
OWN_MODES = {LIVE, CLI, REPLICAS, OPENDAP, SETUP}
# Every HTTP error fails the example; the README's own `curl -s` stays as a reader types it.
PREAMBLE = 'curl() { command curl --fail-with-body --show-error "$@"; }\n'
BLOCK_TIMEOUT_S = 600


def test_every_runnable_block_says_how_it_is_tested():
    untagged = [block.line for block in runnable_blocks() if block.mode is None]
    assert not untagged, f"README blocks without <!-- test: MODE -->, at lines {untagged}"


def test_blocks_of_other_modes_are_read_by_the_test_file_they_name():
    for mode in {block.mode for block in runnable_blocks()} - OWN_MODES:
        path = REPO / mode.split("::")[0]
        assert path.is_file(), f"README tag test: {mode} names no test file"
        assert f'blocks("{mode}")' in path.read_text(), f"{path} does not run blocks({mode!r})"


def test_the_parser_finds_tags_and_fences():
    text = "a\n<!-- test: cli -->\n```sh\necho 1\n```\n\n```text\nout\n```\n"
    found = all_blocks(text)
    assert [(b.lang, b.mode, b.line, b.text) for b in found] == [
        ("sh", "cli", 4, "echo 1\n"),
        ("text", None, 8, "out\n"),
    ]


def test_the_readme_starts_with_the_two_commands():
    first = runnable_blocks()[0]
    commands = [line.split("#")[0].strip() for line in first.text.splitlines()]
    assert (first.mode, commands) == (SETUP, ["make serve", "make test"])
    # `make test` is what CI runs: .ci/run calls it.
    assert "make test" in (REPO / ".ci" / "run").read_text()


def _reader_env(workdir: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    """A reader's shell: no WAITR_ settings of the test run, the venv's commands on PATH."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAITR_")}
    env["PATH"] = f"{REPO / '.venv' / 'bin'}:{env.get('PATH', '')}"
    env["PWD"] = str(workdir)
    return {**env, **(extra or {})}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A reader's working copy: .venv and ../shared as the README's paths expect them."""
    root = tmp_path_factory.mktemp("reader")
    work = root / "main"
    work.mkdir()
    (work / ".venv").symlink_to(REPO / ".venv")
    (root / "shared").symlink_to(REPO.parent / "shared")
    return work


@pytest.fixture(scope="module")
def served(workdir, tmp_path_factory):
    """`make serve`, as the README's first command, on a free port: its base URL."""
    state = tmp_path_factory.mktemp("served")
    port = free_port()
    env = _reader_env(
        workdir,
        {
            "WAITR_STORE_URL": f"oxigraph:{state / 'kg'}",
            "WAITR_DATABASE_URL": f"sqlite:///{state / 'waitr.db'}",
            "WAITR_DEMO_DIR": str(state / "demo"),
            "WAITR_INGEST_UPLOAD_DIR": str(state / "uploads"),
            "WAITR_PORT": str(port),
            "WAITR_ACCESS_LOG": "false",
            # Each comparison of the tour queues an optimum in the background, which no block
            # waits for: 5 s of solving each instead of the default 20 s.
            "WAITR_ORACLE_TIME_LIMIT_S": "5",
        },
    )
    log = (state / "serve.log").open("w")
    process = subprocess.Popen(
        ["make", "serve"],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_ready([url], process, state / "serve.log")
        yield url
    finally:
        _stop_group(process)
        log.close()


def _wait_ready(urls: list[str], process: subprocess.Popen, log: Path, timeout_s=300) -> None:
    """Wait until every URL's /readyz answers 200 (fail with the log if the process ends)."""
    deadline = time.monotonic() + timeout_s
    waiting = list(urls)
    while waiting and time.monotonic() < deadline:
        if process.poll() is not None and process.returncode != 0:
            pytest.fail(f"the server exited {process.returncode}: {log.read_text()[-3000:]}")
        try:
            if httpx.get(waiting[0] + "/readyz", timeout=2).status_code == 200:
                waiting.pop(0)
                continue
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    if waiting:
        pytest.fail(f"{waiting} not ready after {timeout_s} s: {log.read_text()[-3000:]}")


def _stop_group(process: subprocess.Popen) -> None:
    """Stop a process started in a session of its own, and everything it started."""
    try:
        os.killpg(process.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def _run(block_text: str, lang: str, workdir: Path, env: dict[str, str]) -> str:
    """Run one example; fail with its output unless it exits 0. Returns stdout."""
    if lang == "python":
        args = [str(REPO / ".venv" / "bin" / "python"), "-c", block_text]
    else:
        args = ["bash", "-euo", "pipefail", "-c", PREAMBLE + block_text]
    done = subprocess.run(
        args, cwd=workdir, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S
    )
    assert done.returncode == 0, (
        f"exit {done.returncode} from\n{block_text}\nstdout:\n{done.stdout[-3000:]}\n"
        f"stderr:\n{done.stderr[-3000:]}"
    )
    return done.stdout


def _live_replacements(url: str) -> dict[str, str]:
    address = url.removeprefix("http://")
    return {"http://127.0.0.1:8000": url, "localhost:8000": address}


def test_live_replacements_all_occur(served):
    substitute(blocks(LIVE), _live_replacements(served))


EXAMPLES = [block for block in runnable_blocks() if block.mode in OWN_MODES - {SETUP}]


# One test per block, in README order: the examples build on each other as they do for a reader.
@pytest.mark.parametrize("block", EXAMPLES, ids=[f"{b.mode}-line{b.line}" for b in EXAMPLES])
def test_readme_block_runs(block, request, workdir):
    if block.mode == LIVE:
        url = request.getfixturevalue("served")
        text = block.text
        for literal, value in _live_replacements(url).items():
            text = text.replace(literal, value)
        _run(text, block.lang, workdir, _reader_env(workdir))
    elif block.mode == CLI:
        _run(block.text, block.lang, workdir, _reader_env(workdir))
    elif block.mode == REPLICAS:
        _run_replicas(block, workdir, request)
    elif block.mode == OPENDAP:
        _run_opendap(block, workdir, request)


def _run_replicas(block, workdir: Path, request) -> None:
    """The scale-out example: an oxigraph server and two replicas, on free ports, then stopped."""
    store, first, second = free_port(), free_port(), free_port()
    database = os.environ.get("WAITR_TEST_DATABASE_URL") or f"sqlite:///{workdir / 'replicas.db'}"
    (text,) = substitute(
        [block],
        {
            "/srv/waitr": str(workdir / "srv"),
            "127.0.0.1:7878": f"127.0.0.1:{store}",
            "postgresql+psycopg://waitr@db.internal/waitr": database,
            "--port 8001": f"--port {first}",
            "--port 8002": f"--port {second}",
        },
    )
    log = workdir / "replicas.log"
    with log.open("w") as out:
        # The block leaves its servers running in the background, as it does for a reader.
        process = subprocess.Popen(
            ["bash", "-euo", "pipefail", "-c", PREAMBLE + text + "wait\n"],
            cwd=workdir,
            env=_reader_env(workdir),
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        urls = [f"http://127.0.0.1:{port}" for port in (first, second)]
        _wait_ready(urls, process, log, timeout_s=120)
        versions = {httpx.get(u + "/readyz", timeout=5).json()["kg_version"] for u in urls}
        assert len(versions) == 1
    finally:
        _stop_group(process)


def _run_opendap(block, workdir: Path, request) -> None:
    """The OPeNDAP example against a local DAP2 server of HYCOM's URL layout."""
    from app.ingest.synth import write_synthetic
    from tests.dap_support import serve_dap

    name = "GOMu0.04/expt_90.1m000"
    folder = workdir / "dap"
    folder.mkdir(exist_ok=True)
    source = write_synthetic(
        folder / "expt_90.1m000.nc",
        seed=5,
        frames=7,
        start="2020-11-01T00:00:00",
        lat_range=(23.0, 29.0),
        lon_range=(-91.0, -83.0),
    )
    with serve_dap(folder, {name: source.name}) as base:
        (text,) = substitute(
            [block], {"https://tds.hycom.org/thredds/dodsC/": f"{base}/thredds/dodsC/"}
        )
        _run(text, block.lang, workdir, _reader_env(workdir))


def test_the_readme_has_no_untested_language():
    """A block in another language would be a command no test runs."""
    shells = {"console", "shell", "zsh", "fish", "powershell"}
    used = {block.lang for block in all_blocks()}
    assert not used & shells, f"use ```sh for shell examples, not {used & shells}"
