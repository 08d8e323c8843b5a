"""Analyst SPARQL queries on the embedded store: worker processes, deadlines, row limits.

Each query runs in one of a fixed number of worker processes (app.kg.analyst_worker) on a
read-only snapshot of the store taken at the current graph version. The number of workers caps
how many analyst queries run at once, so plan requests keep the service's own interpreter and
store; a query past its deadline is stopped by killing its worker, which frees the CPU at once.
"""

import logging
import queue
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pyoxigraph as ox

from app.errors import (
    BusyError,
    QueryError,
    QueryTimeoutError,
    StoreError,
    TooManyRowsError,
)
from app.kg import analyst_worker

log = logging.getLogger("waitr.analyst")


@dataclass(frozen=True)
class QueryJob:
    """One analyst query: its text, dataset, output format and limits."""

    query: str
    format: str  # a key of analyst_worker.RESULT_FORMATS or GRAPH_FORMATS
    form: str = "SELECT"  # SELECT, ASK, CONSTRUCT or DESCRIBE
    union: bool = True
    default_graphs: list[str] | None = None
    named_graphs: list[str] | None = None
    timeout_s: float = 30.0
    max_rows: int = 100_000


@dataclass(frozen=True)
class Answer:
    """A serialised result: in memory (body) or in a spool file the caller must delete (path)."""

    body: bytes | None
    path: str | None
    rows: int


