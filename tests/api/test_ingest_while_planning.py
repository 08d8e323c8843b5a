"""A replacing ingest loads its frames without the store's write lock, holds no plan while its
commit waits for that lock, keeps its heartbeat, and switches planning to its frames at once."""

import time

import httpx
import pytest

from app.kg.store import EmbeddedStore
from tests.api.test_ingest_jobs import wait_for
from tests.api.test_plans import agents, top_waypoints
from tests.sources import noisy_continuation

FRAME_GRAPHS = """
PREFIX waitr: <https://w3id.org/waitr/ont#>
SELECT ?frame ?graph WHERE { ?d waitr:hasFrame ?frame . ?frame waitr:frameGraph ?graph }
"""


def frame_graphs(url: str) -> dict[str, str]:
    r = httpx.get(url + "/sparql", params={"query": FRAME_GRAPHS})
    assert r.status_code == 200, r.text
    rows = r.json()["results"]["bindings"]
    linked = {b["frame"]["value"]: b["graph"]["value"] for b in rows}
    assert len(linked) == len(rows), "a frame is linked to more than one graph"
    return linked


@pytest.mark.slow
def test_plans_go_on_while_a_replacing_ingest_waits_to_commit(
    live, ingested_copy, empty_db_url, small_synth, tmp_path
):
    server = live(store_url=ingested_copy, database_url=empty_db_url, ingest_stale_after_s=2.0)
    url = server.url
    store = server.app.state.store
    tops = top_waypoints(url)
    source = noisy_continuation(small_synth, tmp_path / "continued.nc")
    before = frame_graphs(url)
    first = httpx.post(url + "/v1/plans", json={"agents": agents(tops[:1])}, timeout=60)
    assert first.status_code == 201, first.text
    # Held from here on, as a long write would: the ingest's commit must wait for it.
    store._write_lock.acquire()
    try:
        job = httpx.post(url + "/v1/ingest", json={"source": str(source), "dataset": "small"})
        assert job.status_code == 202, job.text
        job_id = job.json()["id"]
        beats, statuses = set(), []
        deadline = time.monotonic() + 120
        while True:
            state = httpx.get(f"{url}/v1/ingest/{job_id}").json()
            assert state["status"] in ("queued", "running"), state
            beats.add(state["updated_at"])
            if state["progress"] >= 0.95:
                break  # every frame is built (and, on the embedded store, loaded)
            assert time.monotonic() < deadline, "the ingest did not reach its commit"
            time.sleep(0.1)
        if isinstance(store, EmbeddedStore):
            # Loaded ahead, under names of their own, without the lock.
            loaded = [g for g in store.graphs() if "/graph/frame/small/" in g]
            assert len(loaded) > len(before)
        # Plans are made and released while the commit waits, on the frames as they were.
        seen_beats = len(beats)
        for n in range(6):
            made = httpx.post(
                url + "/v1/plans", json={"agents": agents(tops[1:2], f"w{n}")}, timeout=60
            )
            statuses.append(made.status_code)
            if made.status_code == 201:
                released = httpx.delete(f"{url}/v1/plans/{made.json()['id']}")
                statuses.append(released.status_code)
            state = httpx.get(f"{url}/v1/ingest/{job_id}").json()
            beats.add(state["updated_at"])
            time.sleep(0.3)
        assert statuses and all(s < 500 for s in statuses), statuses
        assert set(statuses) == {201, 204}
        assert frame_graphs(url) == before
        assert state["status"] == "running"
        # The heartbeat went on while the commit waited (every 0.5 s here).
        assert len(beats) > seen_beats
    finally:
        store._write_lock.release()
    done, _ = wait_for(url, job_id)
    assert done["status"] == "succeeded", done["error"]
    after = frame_graphs(url)
    changed = {f for f in before if after[f] != before[f]}
    assert changed and len(after) == len(before) + 1
    # The frames it rewrote are in graphs of the run's; those it replaced are gone.
    left = set(store.graphs()) if isinstance(store, EmbeddedStore) else None
    if left is not None:
        assert not {before[f] for f in changed} & left
        assert not [g for g in left if "/graph/journal/" in g]
    again = httpx.post(url + "/v1/plans", json={"agents": agents(tops[2:3], "after")}, timeout=60)
    assert again.status_code == 201, again.text
    assert again.json()["kg_version"] != first.json()["kg_version"]
