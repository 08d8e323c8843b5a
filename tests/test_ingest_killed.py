"""A `waitr ingest` killed with SIGKILL at any stage leaves the store openable and as it was."""

import os
import shutil
import signal
import subprocess
import time

import httpx
import pytest

from app.kg.store import EmbeddedStore
from tests.conftest import (
    read_terminal,
    recorded_jobs,
    run_waitr,
    waitr_on_a_terminal,
)
from tests.harness import WaitrServe, built_once


@pytest.fixture(scope="module")
def big_source(tmp_path_factory):
    """Two days of the full Gulf: its write takes long enough to be killed in the middle."""
    from app.ingest.synth import write_synthetic

    return write_synthetic(tmp_path_factory.mktemp("gulf") / "gulf.nc", seed=5, frames=2)


@pytest.fixture(scope="module")
def small_ingested(tmp_path_factory, small_synth):
    """A store holding the small synthetic data set, and the database recording its ingest job
    (built once; each test takes a copy)."""

    def build(folder):
        env = {
            "WAITR_STORE_URL": f"oxigraph:{folder / 'kg'}",
            "WAITR_DATABASE_URL": f"sqlite:///{folder / 'jobs.db'}",
        }
        done = run_waitr("ingest", small_synth, "--dataset", "small", env=env)
        assert done.returncode == 0, done.stderr

    return built_once(tmp_path_factory, "killed-ingest-small", build)


def copy_small(small_ingested, store, database_file) -> None:
    """The store and database of small_ingested, copied to store and database_file."""
    shutil.copytree(small_ingested / "kg", store)
    shutil.copyfile(small_ingested / "jobs.db", database_file)


def all_quads(path) -> set[tuple[str, str, str, str]]:
    """Every quad of an on-disk store once opened for writing (which undoes unfinished runs)."""
    store = EmbeddedStore(str(path))
    try:
        assert not [g for g in store.graphs() if "/graph/journal/" in g]
        return {
            (str(q.subject), str(q.predicate), str(q.object), str(q.graph_name))
            for q in store._store
        }
    finally:
        store.close()
        del store


def ingest_killed_at(stage: str, source, env: dict[str, str]) -> int:
    """Run `waitr ingest` on a terminal and SIGKILL it as soon as its bar names stage."""
    process, leader = waitr_on_a_terminal(
        "ingest", source, "--dataset", "gulf", env=env, stdout=subprocess.DEVNULL
    )
    try:
        read_terminal(leader, until=f"% {stage}".encode())
        process.send_signal(signal.SIGKILL)
        return process.wait(timeout=60)
    finally:
        os.close(leader)


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["open", "compute", "graph", "write"])
def test_a_killed_ingest_leaves_the_store_as_it_was(
    tmp_path, small_synth, small_ingested, big_source, stage
):
    store = tmp_path / "kg"
    database = f"sqlite:///{tmp_path / 'jobs.db'}"
    env = {
        "WAITR_STORE_URL": f"oxigraph:{store}",
        "WAITR_DATABASE_URL": database,
        "WAITR_INGEST_STALE_AFTER_S": "1",
    }
    copy_small(small_ingested, store, tmp_path / "jobs.db")
    before = all_quads(store)
    status = ingest_killed_at(stage, big_source, env)
    assert status == -signal.SIGKILL, f"the ingest ended (status {status}) before the kill"
    assert all_quads(store) == before
    # And the store still takes writes; that run also fails the killed run's job, whose
    # heartbeat stopped more than the 1 s the settings allow ago.
    time.sleep(1.2)
    done = run_waitr("ingest", small_synth, "--dataset", "again", env=env)
    assert done.returncode == 0, done.stderr
    assert len(all_quads(store)) > len(before)
    jobs = sorted(recorded_jobs(database), key=lambda job: job.created_at)
    assert [(job.dataset, job.status) for job in jobs] == [
        ("small", "succeeded"),
        ("gulf", "failed"),
        ("again", "succeeded"),
    ]
    assert jobs[1].error.startswith("interrupted")


@pytest.mark.slow
def test_a_service_killed_mid_ingest_keeps_its_store_and_fails_the_job(
    tmp_path, small_ingested, big_source
):
    store = tmp_path / "kg"
    env = {
        "WAITR_STORE_URL": f"oxigraph:{store}",
        "WAITR_DATABASE_URL": f"sqlite:///{tmp_path / 'waitr.db'}",
        "WAITR_INGEST_UPLOAD_DIR": str(tmp_path / "uploads"),
        "WAITR_INGEST_STALE_AFTER_S": "1",
    }
    copy_small(small_ingested, store, tmp_path / "waitr.db")
    before = all_quads(store)
    service = WaitrServe({**os.environ, **env}, tmp_path / "serve.log", timeout_s=60)
    try:
        url = service.start().url
        job = httpx.post(url + "/v1/ingest", json={"source": str(big_source)}).json()
        # Killed once the job is past its computations, in the stage that writes the graph.
        deadline = time.monotonic() + 120
        while httpx.get(url + f"/v1/ingest/{job['id']}").json()["progress"] < 0.8:
            assert time.monotonic() < deadline, "the job never reached its write stage"
            time.sleep(0.02)
        service.kill()
    finally:
        service.stop()
    assert all_quads(store) == before
    time.sleep(1.5)  # the dead job's heartbeat is now older than the 1 s the settings allow
    with service:
        seen = httpx.get(service.url + f"/v1/ingest/{job['id']}").json()
        assert seen["status"] == "failed" and seen["error"].startswith("interrupted")