class _Worker:
    """One worker process, spoken to through its stdin and stdout."""

    def __init__(self, folder: str) -> None:
        # A fresh interpreter (not a fork of this threaded one) that imports only the worker.
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.kg.analyst_worker", folder],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            cwd=Path(__file__).resolve().parents[2],
        )

    def ask(self, message: dict, deadline: float) -> tuple | None:
        """Send a job and wait for the answer until the deadline (None: still running)."""
        analyst_worker.send(self.process.stdin, message)
        out = self.process.stdout
        ready, _, _ = select.select([out], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            return None
        return analyst_worker.receive(out)

    def kill(self) -> None:
        """Stop the process now (SIGKILL), wherever it is."""
        self.process.kill()
        self.process.wait(timeout=5)
        self.process.stdin.close()
        self.process.stdout.close()


class _Snapshots:
    """Read-only copies of the store by revision, removed once no query uses them."""

    def __init__(self, store, folder: Path) -> None:
        self.store = store
        self.folder = folder
        self.lock = threading.Lock()
        self.current: tuple[int, str, str] | None = None  # version, path, kind
        self.users: dict[str, int] = {}

    def acquire(self) -> tuple[str, str]:
        """The snapshot of the current version (made if needed): (path, kind)."""
        # The embedded store counts every write; a store without the counter, by version.
        version = getattr(self.store, "revision", None)
        if version is None:
            version = self.store.version()
        with self.lock:
            if self.current is None or self.current[0] != version:
                path = self.folder / f"v{version}-{uuid.uuid4().hex[:8]}"
                kind = self.store.snapshot(path)
                old, self.current = self.current, (version, str(path), kind)
                if old is not None and not self.users.get(old[1]):
                    self._remove(old[1])
            _, path, kind = self.current
            self.users[path] = self.users.get(path, 0) + 1
            return path, kind

    def release(self, path: str) -> None:
        """A query is done with the snapshot; remove it if it is stale and unused."""
        with self.lock:
            self.users[path] -= 1
            if not self.users[path] and (self.current is None or self.current[1] != path):
                self._remove(path)

    def _remove(self, path: str) -> None:
        self.users.pop(path, None)
        target = Path(path)
        if target.is_dir():
            shutil.rmtree(target, ignore_errors=True)
        else:
            target.unlink(missing_ok=True)

    def close(self) -> None:
        """Remove every snapshot."""
        with self.lock:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.current = None


class LocalAnalyst:
    """Runs analyst queries on an EmbeddedStore in at most `workers` processes at once."""

    def __init__(self, store, *, workers: int, folder: str | None = None) -> None:
        self.root = Path(folder or tempfile.mkdtemp(prefix="waitr-analyst-"))
        self.spool = self.root / "spool"
        self.spool.mkdir(parents=True, exist_ok=True)
        self.snapshots = _Snapshots(store, self.root / "snapshots")
        (self.root / "snapshots").mkdir(exist_ok=True)
        self.slots = workers
        self.idle: queue.Queue[_Worker] = queue.Queue()
        self.started = 0
        self.lock = threading.Lock()
        self.closed = False

    def _take(self, deadline: float) -> _Worker:
        with self.lock:
            if self.closed:
                raise StoreError("the SPARQL endpoint is shutting down")
            try:
                return self.idle.get_nowait()
            except queue.Empty:
                if self.started < self.slots:
                    self.started += 1
                    return _Worker(str(self.spool))
        try:
            return self.idle.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise BusyError(
                f"all {self.slots} analyst query slots stayed busy until the deadline; "
                "try again later or lower the load"
            ) from None

    def _give_back(self, worker: _Worker | None) -> None:
        with self.lock:
            if worker is None:
                self.started -= 1
            elif self.closed:
                worker.kill()
            else:
                self.idle.put(worker)

    def run(self, job: QueryJob) -> Answer:
        """Run one query (blocking: call it from a worker thread)."""
        deadline = time.monotonic() + job.timeout_s
        worker = self._take(deadline)
        path, kind = self.snapshots.acquire()
        try:
            message = {
                "query": job.query,
                "format": job.format,
                "union": job.union,
                "default_graphs": job.default_graphs,
                "named_graphs": job.named_graphs,
                "max_rows": job.max_rows,
                "snapshot": path,
                "snapshot_kind": kind,
            }
            try:
                reply = worker.ask(message, deadline)
            except (EOFError, OSError):
                worker.kill()
                worker = None
                raise StoreError("the query worker stopped unexpectedly") from None
            if reply is None:
                worker.kill()
                worker = None
                log.warning("analyst query stopped at its %.3g s deadline", job.timeout_s)
                raise QueryTimeoutError(
                    f"the query ran past its {job.timeout_s:g} s deadline and was stopped"
                )
        finally:
            self.snapshots.release(path)
            self._give_back(worker)
        return _answer(reply)

    def worker_pids(self) -> list[int]:
        """Process ids of the idle workers (for monitoring and tests)."""
        with self.idle.mutex:
            return [w.process.pid for w in self.idle.queue]

    def close(self) -> None:
        """Stop every worker and remove snapshots and spool files."""
        with self.lock:
            self.closed = True
            while True:
                try:
                    self.idle.get_nowait().kill()
                except queue.Empty:
                    break
        self.snapshots.close()
        shutil.rmtree(self.root, ignore_errors=True)


class RemoteAnalyst:
    """Runs analyst queries on a RemoteStore's SPARQL server, with the same formats and limits.

    The server answers in TSV (solutions) or N-Triples (graphs), which count rows exactly;
    Oxigraph's writers turn them into the asked format here, as the local workers do. The
    server's own timeout (e.g. `oxigraph serve --timeout-s`) is what stops its work: closing
    the connection at the deadline does not.
    """

    def __init__(self, store, *, workers: int, folder: str | None = None) -> None:
        self.store = store
        self.slots = workers
        self.free = threading.BoundedSemaphore(workers)
        self.root = Path(folder or tempfile.mkdtemp(prefix="waitr-analyst-"))
        self.spool = self.root / "spool"
        self.spool.mkdir(parents=True, exist_ok=True)

    def run(self, job: QueryJob) -> Answer:
        """Run one query on the server (blocking: call it from a worker thread)."""
        deadline = time.monotonic() + job.timeout_s
        if not self.free.acquire(timeout=job.timeout_s):
            raise BusyError(
                f"all {self.slots} analyst query slots stayed busy until the deadline; "
                "try again later or lower the load"
            )
        try:
            return self._run(job, deadline)
        except analyst_worker.TooManyRows:
            raise TooManyRowsError(
                f"the result has more than {job.max_rows} rows (the endpoint's limit); "
                "narrow the query or add LIMIT/OFFSET to page"
            ) from None
        finally:
            self.free.release()

    def _run(self, job: QueryJob, deadline: float) -> Answer:
        folder = str(self.spool)
        media = {
            "ASK": "application/sparql-results+json",
            "CONSTRUCT": "application/n-triples",
            "DESCRIBE": "application/n-triples",
        }.get(job.form, "text/tab-separated-values")
        received = (
            analyst_worker.RowCounter(folder, job.max_rows)
            if job.form == "SELECT"
            else analyst_worker.Spool(folder)
        )
        stream = self.store.stream_query(
            job.query,
            media,
            union_default=job.union,
            default_graphs=job.default_graphs,
            named_graphs=job.named_graphs,
            timeout_s=max(0.001, deadline - time.monotonic()),
        )
        try:
            with stream as (_, chunks):
                for chunk in chunks:
                    received.write(chunk)
        except BaseException:
            received.discard()
            raise
        if job.form == "SELECT":
            spool = analyst_worker.from_tsv(received, job.format, folder)
            return _spooled(spool, received.rows)
        try:
            if job.form == "ASK":
                parsed = ox.parse_query_results(
                    **received.reader(), format=ox.QueryResultsFormat.JSON
                )
                spool = analyst_worker.Spool(folder)
                parsed.serialize(spool, format=analyst_worker.RESULT_FORMATS[job.format])
                return _spooled(spool, 1)
            triples = ox.parse(**received.reader(), format=ox.RdfFormat.N_TRIPLES)
            spool, rows = analyst_worker.write_graph(triples, job.format, job.max_rows, folder)
            return _spooled(spool, rows)
        finally:
            received.discard()

    def worker_pids(self) -> list[int]:
        """No local workers: the server runs the queries."""
        return []

    def close(self) -> None:
        """Remove spool files."""
        shutil.rmtree(self.root, ignore_errors=True)


def _spooled(spool: analyst_worker.Spool, rows: int) -> Answer:
    kind, payload = spool.result()
    if kind == "bytes":
        return Answer(payload, None, rows)
    return Answer(None, payload, rows)


def _answer(reply: tuple) -> Answer:
    if reply[0] == "ok":
        _, kind, payload, rows = reply
        if kind == "bytes":
            return Answer(payload, None, rows)
        return Answer(None, payload, rows)
    _, code, message = reply
    if code == "too_many_rows":
        raise TooManyRowsError(
            f"{message} (the endpoint's limit); narrow the query or add LIMIT/OFFSET to page"
        )
    raise QueryError(message)
