"""/v1/ingest: ingest jobs from an uploaded netCDF file or a path/URL, run by a background worker.

Each service process has one IngestWorker: a thread that runs the jobs this process accepted,
one at a time in the order they were created (every ingest writes the store), and a second
thread that writes their progress (at most every PROGRESS_INTERVAL_S), keeps their heartbeat
(updated_at) fresh and fails the jobs of processes that died. A job whose heartbeat is older
than the ingest_stale_after_s setting has lost its process: any replica marks it failed, at
start-up and periodically. A job also names its worker process (app.ingest.jobs.this_worker),
so one whose worker ran on this host and has ended is failed at once, heartbeat or not: a
service restarted after a crash reports its predecessor's jobs failed as it starts. Jobs are
not resumed after a restart; they are reported as failed
and can simply be posted again.
"""

import logging
import queue
import re
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app.api.errors import error_response
from app.api.schemas import ErrorOut, JobIdPath
from app.config import Settings
from app.db import IngestJob, claim_job, list_jobs, touch_jobs
from app.demo import ingest_options
from app.errors import InvalidRequestError, NotFoundError, ProtocolError, WaitrError
from app.holds.repository import (
    create_job,
    fail_jobs_of_dead_workers,
    get_job,
    mark_interrupted_jobs_failed,
    update_job,
)
from app.ingest.jobs import (
    default_dataset_name,
    failure_reason,
    run_ingest,
    this_worker,
    worker_is_dead,
)
from app.ingest.sources import make_subset
from app.kg.store import AnyStore
from app.kg.terms import NAME_PATTERN, check_name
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
# Bytes of a refused body read anyway, so that the client gets to read the 413.
DRAIN_LIMIT = 64 * 1024**2
MAX_JSON_BYTES = 64 * 1024
MAX_FIELD_BYTES = 4096
# Room for the multipart boundaries and the text fields around the file.
FORM_OVERHEAD = 64 * 1024
# No "source" here: any web page can make a browser post a form to a loopback service, while
# JSON gets the browser's CORS check first, so a path or URL to read only comes as JSON.
FORM_FIELDS = ("file", "dataset", "event_variable", "replace")
VARIABLE_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"

JobStatus = Literal["queued", "running", "succeeded", "failed"]


class IngestRequest(BaseModel):
    """POST /v1/ingest as JSON: a source the service can read itself."""

    model_config = ConfigDict(extra="forbid")

    source: str = Field(
        min_length=1, max_length=4096, description="a netCDF path on the server, or a URL"
    )
    dataset: str | None = Field(
        None,
        max_length=64,
        # Shown in the schema; check_name refuses a misfit as invalid_request, naming it.
        json_schema_extra={"pattern": NAME_PATTERN},
        description="data-set name (default: from the file name)",
    )
    event_variable: str | None = Field(
        None,
        pattern=VARIABLE_PATTERN,
        description="water_temp, salinity, surf_el or current_speed (default: from the data)",
    )
    replace: bool = Field(
        False,
        description="ingest the data set afresh; by default a source for a data set already in "
        "the graph continues it (new frames appended, changed ones replaced)",
    )
    lat_range: tuple[float, float] | None = Field(
        None, description="[min, max] latitude of a subset to read (degrees north)"
    )
    lon_range: tuple[float, float] | None = Field(
        None, description="[min, max] longitude of a subset to read (degrees east, -180..180)"
    )
    start: str | None = Field(None, description="first time step to read, ISO 8601 (UTC)")
    end: str | None = Field(None, description="last time step to read, ISO 8601 (UTC)")

    def source_options(self) -> dict:
        """The subset to read, as open_source takes it."""
        names = ("lat_range", "lon_range", "start", "end")
        return {name: getattr(self, name) for name in names if getattr(self, name) is not None}


class IngestJobOut(BaseModel):
    """An ingest job as POST /v1/ingest and GET /v1/ingest/{id} return it."""

    id: str
    status: JobStatus
    progress: float = Field(ge=0, le=1)
    source: str = Field(description="the path or URL, or for an upload the original file name")
    dataset: str | None
    run_id: str | None = Field(None, description="the PROV ingest run, once succeeded")
    counts: dict[str, int] | None = Field(
        None, description="frames, events, hazards, waypoints, bridge_nodes, edges, quads"
    )
    error: str | None = Field(None, description="why the job failed, in one line")
    created_at: datetime
    updated_at: datetime = Field(description="the job's heartbeat while queued or running")
    finished_at: datetime | None


