"""Analyst SPARQL queries on the embedded store: worker processes, deadlines, row limits.

Each query runs in one of a fixed number of worker processes (app.kg.analyst_worker) on a
read-only snapshot of the store taken at the current graph version. The number of workers caps
how many analyst queries run at once, so plan requests keep the service's own interpreter and
store; a query past its deadline is stopped by killing its worker, which frees the CPU at once.
"""

import asyncio
import contextlib
import logging
import os
import pickle
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import anyio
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
    """One worker process, spoken to through its stdin and stdout on the event loop."""

    def __init__(self, process: asyncio.subprocess.Process) -> None:
        self.process = process
        self.expired = False  # killed at a query's deadline

    @classmethod
    async def start(cls, folder: str) -> "_Worker":
        """A fresh interpreter (not a fork of this threaded one) that imports only the worker."""
        process = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "app.kg.analyst_worker",
            folder,
            str(os.getpid()),
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            cwd=Path(__file__).resolve().parents[2],
        )
        return cls(process)

    async def ask(self, message: dict, seconds: float) -> tuple | None:
        """Send a job and wait for the answer for that long (None: killed at the deadline).

        The pipes are read on the event loop, not in a thread: a cheap query then costs one
        round trip to the worker and no thread hand-offs. The deadline is a timer that kills
        the process, which ends the reads below; so the kill comes on time, however busy the
        loop is with other requests.
        """
        timer = asyncio.get_running_loop().call_later(max(0.0, seconds), self._expire)
        try:
            self.process.stdin.write(analyst_worker.frame(message))
            await self.process.stdin.drain()
            head = await self.process.stdout.readexactly(analyst_worker.HEAD.size)
            (size,) = analyst_worker.HEAD.unpack(head)
            data = await self.process.stdout.readexactly(size)
        except (asyncio.IncompleteReadError, ConnectionError) as exc:
            if self.expired:
                return None
            raise EOFError from exc
        finally:
            timer.cancel()
        return pickle.loads(data)

    def _expire(self) -> None:
        self.expired = True
        self.stop()

    def stop(self) -> None:
        """Kill the process now (SIGKILL), wherever it is."""
        with contextlib.suppress(ProcessLookupError):
            self.process.kill()

    async def reap(self) -> None:
        """Wait for the stopped process to be gone."""
        await self.process.wait()

    @property
    def alive(self) -> bool:
        """False once the process has ended (killed, or died by itself)."""
        return self.process.returncode is None


class _Snapshots:
    """Read-only copies of the store by revision, removed once no query uses them."""

    def __init__(self, store, folder: Path) -> None:
        self.store = store
        self.folder = folder
        self.current: tuple[int, str, str] | None = None  # version, path, kind
        self.making: asyncio.Task | None = None
        self.users: dict[str, int] = {}
        self.closed = False

    def _version(self) -> int:
        # The embedded store counts every write; a store without the counter, by version.
        version = getattr(self.store, "revision", None)
        return self.store.version() if version is None else version

    async def acquire(self) -> tuple[str, str]:
        """A snapshot with every write made before this call: (path, kind)."""
        version = self._version()
        # A snapshot being made may have started before the latest write: then one more.
        while self.current is None or self.current[0] < version:
            if self.closed:
                raise StoreError("the SPARQL endpoint is shutting down")
            if self.making is None:
                self.making = asyncio.ensure_future(self._make(self._version()))
            # Shielded: a cancelled query leaves the snapshot to be finished and recorded.
            await asyncio.shield(self.making)
        _, path, kind = self.current
        self.users[path] = self.users.get(path, 0) + 1
        return path, kind

    async def _make(self, version: int) -> None:
        path = self.folder / f"v{version}-{uuid.uuid4().hex[:8]}"
        try:
            # A checkpoint or a dump: off the event loop.
            kind = await asyncio.to_thread(self.store.snapshot, path)
        finally:
            self.making = None
        if self.closed:
            self._remove(str(path))
            return
        old, self.current = self.current, (version, str(path), kind)
        if old is not None and not self.users.get(old[1]):
            self._remove(old[1])

    def release(self, path: str) -> None:
        """A query is done with the snapshot; remove it if it is stale and unused."""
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
        """Remove every snapshot (one still being made is removed when it is done)."""
        self.closed = True
        shutil.rmtree(self.folder, ignore_errors=True)
        self.current = None


