"""What tests and benches start and stop: free ports, `waitr serve` and `oxigraph serve` as child
processes, and the app on a live server in a thread of this process.

One readiness rule: a server is up once GET of its health path answers 200, asked every 50 ms
until START_TIMEOUT_S has passed or the process has exited. One stop rule: SIGTERM, then SIGKILL
after STOP_TIMEOUT_S, and the process reaped. Benches import this module as tests do; it holds
no fixtures, so importing it runs no test set-up.
"""

import fcntl
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import uvicorn

REPO = Path(__file__).resolve().parent.parent
# The demo start ingests a week of data first: a minute and more on a busy machine.
START_TIMEOUT_S = 300
STOP_TIMEOUT_S = 30
POLL_S = 0.05


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def answers(url: str, path: str = "/healthz") -> bool:
    """Whether GET url+path answers 200 within a second."""
    try:
        return httpx.get(url + path, timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


def wait_until_up(
    url: str,
    process: subprocess.Popen | None = None,
    path: str = "/healthz",
    timeout_s: float = START_TIMEOUT_S,
) -> bool:
    """The readiness rule: True once url+path answers 200; False past timeout_s or once process
    has exited."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            return False
        if answers(url, path):
            return True
        time.sleep(POLL_S)
    return False


def stop(process: subprocess.Popen | None, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """The stop rule: SIGTERM, SIGKILL if it lingers past timeout_s, and reap."""
    if process is None or process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def built_once(tmp_path_factory, name: str, build: Callable[[Path], None]) -> Path:
    """The folder name, filled by build(folder) once per test run: the xdist workers share
    it (the first to ask builds it under a file lock, the others wait for it). Callers that
    write copy it first."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's folder, above each worker's own
    folder, done = root / name, root / f"{name}.built"
    with (root / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            build(folder)
            done.touch()
    return folder


class WaitrServe:
    """`waitr serve` as a child process on a fresh loopback port, its output in a log file.

    env is the child's whole environment; args go after `serve --port N`. Each start takes a
    new port and appends to the log, so one object serves a restart too.
    """

    def __init__(
        self,
        env: dict[str, str],
        log: Path,
        *,
        args: tuple[str, ...] = (),
        cwd: Path = REPO,
        ready_path: str = "/healthz",
        timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        self.env = env
        self.log = log
        self.args = tuple(map(str, args))
        self.cwd = cwd
        self.ready_path = ready_path
        self.timeout_s = timeout_s
        self.process: subprocess.Popen | None = None
        self.port = 0
        self.url = ""
        self.starts = 0

    def spawn(self) -> "WaitrServe":
        """Start the process without waiting for it (see wait_until_up)."""
        assert self.process is None or self.process.poll() is not None, "already running"
        self.starts += 1
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        with self.log.open("ab") as out:
            if self.starts > 1:
                # Only between starts: a log of one start is the service's own lines alone.
                out.write(f"\n--- start {self.starts} on port {self.port}\n".encode())
                out.flush()
            self.process = subprocess.Popen(
                [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port), *self.args],
                cwd=self.cwd,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        return self

    def wait_until_up(self) -> "WaitrServe":
        """Return once it is up; RuntimeError with the log's end if it exits or times out."""
        if not wait_until_up(self.url, self.process, self.ready_path, self.timeout_s):
            state = "exited" if self.process.poll() is not None else "did not start"
            raise RuntimeError(f"waitr serve {state}:\n{self.tail()}")
        return self

    def start(self, attempts: int = 3) -> "WaitrServe":
        """Spawn and wait until it is up; a port taken before the bind is tried again."""
        for attempt in range(attempts):
            self.spawn()
            if wait_until_up(self.url, self.process, self.ready_path, self.timeout_s):
                return self
            if self.process.poll() is None or attempt == attempts - 1:
                break
        stop(self.process)
        raise RuntimeError(f"waitr serve did not start:\n{self.tail()}")

    def kill(self) -> int:
        """SIGKILL it and reap it; returns its exit status."""
        self.process.send_signal(signal.SIGKILL)
        return self.process.wait(timeout=STOP_TIMEOUT_S)

    def stop(self) -> None:
        """The stop rule."""
        stop(self.process)

    def tail(self, chars: int = 4000) -> str:
        """The end of the log, for error messages."""
        return self.log.read_text(errors="replace")[-chars:] if self.log.exists() else ""

    def __enter__(self) -> "WaitrServe":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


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
            raise RuntimeError("the `oxigraph` server is missing: install the dev dependencies")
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
            if wait_until_up(self.url, self.process, "/query?query=ASK%7B%7D", timeout_s=30):
                return self
        log.seek(0)
        raise RuntimeError(f"oxigraph serve did not start: {log.read().decode()[-2000:]}")

    def clear(self) -> None:
        """Remove every graph (DROP ALL)."""
        done = httpx.post(self.url + "/update", data={"update": "DROP ALL"}, timeout=60)
        done.raise_for_status()

    def __exit__(self, *exc) -> None:
        stop(self.process)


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
        if not wait_until_up(self.url):
            raise RuntimeError(f"the live server did not start within {START_TIMEOUT_S} s")
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=STOP_TIMEOUT_S)


STORE_KINDS = ["embedded", "remote"]


@contextmanager
def running(settings, store_kind: str):
    """The app on a live server; "remote": over an `oxigraph serve` of the same storage."""
    from app.main import create_app

    with ExitStack() as stack:
        if store_kind == "remote" and not settings.store_url.startswith("http"):
            url = settings.store_url
            location = Path(url.removeprefix("oxigraph:")) if url != "memory:" else None
            oxigraph = stack.enter_context(OxigraphServer(location))
            settings = settings.model_copy(update={"store_url": oxigraph.url})
        yield stack.enter_context(LiveServer(create_app(settings)))