# The text fields have no "type": every part of a form is text on the wire, so a type says
# nothing (and a fuzzer's "array" of one value is the same bytes as that value).
UPLOAD_FORM = {
    "type": "object",
    "required": ["file"],
    "properties": {
        "file": {"type": "string", "format": "binary", "description": "a HYCOM netCDF file"},
        "dataset": {
            "pattern": NAME_PATTERN,
            "description": IngestRequest.model_fields["dataset"].description,
        },
        "event_variable": {
            "pattern": VARIABLE_PATTERN,
            "description": IngestRequest.model_fields["event_variable"].description,
        },
        "replace": {"description": IngestRequest.model_fields["replace"].description},
    },
}

ERRORS = {
    400: {"model": ErrorOut, "description": "a malformed multipart/form-data body"},
    404: {"model": ErrorOut, "description": "no such ingest job"},
    413: {"model": ErrorOut, "description": "the upload is larger than the service accepts"},
    415: {"model": ErrorOut, "description": "neither multipart/form-data nor JSON"},
    422: {"model": ErrorOut, "description": "no source, two sources, or a bad name (named)"},
}

router = APIRouter(prefix="/v1", tags=["ingest"])


def job_out(job: IngestJob) -> IngestJobOut:
    """A job row as its API body."""
    counts = dict(job.counts) if job.counts else None
    # The run id is kept beside the counts: they are written together when a job succeeds.
    run_id = counts.pop("run_id", None) if counts else None
    return IngestJobOut(
        id=job.id,
        status=job.status,
        progress=job.progress,
        source=job.source,
        dataset=job.dataset,
        run_id=run_id,
        counts=counts,
        error=job.error,
        created_at=job.created_at,
        updated_at=job.updated_at,
        finished_at=job.finished_at,
    )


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


# --- request parsing ---------------------------------------------------------------------


class _TooLarge(Exception):
    """The body passed a size limit."""


class _UploadForm:
    """Streams one multipart/form-data body: text fields to memory, the file part to disk."""

    def __init__(self, boundary: bytes, folder: Path, max_file_bytes: int) -> None:
        self.folder = folder
        self.max_file_bytes = max_file_bytes
        self.fields: dict[str, str] = {}
        self.filename: str | None = None
        self.path: Path | None = None
        self.size = 0
        self.pending: list[bytes] = []
        self._name = ""
        self._value = bytearray()
        self._header_name = b""
        self._header_value = b""
        self._disposition = b""
        self._file = None
        self.parser = MultipartParser(
            boundary,
            {
                "on_part_begin": self._part_begin,
                "on_header_field": self._header_field,
                "on_header_value": self._header_value_data,
                "on_header_end": self._header_end,
                "on_headers_finished": self._headers_finished,
                "on_part_data": self._part_data,
                "on_part_end": self._part_end,
                "on_end": self._end,
            },
        )
        self.ended = False

    async def feed(self, chunk: bytes) -> None:
        """Parse one chunk of the body, writing the file's bytes outside the event loop."""
        self.parser.write(chunk)
        if self.pending and self._file is not None:
            data, self.pending = b"".join(self.pending), []
            await run_in_threadpool(self._file.write, data)

    def _end(self) -> None:
        self.ended = True

    def close(self) -> None:
        """Close the file being written (the caller decides whether to keep it)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def _part_begin(self) -> None:
        self._disposition = b""
        self._value = bytearray()

    def _header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_name += data[start:end]

    def _header_value_data(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def _header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        self._header_name = self._header_value = b""

    def _headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        self._name = options.get(b"name", b"").decode("utf-8", "replace")
        if self._name == "source":
            raise InvalidRequestError(
                'a form carries an upload only: send a path or URL as JSON {"source": ...}'
            )
        if self._name not in FORM_FIELDS:
            raise InvalidRequestError(
                f"unknown form field {self._name!r}: send {', '.join(FORM_FIELDS)}"
            )
        if self._name in self.fields or (self._name == "file" and self.filename is not None):
            raise InvalidRequestError(f"form field {self._name!r} is given twice: send it once")
        if self._name == "file":
            sent = options.get(b"filename", b"").decode("utf-8", "replace")
            # Browsers send a base name; others may send a path, on either kind of system.
            self.filename = sent.replace("\\", "/").rsplit("/", 1)[-1][:255] or "upload.nc"
            self.path = self.folder / _safe_file_name(self.filename)
            self._file = self.path.open("wb")

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        if self._name == "file":
            self.size += end - start
            if self.size > self.max_file_bytes:
                raise _TooLarge()
            self.pending.append(data[start:end])
        else:
            self._value += data[start:end]
            if len(self._value) > MAX_FIELD_BYTES:
                raise InvalidRequestError(
                    f"form field {self._name!r} is longer than {MAX_FIELD_BYTES} bytes"
                )

    def _part_end(self) -> None:
        if self._name != "file":
            self.fields[self._name] = self._value.decode("utf-8", "replace")


def _safe_file_name(name: str) -> str:
    """A file name that is safe on disk, keeping the original's look (and suffix)."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).lstrip(".")
    return cleaned[-100:] or "upload.nc"


