"""/v1/ingest: ingest jobs from an uploaded netCDF file or a path/URL, run by a background worker.

The routes queue a job with this process's IngestWorker (app.ingest.worker), which runs it and
keeps its row up to date, and read the job rows (app.ingest.job_store). Jobs are not resumed
after a restart; they are reported as failed and can simply be posted again.
"""

import re
import shutil
from datetime import datetime
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool

from app.api.errors import error_response
from app.api.schemas import ErrorOut, JobIdPath
from app.config import Settings
from app.db import IngestJob
from app.errors import InvalidRequestError, ProtocolError, WaitrError
from app.ingest.job_store import get_job, list_jobs
from app.ingest.request import default_dataset_name, make_subset
from app.ingest.worker import IngestWorker
from app.kg.terms import NAME_PATTERN, check_name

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
