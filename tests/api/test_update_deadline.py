"""A SPARQL update past its deadline is stopped and changes nothing, and planning goes on."""

import os
import threading
import time

import httpx
import pytest

from app.kg.store import EmbeddedStore
from tests.api.test_plans import agents, top_waypoints

# Every triple of the ontology against every pair of others: hours of work, matching nothing.
HEAVY = (
    "INSERT { GRAPH <urn:tmp> { ?a <urn:p> ?c } } WHERE { "
    "GRAPH <https://w3id.org/waitr/graph/tbox> { ?a ?b ?c . ?d ?e ?f . ?g ?h ?i } "
    'FILTER(STR(?a) = CONCAT(STR(?g), STR(?d), "x")) }'
)
ASK_TMP = "ASK { GRAPH <urn:tmp> { ?s ?p ?o } }"
DEADLINE_S = 3


def _rehearsals() -> list[int]:
    """Process ids of rehearsal workers still running on this machine."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"app.kg.rehearsal" in f.read():
                    found.append(int(pid))
        except OSError:
            continue
    return found


@pytest.mark.slow
def test_an_update_past_its_deadline_is_stopped_while_plans_are_answered(served):
    url = served.url
    tops = top_waypoints(url)
    # A first plan warms the planner, so the one made during the update is quick.
    warm = httpx.post(url + "/v1/plans", json={"agents": agents(tops[:1])}, timeout=60)
    assert warm.status_code == 201, warm.text
    assert httpx.delete(f"{url}/v1/plans/{warm.json()['id']}").status_code == 204
    answer: dict = {}

    def heavy() -> None:
        started = time.monotonic()
        answer["response"] = httpx.post(
            url + "/sparql", data={"update": HEAVY, "timeout": str(DEADLINE_S)}, timeout=120
        )
        answer["seconds"] = time.monotonic() - started

    worker = threading.Thread(target=heavy)
    worker.start()
    time.sleep(0.5)
    plan = httpx.post(url + "/v1/plans", json={"agents": agents(tops[1:2], "b")}, timeout=60)
    planned_during_update = worker.is_alive()
    worker.join(120)
    assert plan.status_code == 201, plan.text
    assert planned_during_update, "the plan was answered only after the update"
    response = answer["response"]
    assert response.status_code == 503, response.text
    assert response.json()["error"]["code"] == "query_timeout"
    assert DEADLINE_S <= answer["seconds"] < DEADLINE_S + 5
    asked = httpx.get(url + "/sparql", params={"query": ASK_TMP}, timeout=30)
    assert asked.json()["boolean"] is False
    if isinstance(served.app.state.store, EmbeddedStore):
        # Stopped, not left running: the worker is gone and the store's write lock is free.
        assert _rehearsals() == []
        assert not served.app.state.store._write_lock.locked()
        note = "INSERT DATA { GRAPH <urn:notes> { <urn:n> <urn:p> 1 } }"
        quick = httpx.post(url + "/sparql", data={"update": note}, timeout=30)
        assert quick.status_code == 204, quick.text
        # An update with patterns that ends in time is applied whole.
        copy = "INSERT { GRAPH <urn:copied> { ?s ?p ?o } } WHERE { GRAPH <urn:notes> { ?s ?p ?o } }"
        done = httpx.post(url + "/sparql", data={"update": copy, "timeout": "30"}, timeout=60)
        assert done.status_code == 204, done.text
        ask = "ASK { GRAPH <urn:copied> { <urn:n> <urn:p> 1 } }"
        assert httpx.get(url + "/sparql", params={"query": ask}).json()["boolean"] is True