def _checked(values: dict[str, str]) -> IngestRequest:
    """The fields as an IngestRequest, or the API's 422 naming the bad field."""
    try:
        return IngestRequest.model_validate(values)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False)) from None


def _too_large(media: str, max_upload_bytes: int):
    """The 413 answer for a JSON body or an upload over its limit."""
    if media == "application/json":
        message = f"the JSON body is larger than {MAX_JSON_BYTES // 1024} KiB: send only a source"
    else:
        message = (
            f"the upload is larger than {max_upload_bytes / 1024**2:g} MiB, the most this "
            "service accepts (setting WAITR_INGEST_MAX_UPLOAD_MB): give a path or URL instead"
        )
    return error_response(413, "payload_too_large", message)


async def _drain(chunks) -> None:
    """Read (and drop) what is left of a refused body, up to DRAIN_LIMIT."""
    seen = 0
    async for chunk in chunks:
        seen += len(chunk)
        if seen > DRAIN_LIMIT:
            break


def _declared_length(request: Request) -> int | None:
    value = request.headers.get("content-length", "")
    return int(value) if value.isascii() and value.isdigit() else None


async def _read_json(request: Request, chunks) -> IngestRequest:
    length = _declared_length(request)
    if length is not None and length > MAX_JSON_BYTES:
        raise _TooLarge()
    body = bytearray()
    async for chunk in chunks:
        body += chunk
        if len(body) > MAX_JSON_BYTES:
            raise _TooLarge()
    try:
        # Strict: JSON true is not 0.0, as lax validation would have it (forms stay lax:
        # their fields are all strings).
        return IngestRequest.model_validate_json(bytes(body), strict=True)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False)) from None


REMOTE_PREFIXES = ("http://", "https://", "dap2+http://", "dap2+https://")


def check_source_allowed(source: str, settings: Settings) -> None:
    """Refuse (422) a source this service is set not to read: a URL, or a path elsewhere."""
    if source.lower().startswith(REMOTE_PREFIXES):
        if not settings.ingest_allow_urls:
            raise InvalidRequestError(
                "this service does not fetch sources from URLs (WAITR_INGEST_ALLOW_URLS is "
                "false): upload the file, or give a path on the server"
            )
        return
    roots = [Path(r).resolve() for r in settings.ingest_source_roots.split(":") if r.strip()]
    if not roots:
        return
    # resolve() takes "..", and symbolic links that exist, out of the path first.
    path = Path(source).resolve()
    if not any(path.is_relative_to(root) for root in roots):
        raise InvalidRequestError(
            "this service reads server paths only under WAITR_INGEST_SOURCE_ROOTS "
            f"({settings.ingest_source_roots}): upload the file, or move it there"
        )


def _form_request(form: _UploadForm) -> IngestRequest:
    """The form's fields as an IngestRequest whose source, for an upload, is its file name."""
    if form.path is None:
        raise InvalidRequestError(
            'the form has no file: upload one, or send a path or URL as JSON {"source": ...}'
        )
    values = dict(form.fields)
    if form.path is not None:
        values["source"] = form.filename
    return _checked(values)


