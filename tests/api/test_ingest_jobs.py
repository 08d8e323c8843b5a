"""POST /v1/ingest and its jobs, through a live server and a real HTTP client."""

import shutil
import time
from contextlib import ExitStack
from datetime import datetime, timedelta
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from app.db import IngestJob, make_engine, session_factory, upgrade, utcnow
from app.ingest.job_store import create_job, update_job
from app.kg.queries import DATASETS
from tests.conftest import REAL_SMALL, make_settings
from tests.harness import running

COUNT_QUADS = "SELECT (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?s ?p ?o } }"


@pytest.fixture
def service(tmp_path, empty_db_url):
    """start(**overrides) -> a live server on an embedded store, on SQLite and PostgreSQL.

    For the tests where the kind of store makes no difference; uploads go under tmp_path.
    """
    with ExitStack() as stack:

        def start(**overrides):
            settings = make_settings(
                tmp_path,
                database_url=empty_db_url,
                ingest_upload_dir=str(tmp_path / "uploads"),
                **overrides,
            )
            return stack.enter_context(running(settings, "embedded"))

        yield start


SOURCE_FILES = (
    "PREFIX w: <https://w3id.org/waitr/ont#> SELECT DISTINCT ?path WHERE { ?s w:sourceFile ?path }"
)


def uploads_of(tmp_path: Path) -> list[str]:
    """What is left in the upload folder."""
    folder = tmp_path / "uploads"
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def upload(url: str, path: Path, *, name: str | None = None, **fields) -> httpx.Response:
    """POST a file as multipart/form-data, with optional form fields."""
    with path.open("rb") as f:
        files = {"file": (name or path.name, f, "application/x-netcdf")}
        return httpx.post(url + "/v1/ingest", files=files, data=fields, timeout=60)


