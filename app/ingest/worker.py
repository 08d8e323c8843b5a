"""The ingest worker of a service process: a thread that runs the jobs it accepted.

Each service process has one IngestWorker: a thread that runs the jobs this process accepted,
one at a time in the order they were created (every ingest writes the store), and a second
thread that writes their progress (at most every PROGRESS_INTERVAL_S), keeps their heartbeat
(updated_at) fresh and fails the jobs of processes that died. A job whose heartbeat is older
than the ingest_stale_after_s setting has lost its process: any replica marks it failed, at
start-up and periodically. A job also names its worker process
(app.ingest.worker_identity.this_worker), so one whose worker ran on this host and has ended
is failed at once, heartbeat or not: a service restarted after a crash reports its
predecessor's jobs failed as it starts. Jobs are not resumed after a restart; they are
reported as failed and can simply be posted again. The HTTP routes that feed it are in
app.api.ingest; the job rows are kept by app.ingest.job_store.
"""

import logging
import queue
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import IngestJob
from app.errors import NotFoundError, WaitrError, failure_reason
from app.ingest.job_store import (
    claim_job,
    create_job,
    fail_jobs_of_dead_workers,
    get_job,
    mark_interrupted_jobs_failed,
    touch_jobs,
    update_job,
)
from app.ingest.worker_identity import this_worker, worker_is_dead
from app.kg.store import AnyStore
from app.memory import release_freed_memory
from app.metrics import NO_METRICS, Recorder

log = logging.getLogger("waitr.ingest")

PROGRESS_INTERVAL_S = 0.2
# How long shutdown waits for the running ingest; after that its heartbeat stops and the
# next process to start (or another replica) reports it as interrupted.
STOP_TIMEOUT_S = 30.0
STOPPED = "interrupted: the service stopped before the job started"
# Folders of uploads still arriving; a job's own folder is named after the job.
INCOMING = ".incoming-"
# An incoming folder untouched this long belongs to a request that died with its process.
ABANDONED_UPLOAD_S = 3600.0


@dataclass(frozen=True)
class IngestTask:
    """What the worker needs to run one job."""

    job_id: str
    label: str  # what the job row calls the source: for an upload, the original file name
    source: str
    dataset: str
    event_variable: str | None
    upload: Path | None = None  # the folder of an uploaded file, removed when the job ends
    replace: bool = False
    source_options: dict = field(default_factory=dict)


@dataclass
class _Running:
    job_id: str
    progress: float = 0.0
    unwritten: bool = False