class LocalAnalyst:
    """Runs analyst queries on an EmbeddedStore in at most `workers` processes at once.

    Its methods run on the service's event loop (the workers' pipes belong to it). Slots are
    handed out under a condition whose lock is never held across an await, so notifying it
    never suspends, and cannot be cut short by a cancellation.
    """

    def __init__(self, store, *, workers: int, folder: str | None = None) -> None:
        self.root = Path(folder or tempfile.mkdtemp(prefix="waitr-analyst-"))
        if folder:
            # Left by a process that was killed: only the holder of the store's lock gets here.
            for leftover in ("spool", "snapshots"):
                shutil.rmtree(self.root / leftover, ignore_errors=True)
        self.spool = self.root / "spool"
        self.spool.mkdir(parents=True, exist_ok=True)
        self.snapshots = _Snapshots(store, self.root / "snapshots")
        (self.root / "snapshots").mkdir(exist_ok=True)
        self.slots = workers
        self.idle: list[_Worker] = []
        self.workers: set[_Worker] = set()
        self.starting = 0
        # Notified whenever a worker comes back or goes away: a waiting query may go on.
        self.changed = asyncio.Condition()
        self.closed = False

    def _shutting_down(self) -> StoreError:
        return StoreError("the SPARQL endpoint is shutting down")

    async def _take(self, deadline: float) -> _Worker:
        async with self.changed:
            while True:
                if self.closed:
                    raise self._shutting_down()
                while self.idle:
                    worker = self.idle.pop()
                    if worker.alive:
                        return worker
                    # Died while idle (killed from outside, out of memory): not handed out.
                    self.workers.discard(worker)
                if len(self.workers) + self.starting < self.slots:
                    break
                try:
                    async with asyncio.timeout(max(0.0, deadline - time.monotonic())):
                        await self.changed.wait()
                except BaseException as exc:
                    # Woken just as it timed out or was cancelled: pass the wake-up on.
                    self.changed.notify()
                    if isinstance(exc, TimeoutError):
                        raise BusyError(
                            f"all {self.slots} analyst query slots stayed busy until the "
                            "deadline; try again later or lower the load"
                        ) from None
                    raise
            # Counted before the start, so that concurrent queries start no more than slots.
            self.starting += 1
        try:
            worker = await _Worker.start(str(self.spool))
        except BaseException:
            self.starting -= 1
            await self._notify()
            raise
        self.starting -= 1
        self.workers.add(worker)
        if self.closed:
            await self._drop(worker)
            raise self._shutting_down()
        return worker

    async def _notify(self, everyone: bool = False) -> None:
        async with self.changed:
            if everyone:
                self.changed.notify_all()
            else:
                self.changed.notify()

    async def _give_back(self, worker: _Worker) -> None:
        if self.closed or worker.expired:
            # Expired: an answer came in just as the deadline killed the process.
            await self._drop(worker)
            return
        async with self.changed:
            self.idle.append(worker)
            self.changed.notify()

    async def _drop(self, worker: _Worker) -> None:
        # Stopped and announced before the one await that can be cancelled: the reap.
        self.workers.discard(worker)
        worker.stop()
        await self._notify()
        await worker.reap()

    async def run(self, job: QueryJob) -> Answer:
        """Run one query; QueryTimeoutError past its deadline, BusyError if no slot frees."""
        deadline = time.monotonic() + job.timeout_s
        worker = await self._take(deadline)
        try:
            path, kind = await self.snapshots.acquire()
        except BaseException:
            await self._give_back(worker)
            raise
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
            remaining = deadline - time.monotonic()
            # Waiting and the snapshot took the whole deadline: the worker need not die for it.
            reply = await worker.ask(message, remaining) if remaining > 0 else None
        except EOFError:
            await self._drop(worker)
            if self.closed:
                raise self._shutting_down() from None
            raise StoreError("the query worker stopped unexpectedly") from None
        except BaseException:
            # Cancelled mid-question: the worker's answer would come to the next query.
            await self._drop(worker)
            raise
        finally:
            self.snapshots.release(path)
        if reply is None:
            if worker.expired:
                await self._drop(worker)
            else:
                await self._give_back(worker)
            log.warning("analyst query stopped at its %.3g s deadline", job.timeout_s)
            raise QueryTimeoutError(
                f"the query ran past its {job.timeout_s:g} s deadline and was stopped"
            )
        await self._give_back(worker)
        return _answer(reply)

    def worker_pids(self) -> list[int]:
        """Process ids of the running workers (for monitoring and tests; any thread)."""
        # list() copies the set in one step, so another thread may call this.
        return [w.process.pid for w in list(self.workers)]

    async def close(self) -> None:
        """Stop every worker, wake every waiting query, remove snapshots and spool files."""
        self.closed = True
        await self._notify(everyone=True)
        for worker in list(self.workers):
            await self._drop(worker)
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
        self.free = asyncio.Semaphore(workers)
        # Its own threads: waiting on the server never takes the threads plan requests run on.
        self.threads = anyio.CapacityLimiter(workers)
        self.root = Path(folder or tempfile.mkdtemp(prefix="waitr-analyst-"))
        self.spool = self.root / "spool"
        self.spool.mkdir(parents=True, exist_ok=True)

    async def run(self, job: QueryJob) -> Answer:
        """Run one query on the server; BusyError if no slot frees before the deadline."""
        deadline = time.monotonic() + job.timeout_s
        try:
            async with asyncio.timeout(job.timeout_s):
                await self.free.acquire()
        except TimeoutError:
            raise BusyError(
                f"all {self.slots} analyst query slots stayed busy until the deadline; "
                "try again later or lower the load"
            ) from None
        try:
            return await anyio.to_thread.run_sync(self._run, job, deadline, limiter=self.threads)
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

    async def close(self) -> None:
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
