"""The analyst engine on both kinds of embedded store: worker processes over snapshots."""

import asyncio
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.errors import BusyError, QueryError, QueryTimeoutError, StoreError, TooManyRowsError
from app.kg.analyst import LocalAnalyst, QueryJob
from app.kg.store import EmbeddedStore

INSERT = (
    "INSERT DATA { GRAPH <urn:g> { "
    + " ".join(f"<urn:s:{i}> <urn:p> {i} ." for i in range(50))
    + " } }"
)
# Every triple against every other, six times over: far more work than any deadline here.
ENDLESS = (
    "SELECT (COUNT(*) AS ?n) WHERE { " + " . ".join(f"?s{i} ?p{i} ?o{i}" for i in range(6)) + " }"
)
COUNT = "SELECT (COUNT(*) AS ?n) WHERE { ?s <urn:p> ?o }"

pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend():
    return "asyncio"


@pytest.fixture(params=["memory", "disk"])
async def analyst(request, tmp_path):
    store = EmbeddedStore(None if request.param == "memory" else str(tmp_path / "kg"))
    store.update(INSERT)
    engine = LocalAnalyst(store, workers=1, folder=str(tmp_path / "analyst"))
    yield store, engine
    await engine.close()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


async def test_queries_see_every_write(analyst):
    store, engine = analyst
    count = QueryJob(COUNT, "tsv")
    assert (await engine.run(count)).body.split() == [b"?n", b"50"]
    store.update("INSERT DATA { <urn:s:new> <urn:p> 1 }")
    assert (await engine.run(count)).body.split() == [b"?n", b"51"]


async def test_formats_limits_and_errors(analyst):
    _, engine = analyst
    rows = await engine.run(QueryJob("SELECT ?s WHERE { ?s <urn:p> ?o }", "csv", max_rows=50))
    assert rows.rows == 50 and rows.body.count(b"\r\n") == 51
    with pytest.raises(TooManyRowsError):
        await engine.run(QueryJob("SELECT ?s WHERE { ?s <urn:p> ?o }", "json", max_rows=49))
    graph = await engine.run(
        QueryJob("CONSTRUCT WHERE { ?s <urn:p> ?o }", "ntriples", form="CONSTRUCT")
    )
    assert graph.rows == 50 and graph.body.count(b"\n") == 50
    with pytest.raises(QueryError):
        await engine.run(QueryJob("SELECT ?s WHERE {", "json"))


async def test_a_deadline_kills_the_worker_and_the_next_query_gets_a_new_one(analyst):
    _, engine = analyst
    await engine.run(QueryJob(COUNT, "tsv"))
    (first,) = engine.worker_pids()
    with pytest.raises(QueryTimeoutError):
        await engine.run(QueryJob(ENDLESS, "json", timeout_s=0.3))
    assert not _alive(first) and engine.worker_pids() == []
    assert (await engine.run(QueryJob(COUNT, "tsv"))).body.split() == [b"?n", b"50"]
    assert engine.worker_pids() != [first]


async def test_queries_past_the_cap_wait_for_a_slot_until_their_deadline(analyst):
    _, engine = analyst
    slow = asyncio.create_task(engine.run(QueryJob(ENDLESS, "json", timeout_s=1.0)))
    await asyncio.sleep(0.2)
    start = time.monotonic()
    with pytest.raises(BusyError):
        await engine.run(QueryJob(COUNT, "tsv", timeout_s=0.3))
    # It waited for its deadline, not less (and the slow query still holds the slot).
    assert time.monotonic() - start >= 0.29 and not slow.done()
    # A query with time to wait gets the slot the killed worker leaves.
    waiting = engine.run(QueryJob(COUNT, "tsv", timeout_s=10))
    assert (await waiting).body.split() == [b"?n", b"50"]
    with pytest.raises(QueryTimeoutError):
        await slow


async def test_a_cancelled_request_leaves_no_worker_with_a_stale_answer(analyst):
    _, engine = analyst
    task = asyncio.create_task(engine.run(QueryJob(ENDLESS, "json", timeout_s=30)))
    await asyncio.sleep(0.3)
    (pid,) = engine.worker_pids()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert not _alive(pid)
    assert (await engine.run(QueryJob(COUNT, "tsv"))).body.split() == [b"?n", b"50"]
    assert pid not in engine.worker_pids()


async def test_closing_stops_running_queries_and_wakes_every_waiting_one(analyst):
    _, engine = analyst
    tasks = [
        asyncio.create_task(engine.run(QueryJob(ENDLESS, "json", timeout_s=30))) for _ in range(4)
    ]
    await asyncio.sleep(0.5)
    (pid,) = engine.worker_pids()
    start = time.monotonic()
    await engine.close()
    outcomes = await asyncio.gather(*tasks, return_exceptions=True)
    assert all(isinstance(o, StoreError) and "shutting down" in o.message for o in outcomes)
    assert time.monotonic() - start < 5 and not _alive(pid)
    with pytest.raises(StoreError, match="shutting down"):
        await engine.run(QueryJob(COUNT, "tsv"))


@pytest.mark.slow
async def test_a_query_cancelled_while_its_snapshot_is_made_leaves_no_stray_copy(tmp_path):
    # Big enough that its N-Quads snapshot takes a while to write.
    store = EmbeddedStore(None)
    rows = " ".join(f"<urn:s:{i}> <urn:p> {i} ." for i in range(200_000))
    store.update(f"INSERT DATA {{ GRAPH <urn:g> {{ {rows} }} }}")
    engine = LocalAnalyst(store, workers=1, folder=str(tmp_path / "analyst"))
    try:
        await engine.run(QueryJob(COUNT, "tsv"))
        store.update("INSERT DATA { <urn:s:new> <urn:p> 1 }")
        cancelled = asyncio.create_task(engine.run(QueryJob(COUNT, "tsv")))
        await asyncio.sleep(0.02)
        assert engine.snapshots.making is not None
        cancelled.cancel()
        answer = await engine.run(QueryJob(COUNT, "tsv"))
        assert answer.body.split() == [b"?n", b"200001"]
        # The cancelled query's snapshot was finished and used: one copy, the current one.
        assert [p.name for p in (tmp_path / "analyst" / "snapshots").iterdir()] == [
            Path(engine.snapshots.current[1]).name
        ]
    finally:
        await engine.close()


SERVICE = """
import asyncio, sys
from app.kg.analyst import LocalAnalyst, QueryJob
from app.kg.store import EmbeddedStore

async def main():
    store = EmbeddedStore(None)
    store.update(sys.argv[1])
    engine = LocalAnalyst(store, workers=1, folder=sys.argv[2])
    query = asyncio.create_task(engine.run(QueryJob(sys.argv[3], "json", timeout_s=600)))
    while not engine.worker_pids():
        await asyncio.sleep(0.05)
    print(engine.worker_pids()[0], flush=True)
    await query

asyncio.run(main())
"""


@pytest.mark.process
def test_a_worker_dies_with_the_service_even_mid_query(tmp_path):
    service = subprocess.Popen(
        [sys.executable, "-c", SERVICE, INSERT, str(tmp_path / "analyst"), ENDLESS],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    try:
        worker = int(service.stdout.readline())
        time.sleep(0.5)
        assert _alive(worker), "the worker should be running the endless query"
        service.kill()
        service.wait(timeout=10)
        deadline = time.monotonic() + 5
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker), "the worker outlived the service"
    finally:
        service.kill()