async def _receive_upload(request: Request, chunks, worker: IngestWorker, content_type: str):
    """Stream the form's file to a new incoming folder: (form, folder)."""
    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise ProtocolError("multipart/form-data without a boundary: let the client set it")
    length = _declared_length(request)
    if length is not None and length > worker.max_upload_bytes + FORM_OVERHEAD:
        raise _TooLarge()
    folder = await run_in_threadpool(worker.incoming_folder)
    form = _UploadForm(boundary, folder, worker.max_upload_bytes)
    try:
        async for chunk in chunks:
            await form.feed(chunk)
        form.parser.finalize()
        if not form.ended:
            # Parts cut off here would be dropped without a word (a dataset or replace field).
            raise ProtocolError("the multipart/form-data body ends before its closing boundary")
    except BaseException as exc:
        form.close()
        # Nothing of a refused upload stays on disk.
        shutil.rmtree(folder, ignore_errors=True)
        if isinstance(exc, FormParserError):
            raise ProtocolError("the multipart/form-data body is malformed") from None
        raise
    form.close()
    return form, folder


# --- routes ------------------------------------------------------------------------------


def _worker(request: Request) -> IngestWorker:
    return request.app.state.ingest


@router.post(
    "/ingest",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=IngestJobOut,
    responses={k: ERRORS[k] for k in (400, 413, 415, 422)},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {"schema": UPLOAD_FORM},
                "application/json": {"schema": IngestRequest.model_json_schema()},
            },
        }
    },
)
async def create_ingest_job(request: Request, response: Response):
    """Queue an ingest of an uploaded netCDF file (multipart) or of a path or URL (JSON)."""
    worker = _worker(request)
    content_type = request.headers.get("content-type", "")
    media = content_type.split(";", 1)[0].strip().lower()
    # One iterator for the whole request, so that a refused body is drained where it stopped.
    chunks = request.stream()
    if media not in ("application/json", "multipart/form-data"):
        await _drain(chunks)
        return error_response(
            415,
            "unsupported_media_type",
            f"content type {media or 'none'!r}: send multipart/form-data with a netCDF file, "
            "or application/json with a source",
        )
    folder = upload = None
    try:
        if media == "application/json":
            body = await _read_json(request, chunks)
        else:
            form, folder = await _receive_upload(request, chunks, worker, content_type)
            body, upload = _form_request(form), form.path
        label = body.source.strip()
        if not label:
            raise InvalidRequestError("the source is empty: give a path or URL")
        if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in label):
            raise InvalidRequestError("the source holds control characters: give a path or URL")
        if not upload:
            check_source_allowed(label, request.app.state.settings)
        make_subset(**body.source_options())
        job = await run_in_threadpool(
            worker.submit,
            label=label,
            # "" is a name given, and refused as the schema's pattern says: not a default.
            dataset=check_name(
                default_dataset_name(label) if body.dataset is None else body.dataset
            ),
            event_variable=body.event_variable,
            source=None if upload else label,
            upload=upload,
            replace=body.replace,
            source_options=body.source_options(),
        )
    except _TooLarge:
        await _drain(chunks)
        return _too_large(media, worker.max_upload_bytes)
    except (WaitrError, RequestValidationError):
        # Read the rest first: a client still sending its file could miss the answer.
        await _drain(chunks)
        raise
    finally:
        # A submitted upload's folder now carries its job's name; any other must not stay.
        if folder is not None and folder.exists():
            await run_in_threadpool(shutil.rmtree, folder, True)
    response.headers["Location"] = f"/v1/ingest/{job.id}"
    return job_out(job)


@router.get("/ingest", response_model=list[IngestJobOut], responses={422: ERRORS[422]})
def list_ingest_jobs(
    request: Request,
    limit: Annotated[int, Query(ge=1, le=500, description="at most this many jobs")] = 20,
) -> list[IngestJobOut]:
    """Recent ingest jobs, newest first."""
    with _worker(request).sessions() as session:
        return [job_out(job) for job in list_jobs(session=session, limit=limit)]


@router.get(
    "/ingest/{job_id}",
    response_model=IngestJobOut,
    responses={404: ERRORS[404], 422: ERRORS[422]},
)
def get_ingest_job(job_id: JobIdPath, request: Request) -> IngestJobOut:
    """One ingest job: its status, progress 0..1, counts once done, or why it failed."""
    with _worker(request).sessions() as session:
        return job_out(get_job(session=session, job_id=job_id))