class IngestWorker:
    """Runs this process's ingest jobs one at a time, in the order they were created."""

    def __init__(
        self,
        *,
        store: AnyStore,
        sessions: sessionmaker[Session],
        settings: Settings,
        metrics: Recorder = NO_METRICS,
    ) -> None:
        self.store = store
        self.sessions = sessions
        self.settings = settings
        self.metrics = metrics
        self.uploads = Path(settings.ingest_upload_dir)
        self.max_upload_bytes = int(settings.ingest_max_upload_mb * 1024**2)
        self.heartbeat_s = settings.ingest_stale_after_s / 4
        self.worker = this_worker()
        self._queue: queue.Queue[IngestTask | None] = queue.Queue()
        self._lock = threading.Lock()
        self._waiting: set[str] = set()
        self._running: _Running | None = None
        self._stopping = threading.Event()
        self._runner = threading.Thread(target=self._run_jobs, name="waitr-ingest", daemon=True)
        self._reporter = threading.Thread(
            target=self._report, name="waitr-ingest-heartbeat", daemon=True
        )

    def start(self) -> None:
        """Fail the jobs of dead processes, clear their uploads, and start the threads."""
        self._fail_dead_jobs()
        self._clear_uploads(incoming_older_than_s=ABANDONED_UPLOAD_S)
        self._runner.start()
        self._reporter.start()

    def stop(self) -> None:
        """Let the running job finish (for a while), fail the queued ones, end the threads."""
        self._stopping.set()
        self._queue.put(None)
        for thread in (self._runner, self._reporter):
            if thread.is_alive():
                thread.join(STOP_TIMEOUT_S)
        if self._runner.is_alive():
            log.warning("an ingest job is still running at shutdown; it will be reported failed")

    @property
    def alive(self) -> bool:
        """Whether either thread of the worker still runs."""
        return self._runner.is_alive() or self._reporter.is_alive()

    def incoming_folder(self) -> Path:
        """A new folder for one upload as it arrives."""
        self.uploads.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=INCOMING, dir=self.uploads))

    def submit(
        self,
        *,
        label: str,
        dataset: str,
        event_variable: str | None,
        source: str | None = None,
        upload: Path | None = None,
        replace: bool = False,
        source_options: dict | None = None,
    ) -> IngestJob:
        """Record a queued job and hand it to the worker: a source, or an uploaded file."""
        with self.sessions() as session:
            job = create_job(session=session, source=label, dataset=dataset, worker=self.worker)
        folder = None
        if upload is not None:
            folder = self.uploads / job.id
            try:
                upload.parent.rename(folder)
            except OSError as exc:
                self._fail(job.id, failure_reason(exc))
                raise
            source = str(folder / upload.name)
        with self._lock:
            self._waiting.add(job.id)
        task = IngestTask(
            job.id,
            label,
            str(source),
            dataset,
            event_variable,
            folder,
            replace=replace,
            source_options=source_options or {},
        )
        self._queue.put(task)
        return job

    # --- the runner thread ---------------------------------------------------------------

    def _run_jobs(self) -> None:
        while (task := self._queue.get()) is not None:
            try:
                if self._stopping.is_set():
                    self._forget(task)
                    self.metrics.ingest_finished(status="failed", seconds=None)
                    self._fail(task.job_id, STOPPED)
                else:
                    self._run(task)
                    # A job's arrays and graph text are freed by now: hand back what the C
                    # library can (on the demo the replica still holds about 1.1 GB after
                    # a job, with or without it; see the README's Prepared inputs).
                    release_freed_memory()
            except Exception:
                # A database outage must not end the worker: later jobs still deserve a try.
                # This one's heartbeat stops, so a later sweep reports it as interrupted.
                log.exception("ingest job %s: could not record its outcome", task.job_id)
                self._forget(task)

    def _run(self, task: IngestTask) -> None:
        with self._lock:
            self._waiting.discard(task.job_id)
            self._running = _Running(task.job_id)
        with self.sessions() as session:
            claimed = claim_job(session=session, job_id=task.job_id)
        if not claimed:
            # Failed as interrupted while it waited (its heartbeat lapsed): it stays failed.
            log.warning("ingest job %s is no longer queued: not run", task.job_id)
            self._forget(task)
            return
        log.info("ingest job %s: %s as data set %s", task.job_id, task.source, task.dataset)
        started = time.perf_counter()
        try:
            # The readers and the computations (xarray, netCDF4, scipy.ndimage: about a second
            # of CPU and 100 MB) load with the first job, not with every replica that never
            # runs one; inside the try, so that a failed import fails the job.
            from app.ingest.jobs import run_ingest
            from app.ingest.products import ingest_options

            report = run_ingest(
                self.store,
                task.source,
                label=task.label,
                dataset=task.dataset,
                options=ingest_options(self.settings, event_variable=task.event_variable),
                progress=self._progress,
                replace=task.replace,
                source_options={
                    "max_load_bytes": self.settings.max_load_bytes,
                    **task.source_options,
                },
            )
        except Exception as exc:
            self.metrics.ingest_finished(status="failed", seconds=time.perf_counter() - started)
            if isinstance(exc, WaitrError):
                log.info("ingest job %s failed: %s", task.job_id, exc.message)
            else:
                log.exception("ingest job %s failed", task.job_id)
            self._forget(task)
            # Users know an upload by its name, not by where it waited on this server.
            self._fail(task.job_id, failure_reason(exc).replace(task.source, task.label))
            return
        # Counted before the job is marked: whoever sees it succeeded sees it counted too.
        self.metrics.ingest_finished(
            status="succeeded",
            seconds=time.perf_counter() - started,
            quads=report.counts.get("quads", 0),
        )
        self._forget(task)
        with self.sessions() as session:
            update_job(
                session=session,
                job_id=task.job_id,
                status="succeeded",
                progress=1.0,
                dataset=report.dataset,
                counts={**report.counts, "run_id": report.run_id},
            )
        log.info("ingest job %s succeeded: %s", task.job_id, report.counts)

    def _progress(self, fraction: float, stage: str) -> None:
        with self._lock:
            running = self._running
            if running is not None and fraction > running.progress:
                running.progress = min(fraction, 1.0)
                running.unwritten = True

    def _forget(self, task: IngestTask) -> None:
        """The job is over: no more progress writes, and its upload goes."""
        with self._lock:
            self._waiting.discard(task.job_id)
            if self._running is not None and self._running.job_id == task.job_id:
                self._running = None
        if task.upload is not None:
            shutil.rmtree(task.upload, ignore_errors=True)

    def _fail(self, job_id: str, reason: str) -> None:
        with self.sessions() as session:
            update_job(session=session, job_id=job_id, status="failed", error=reason)

    # --- the reporter thread -------------------------------------------------------------

    def _report(self) -> None:
        last_beat = time.monotonic()
        while not self._stopping.wait(PROGRESS_INTERVAL_S):
            try:
                self._write_progress()
                if time.monotonic() - last_beat >= self.heartbeat_s:
                    last_beat = time.monotonic()
                    self._beat()
                    self._fail_dead_jobs()
            except Exception:
                # The database may be back at the next tick; the heartbeat has slack for that.
                log.exception("ingest worker: could not write progress or heartbeat")

    def _write_progress(self) -> None:
        # Under the lock, so that a job's final state is never followed by a stale progress.
        with self._lock:
            running = self._running
            if running is None or not running.unwritten:
                return
            with self.sessions() as session:
                update_job(session=session, job_id=running.job_id, progress=running.progress)
            running.unwritten = False

    def _beat(self) -> None:
        with self._lock:
            ids = set(self._waiting)
            if self._running is not None:
                ids.add(self._running.job_id)
            if ids:
                with self.sessions() as session:
                    touch_jobs(session=session, job_ids=ids)

    def _fail_dead_jobs(self) -> None:
        stale_after_s = self.settings.ingest_stale_after_s
        with self.sessions() as session:
            failed = fail_jobs_of_dead_workers(session=session, is_dead=worker_is_dead)
            failed += mark_interrupted_jobs_failed(session=session, stale_after_s=stale_after_s)
        if failed:
            log.warning("%d ingest job(s) lost their process: marked failed", failed)
            self._clear_uploads()

    def _clear_uploads(self, *, incoming_older_than_s: float | None = None) -> None:
        """Remove the uploads of jobs that have ended (and old, abandoned incoming ones)."""
        for folder in self.uploads.iterdir() if self.uploads.is_dir() else ():
            if folder.name.startswith(INCOMING):
                if incoming_older_than_s is None or not _older_than(folder, incoming_older_than_s):
                    continue
            elif self._job_active(folder.name):
                continue
            log.info("removing the upload %s: no job waits for it", folder)
            shutil.rmtree(folder, ignore_errors=True)

    def _job_active(self, job_id: str) -> bool:
        with self.sessions() as session:
            try:
                return get_job(session=session, job_id=job_id).status in ("queued", "running")
            except NotFoundError:
                return False


def _older_than(folder: Path, seconds: float) -> bool:
    """Whether nothing in folder has changed for that many seconds."""
    paths = [folder, *folder.rglob("*")]
    newest = max((p.stat().st_mtime for p in paths if p.exists()), default=0.0)
    return time.time() - newest > seconds
