"""While a long write holds the store (a replacing ingest's commit, a heavy update), plans are
still made and released, and the database is never held waiting for the store."""

import threading
import time

import httpx
import pytest

from app.holds import repository as rsv
from tests.api.test_plans import agents, top_waypoints

PLAN_GRAPH_STATUS = """
PREFIX waitr: <https://w3id.org/waitr/ont#>
SELECT ?status WHERE {
  GRAPH <https://w3id.org/waitr/graph/plan/%s> { ?r a waitr:Reservation ; waitr:status ?status }
}
"""


def _graph_statuses(url: str, plan_id: str) -> set[str]:
    r = httpx.get(url + "/sparql", params={"query": PLAN_GRAPH_STATUS % plan_id})
    assert r.status_code == 200, r.text
    return {b["status"]["value"].rsplit("#", 1)[-1] for b in r.json()["results"]["bindings"]}


def _eventually(check, timeout_s: float = 30) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, "not within the time allowed"
        time.sleep(0.1)


def test_plans_are_made_and_released_while_the_store_is_held(served):
    server = served
    url = server.url
    tops = top_waypoints(url)
    store = server.app.state.store
    sessions = server.app.state.planning.sessions
    # What a replacing ingest's commit does to every other writer: the store's write lock is
    # taken, for as long as the commit takes.
    store._write_lock.acquire()
    try:
        made = httpx.post(url + "/v1/plans", json={"agents": agents(tops[:1])}, timeout=60)
        assert made.status_code == 201, made.text
        plan = made.json()
        assert plan["reservations"] and store._write_lock.locked()
        # The database is free: its holds are listed, another plan holds around them, and
        # the first is released, all while the store is still held.
        held = httpx.get(url + "/v1/reservations", params={"plan_id": plan["id"]}).json()
        assert {r["status"] for r in held} == {"held"}
        other = httpx.post(url + "/v1/plans", json={"agents": agents(tops[1:2], "b")})
        assert other.status_code == 201, other.text
        assert httpx.delete(f"{url}/v1/plans/{plan['id']}").status_code == 204
        with sessions() as session:
            # Each plan's graph is behind its rows until the store is free again.
            behind = rsv.plans_behind_their_graphs(session=session)
        assert {plan["id"], other.json()["id"]} <= set(behind)
    finally:
        store._write_lock.release()
    # Once the store is free the copies are written, the release included.
    _eventually(lambda: _graph_statuses(url, plan["id"]) == {"released"})
    _eventually(lambda: _graph_statuses(url, other.json()["id"]) == {"held"})

    def caught_up() -> bool:
        with sessions() as session:
            return rsv.plans_behind_their_graphs(session=session) == []

    _eventually(caught_up)


def test_copies_of_one_plan_racing_end_at_its_latest_revision(served):
    server = served
    url = server.url
    planning = server.app.state.planning
    tops = top_waypoints(url)
    plan = httpx.post(url + "/v1/plans", json={"agents": agents(tops[:1])}).json()
    # A copy of the held plan, slowed until after its release has been copied: the older
    # revision is written last, and must not be what stays.
    original = planning.graphs.read_plan
    read, release_copied = threading.Event(), threading.Event()

    def slow_read(plan_id, now=None):
        found = original(plan_id, now)
        read.set()
        release_copied.wait(30)
        return found

    planning.graphs.read_plan = slow_read
    stale = threading.Thread(target=planning.graphs.copy_now, args=(plan["id"],))
    stale.start()
    assert read.wait(30)
    planning.graphs.read_plan = original
    assert httpx.delete(f"{url}/v1/plans/{plan['id']}").status_code == 204
    _eventually(lambda: _graph_statuses(url, plan["id"]) == {"released"})
    release_copied.set()
    stale.join(30)
    # The stale copy wrote "held" over "released"; its mark says so, and the sweep mends it.
    assert _graph_statuses(url, plan["id"]) == {"held"}
    assert planning.sync_plan_graphs() >= 1
    assert _graph_statuses(url, plan["id"]) == {"released"}
    with planning.sessions() as session:
        assert plan["id"] not in rsv.plans_behind_their_graphs(session=session)


@pytest.mark.slow
def test_writes_asked_for_while_the_store_is_held_are_503_after_their_wait(
    live, ingested_copy, empty_db_url
):
    server = live(store_url=ingested_copy, database_url=empty_db_url, store_lock_wait_s=1.0)
    url, store = server.url, server.app.state.store
    note = "<urn:a> <urn:b> <urn:c> ."
    turtle = {"content-type": "text/turtle"}
    before = store.version()
    store._write_lock.acquire()
    try:
        answers = [
            httpx.put(url + "/graph-store?graph=urn:g:busy", content=note, headers=turtle),
            httpx.post(url + "/graph-store?graph=urn:g:busy", content=note, headers=turtle),
            httpx.delete(url + "/graph-store?default"),
            httpx.post(url + "/sparql", data={"update": "DROP ALL"}),
        ]
        for r in answers:
            assert r.status_code == 503, r.text
            assert r.json()["error"]["code"] == "busy" and int(r.headers["retry-after"]) > 0
    finally:
        store._write_lock.release()
    assert store.version() == before and not store.graph_exists("urn:g:busy")
    put = httpx.put(url + "/graph-store?graph=urn:g:busy", content=note, headers=turtle)
    assert put.status_code == 201, put.text