def wait_for(url: str, job_id: str, timeout_s: float = 240) -> tuple[dict, list[float]]:
    """Poll a job until it ends: (the job, every progress seen on the way)."""
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = httpx.get(f"{url}/v1/ingest/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        seen.append(job["progress"])
        if job["status"] in ("succeeded", "failed"):
            return job, seen
        time.sleep(0.05)
    pytest.fail(f"job {job_id} did not end within {timeout_s} s")


def dataset_labels(url: str) -> list[str]:
    """The data sets the graph describes, through /sparql."""
    r = httpx.get(url + "/sparql", params={"query": DATASETS})
    assert r.status_code == 200, r.text
    return [b["label"]["value"] for b in r.json()["results"]["bindings"]]


def quad_count(url: str) -> int:
    """How many quads the named graphs hold, through /sparql."""
    r = httpx.get(url + "/sparql", params={"query": COUNT_QUADS})
    assert r.status_code == 200, r.text
    return int(r.json()["results"]["bindings"][0]["n"]["value"])


def when(text: str) -> datetime:
    """An API time (ISO 8601, UTC) as a datetime."""
    return datetime.fromisoformat(text)


def assert_error(r: httpx.Response, status: int, code: str) -> str:
    """The response is the JSON error body with that status and code: its message."""
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    error = r.json()["error"]
    assert error["code"] == code, error
    assert error["message"] and "\n" not in error["message"]
    return error["message"]


def test_an_upload_is_ingested_and_reports_its_progress(live, empty_db_url, tmp_path, small_synth):
    server = live(database_url=empty_db_url, ingest_upload_dir=str(tmp_path / "uploads"))
    r = upload(server.url, small_synth, name="gulf week.nc", dataset="uploaded")
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/ingest/{job['id']}"
    assert (job["status"], job["progress"], job["source"]) == ("queued", 0.0, "gulf week.nc")
    assert job["dataset"] == "uploaded" and job["finished_at"] is None

    done, seen = wait_for(server.url, job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert seen == sorted(seen) and seen[-1] == 1.0
    counts = done["counts"]
    assert counts["frames"] == 6
    for name in ("events", "hazards", "waypoints", "quads"):
        assert counts[name] > 0, name
    assert done["run_id"] and done["error"] is None
    assert done["finished_at"].endswith("Z")
    assert when(done["created_at"]) <= when(done["finished_at"])
    assert "uploaded" in dataset_labels(server.url)
    # The graph names the file the user sent, never the service's spool path.
    files = httpx.get(server.url + "/sparql", params={"query": SOURCE_FILES}).json()
    names = {b["path"]["value"] for b in files["results"]["bindings"]}
    assert names == {"gulf week.nc"}
    # The upload is gone once its job has ended.
    assert uploads_of(tmp_path) == []


def test_a_json_source_path_is_ingested(live, empty_db_url, tmp_path, hycom_dir):
    server = live(database_url=empty_db_url, ingest_upload_dir=str(tmp_path / "uploads"))
    r = httpx.post(server.url + "/v1/ingest", json={"source": str(REAL_SMALL)})
    assert r.status_code == 202, r.text
    done, _ = wait_for(server.url, r.json()["id"])
    assert done["status"] == "succeeded", done["error"]
    assert done["source"] == str(REAL_SMALL)
    # No dataset given: named after the file.
    assert done["dataset"] == "gulf_of_mexico_2020-11-17_fixed_cur_small"
    assert done["counts"]["frames"] == 1 and done["counts"]["hazards"] > 0
    assert done["dataset"] in dataset_labels(server.url)


def test_a_bad_upload_fails_with_its_reason_and_changes_no_graph(
    live, empty_db_url, tmp_path, ingested_kg
):
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    server = live(
        store_url=f"oxigraph:{copy}",
        database_url=empty_db_url,
        ingest_upload_dir=str(tmp_path / "uploads"),
    )
    labels, quads = dataset_labels(server.url), quad_count(server.url)
    assert labels == ["small"] and quads > 0
    notes = tmp_path / "notes.nc"
    notes.write_text("these are not ocean currents\n")
    # Into the data set that exists: a failure must leave it exactly as it was.
    r = upload(server.url, notes, dataset="small")
    assert r.status_code == 202, r.text
    done, _ = wait_for(server.url, r.json()["id"])
    assert done["status"] == "failed" and done["counts"] is None and done["run_id"] is None
    reason = done["error"]
    assert "notes.nc" in reason and "netcdf" in reason.lower()
    assert "\n" not in reason and "Traceback" not in reason
    # Users are told about their file, not where it waited on the server.
    assert "uploads" not in reason
    assert done["finished_at"] is not None
    assert dataset_labels(server.url) == labels and quad_count(server.url) == quads
    assert uploads_of(tmp_path) == []


def test_uploads_over_the_cap_are_413_and_leave_nothing(service, tmp_path, small_synth):
    cap = 100 * 1024
    server = service(ingest_max_upload_mb=cap / 1024**2)
    # Declared far too large: refused before a byte is written.
    message = assert_error(upload(server.url, small_synth), 413, "payload_too_large")
    assert "0.0976562 MiB" in message and "WAITR_INGEST_MAX_UPLOAD_MB" in message
    # One byte over, inside the form's slack: refused while streaming.
    over = tmp_path / "over.nc"
    over.write_bytes(small_synth.read_bytes()[: cap + 1])
    assert_error(upload(server.url, over), 413, "payload_too_large")
    assert uploads_of(tmp_path) == []
    assert httpx.get(server.url + "/v1/ingest").json() == []
    # Exactly the cap is accepted (and, being a truncated file, fails in its job).
    exact = tmp_path / "exact.nc"
    exact.write_bytes(small_synth.read_bytes()[:cap])
    r = upload(server.url, exact)
    assert r.status_code == 202, r.text
    done, _ = wait_for(server.url, r.json()["id"])
    assert done["status"] == "failed" and "exact.nc" in done["error"]
    assert uploads_of(tmp_path) == []


def test_malformed_requests_are_refused_before_any_job(service, tmp_path, small_synth):
    server = service()
    url = server.url + "/v1/ingest"
    no_file = httpx.post(url, files={"dataset": (None, "x")})
    assert "the form has no file" in assert_error(no_file, 422, "invalid_request")
    # A path or URL in a form: any web page can post a form, so sources come as JSON only.
    with small_synth.open("rb") as f:
        both = httpx.post(url, files={"file": ("a.nc", f)}, data={"source": str(REAL_SMALL)})
    assert "as JSON" in assert_error(both, 422, "invalid_request")
    by_form = httpx.post(url, files={"source": (None, str(REAL_SMALL))})
    assert "as JSON" in assert_error(by_form, 422, "invalid_request")
    # A body cut off before its closing boundary (a dataset field would be lost).
    cut = (
        b'--xyz\r\nContent-Disposition: form-data; name="file"; filename="a.nc"\r\n\r\n'
        + small_synth.read_bytes()[:1000]
        + b'\r\n--xyz\r\nContent-Disposition: form-data; name="dataset"\r\n\r\nprod'
    )
    cut_off = httpx.post(
        url, content=cut, headers={"content-type": "multipart/form-data; boundary=xyz"}
    )
    assert "closing boundary" in assert_error(cut_off, 400, "bad_request")
    subset = httpx.post(url, json={"source": "a.nc", "lat_range": [30, 20]})
    assert "lat" in assert_error(subset, 422, "invalid_request")
    when_bad = httpx.post(url, json={"source": "a.nc", "start": "yesterday"})
    assert "start" in assert_error(when_bad, 422, "invalid_request")
    control = httpx.post(url, json={"source": "a.nc\u0000"})
    assert "control characters" in assert_error(control, 422, "invalid_request")
    bad_name = upload(server.url, small_synth, dataset="no spaces")
    assert "invalid dataset name" in assert_error(bad_name, 422, "invalid_request")
    bad_name = httpx.post(url, json={"source": str(REAL_SMALL), "dataset": "a/b"})
    assert "invalid dataset name" in assert_error(bad_name, 422, "invalid_request")
    unknown_field = upload(server.url, small_synth, colour="red")
    assert "colour" in assert_error(unknown_field, 422, "invalid_request")
    assert "source" in assert_error(httpx.post(url, json={}), 422, "validation_error")
    extra = httpx.post(url, json={"source": "a.nc", "overwrite": True})
    assert "overwrite" in assert_error(extra, 422, "validation_error")
    variable = httpx.post(url, json={"source": "a.nc", "event_variable": "x; drop"})
    assert "event_variable" in assert_error(variable, 422, "validation_error")
    broken = httpx.post(url, content=b"{not json", headers={"content-type": "application/json"})
    assert_error(broken, 422, "validation_error")
    blank = httpx.post(url, json={"source": "   "})
    assert "empty" in assert_error(blank, 422, "invalid_request")
    text = httpx.post(url, content=b"/data/x.nc", headers={"content-type": "text/plain"})
    assert "text/plain" in assert_error(text, 415, "unsupported_media_type")
    no_boundary = httpx.post(url, content=b"--x", headers={"content-type": "multipart/form-data"})
    assert_error(no_boundary, 400, "bad_request")
    assert httpx.get(url).json() == []
    assert uploads_of(tmp_path) == []


def test_sources_outside_the_allowed_roots_and_urls_are_refused(service, tmp_path, small_synth):
    allowed = tmp_path / "sources"
    allowed.mkdir()
    shutil.copy(small_synth, allowed / "small.nc")
    server = service(ingest_source_roots=str(allowed), ingest_allow_urls=False)
    url = server.url + "/v1/ingest"
    for source in (
        str(small_synth),  # a real file, outside the roots
        str(allowed / ".." / small_synth.name),
        "/etc/passwd",
    ):
        r = httpx.post(url, json={"source": source})
        assert "WAITR_INGEST_SOURCE_ROOTS" in assert_error(r, 422, "invalid_request"), source
    for source in ("https://example.org/x.nc", "dap2+http://example.org/dodsC/x", "HTTP://a/b"):
        r = httpx.post(url, json={"source": source})
        assert "WAITR_INGEST_ALLOW_URLS" in assert_error(r, 422, "invalid_request"), source
    assert httpx.get(url).json() == []
    # Under the root it is ingested; uploads are never restricted by the roots.
    job = httpx.post(url, json={"source": str(allowed / "small.nc"), "dataset": "kept"})
    assert job.status_code == 202, job.text
    assert wait_for(server.url, job.json()["id"])[0]["status"] == "succeeded"


def test_an_unknown_job_is_404(service):
    server = service()
    r = httpx.get(server.url + "/v1/ingest/no-such-job")
    assert "no-such-job" in assert_error(r, 404, "not_found")


def test_jobs_run_one_at_a_time_in_order_and_list_newest_first(service, hycom_dir):
    server = service()
    url = server.url + "/v1/ingest"
    sources = [str(REAL_SMALL), "/nowhere/missing.nc", str(REAL_SMALL)]
    ids = [
        httpx.post(url, json={"source": s, "dataset": f"d{i}"}).json()["id"]
        for i, s in enumerate(sources)
    ]
    jobs = [wait_for(server.url, i)[0] for i in ids]
    assert [j["status"] for j in jobs] == ["succeeded", "failed", "succeeded"]
    assert "not found" in jobs[1]["error"]
    finished = [when(j["finished_at"]) for j in jobs]
    assert finished == sorted(finished)
    listed = httpx.get(url).json()
    assert [j["id"] for j in listed] == ids[::-1]
    assert listed[0] == jobs[2]
    assert [j["id"] for j in httpx.get(url, params={"limit": 2}).json()] == ids[:0:-1]
    assert_error(httpx.get(url, params={"limit": 0}), 422, "validation_error")


def _insert_job(sessions, *, status: str, heartbeat_age_s: float) -> str:
    """A job as an earlier (or another) process left it, its heartbeat that old."""
    then = utcnow() - timedelta(seconds=heartbeat_age_s)
    with sessions() as session:
        job = create_job(session=session, source="/data/gulf.nc", dataset="gulf", now=then)
        if status != "queued":
            update_job(session=session, job_id=job.id, status=status, progress=0.4, now=then)
    return job.id


def test_a_restart_fails_the_jobs_of_dead_processes_only(service, empty_db_url, tmp_path):
    upgrade(empty_db_url)
    engine = make_engine(empty_db_url)
    sessions = session_factory(engine)
    dead_running = _insert_job(sessions, status="running", heartbeat_age_s=3600)
    dead_queued = _insert_job(sessions, status="queued", heartbeat_age_s=3600)
    succeeded = _insert_job(sessions, status="succeeded", heartbeat_age_s=3600)
    # Another replica's job: its worker beat a moment ago.
    alive = _insert_job(sessions, status="running", heartbeat_age_s=0)
    engine.dispose()
    for job_id in (dead_running, alive):
        (tmp_path / "uploads" / job_id).mkdir(parents=True)
        (tmp_path / "uploads" / job_id / "gulf.nc").write_bytes(b"CDF")

    server = service()
    jobs = {
        i: httpx.get(f"{server.url}/v1/ingest/{i}").json()
        for i in (dead_running, dead_queued, succeeded, alive)
    }
    for job_id in (dead_running, dead_queued):
        assert jobs[job_id]["status"] == "failed"
        assert jobs[job_id]["error"].startswith("interrupted:")
        assert jobs[job_id]["finished_at"] is not None
    assert jobs[succeeded]["status"] == "succeeded" and jobs[succeeded]["error"] is None
    assert jobs[alive]["status"] == "running" and jobs[alive]["error"] is None
    # The dead job's upload is cleared; the live one's is left to its replica.
    assert uploads_of(tmp_path) == [alive]


@pytest.mark.slow
def test_a_job_whose_heartbeat_stops_is_failed_while_the_service_runs(service, small_synth):
    server = service(ingest_stale_after_s=1.0)
    url = server.url + "/v1/ingest"
    # Started after the server, so the start-up sweep cannot have seen it.
    engine = make_engine(server.app.state.settings.database_url)
    silent = _insert_job(session_factory(engine), status="running", heartbeat_age_s=0)
    engine.dispose()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        job = httpx.get(f"{url}/{silent}").json()
        if job["status"] != "running":
            break
        time.sleep(0.1)
    assert job["status"] == "failed" and job["error"].startswith("interrupted:")
    # This process's own jobs keep beating: one running and two queued behind it, the last
    # for longer than the second after which a silent job counts as dead, are not failed.
    sources = [
        {"source": str(small_synth)},
        {"source": str(REAL_SMALL)},
        {"source": str(small_synth), "dataset": "again"},
    ]
    queued = [httpx.post(url, json=source).json()["id"] for source in sources]
    for job_id in queued:
        done, _ = wait_for(server.url, job_id)
        assert (done["status"], done["error"]) == ("succeeded", None)
    assert when(done["finished_at"]) - when(done["created_at"]) > timedelta(seconds=1)


def test_shutdown_finishes_the_running_job_and_fails_the_queued_ones(
    tmp_path, empty_db_url, small_synth, hycom_dir
):
    settings = make_settings(
        tmp_path, database_url=empty_db_url, ingest_upload_dir=str(tmp_path / "uploads")
    )
    with running(settings, "embedded") as server:
        url = server.url + "/v1/ingest"
        first = httpx.post(url, json={"source": str(small_synth)}).json()["id"]
        queued = upload(server.url, REAL_SMALL).json()["id"]
        worker = server.app.state.ingest
        # Shut down while the first job still runs (it takes seconds).
    assert not worker.alive
    engine = make_engine(empty_db_url)
    with session_factory(engine)() as session:
        rows = {j.id: j for j in session.scalars(select(IngestJob))}
    engine.dispose()
    assert rows[first].status == "succeeded"
    assert rows[queued].status == "failed" and rows[queued].error.startswith("interrupted:")
    assert uploads_of(tmp_path) == []


def test_the_openapi_schema_documents_ingest(service):
    schema = httpx.get(service().url + "/openapi.json").json()
    post = schema["paths"]["/v1/ingest"]["post"]
    assert set(post["requestBody"]["content"]) == {"multipart/form-data", "application/json"}
    form = post["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert form["properties"]["file"]["format"] == "binary"
    job_ref = "#/components/schemas/IngestJobOut"
    error_ref = "#/components/schemas/ErrorOut"
    assert post["responses"]["202"]["content"]["application/json"]["schema"]["$ref"] == job_ref
    for code in ("400", "413", "415", "422"):
        assert post["responses"][code]["content"]["application/json"]["schema"]["$ref"] == (
            error_ref
        )
    get = schema["paths"]["/v1/ingest/{job_id}"]["get"]
    assert get["responses"]["200"]["content"]["application/json"]["schema"]["$ref"] == job_ref
    assert get["responses"]["404"]["content"]["application/json"]["schema"]["$ref"] == error_ref
    listing = schema["paths"]["/v1/ingest"]["get"]["responses"]["200"]["content"]
    assert listing["application/json"]["schema"]["items"]["$ref"] == job_ref
    job = schema["components"]["schemas"]["IngestJobOut"]["properties"]
    assert {"id", "status", "progress", "counts", "error", "finished_at"} <= set(job)
