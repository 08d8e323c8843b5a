"""Reservations over HTTP: expiry, release, filters, idempotent retries, the plan graphs."""

import shutil
import time

import httpx
import pytest
from sqlalchemy import text

from tests.api.test_plans import agents, top_waypoints

PLAN_GRAPH_STATUSES = """PREFIX waitr: <https://w3id.org/waitr/ont#>
SELECT ?status (COUNT(?r) AS ?n) WHERE {
  GRAPH <https://w3id.org/waitr/graph/plan/%s> { ?r a waitr:Reservation ; waitr:status ?status }
} GROUP BY ?status"""


@pytest.fixture
def sweeping(empty_db_url, live, ingested_kg, tmp_path):
    """A live server whose expiry sweep runs every 0.2 s, on SQLite and on PostgreSQL.

    empty_db_url first: set up first, it is torn down last, after the server has stopped.
    """
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    return live(store_url=f"oxigraph:{copy}", database_url=empty_db_url, reservation_sweep_s=0.2)


def graph_statuses(url: str, plan_id: str) -> dict[str, int]:
    """Reservation statuses in a plan's graph, as an analyst's SPARQL sees them."""
    r = httpx.get(url + "/sparql", params={"query": PLAN_GRAPH_STATUSES % plan_id})
    assert r.status_code == 200, r.text
    return {b["status"]["value"]: int(b["n"]["value"]) for b in r.json()["results"]["bindings"]}


def wait_for(check, timeout_s: float = 20.0):
    """check()'s first truthy value within timeout_s, polling."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"not true within {timeout_s} s: {check}")


def post_plan(url: str, body: dict, **headers) -> httpx.Response:
    return httpx.post(url + "/v1/plans", json=body, headers=headers, timeout=120)


def test_holds_expire_after_their_ttl_and_the_sweep_marks_them(sweeping):
    url = sweeping.url
    body = {"agents": agents(top_waypoints(url)[:2]), "horizon": 2, "reservation_ttl_s": 1}
    r = post_plan(url, body)
    assert r.status_code == 201, r.text
    plan = r.json()
    assert {x["status"] for x in plan["reservations"]} == {"held"}
    time.sleep(1.2)
    # Expired at read, whether or not the sweep has run yet.
    assert httpx.get(url + "/v1/reservations", params={"active": True}).json() == []
    expired = httpx.get(url + "/v1/reservations", params={"status": "expired"}).json()
    assert {x["id"] for x in expired} == {x["id"] for x in plan["reservations"]}
    # The sweep writes it to the plan graph too.
    wait_for(lambda: graph_statuses(url, plan["id"]) == {"expired": 6})
    # An expired hold no longer counts: the same waypoints can be planned again.
    again = post_plan(url, body)
    assert again.status_code == 201, again.text
    assert {(x["waypoint"], x["start"]) for x in again.json()["reservations"]} == {
        (x["waypoint"], x["start"]) for x in plan["reservations"]
    }


def test_delete_and_replan_release_holds_in_the_database_and_the_graph(served):
    url = served.url
    body = {"agents": agents(top_waypoints(url)[:2]), "horizon": 2}
    first = post_plan(url, body).json()
    assert graph_statuses(url, first["id"]) == {"held": 6}
    r = httpx.post(url + f"/v1/plans/{first['id']}/replan", timeout=120)
    assert r.status_code == 201, r.text
    second = r.json()
    assert graph_statuses(url, first["id"]) == {"released": 6}
    assert graph_statuses(url, second["id"]) == {"held": 6}
    held = httpx.get(url + "/v1/reservations", params={"status": "held"}).json()
    assert {x["plan_id"] for x in held} == {second["id"]}
    assert httpx.delete(url + f"/v1/plans/{second['id']}").status_code == 204
    assert graph_statuses(url, second["id"]) == {"released": 6}
    assert httpx.get(url + "/v1/reservations", params={"status": "held"}).json() == []


def test_one_reservation_can_be_released_and_read(served):
    url = served.url
    plan = post_plan(url, {"agents": agents(top_waypoints(url)[:1]), "horizon": 2}).json()
    one = plan["reservations"][1]
    got = httpx.get(url + f"/v1/reservations/{one['id']}")
    assert got.status_code == 200 and got.json() == one
    assert httpx.delete(url + f"/v1/reservations/{one['id']}").status_code == 204
    assert httpx.get(url + f"/v1/reservations/{one['id']}").json()["status"] == "released"
    # Idempotent, and the rest of the plan keeps holding.
    assert httpx.delete(url + f"/v1/reservations/{one['id']}").status_code == 204
    assert graph_statuses(url, plan["id"]) == {"held": 2, "released": 1}
    missing = httpx.delete(url + "/v1/reservations/no-such-reservation")
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"


def test_reservation_filters(served):
    url = served.url
    tops = top_waypoints(url)
    a = post_plan(url, {"agents": agents(tops[:1], prefix="a"), "horizon": 2}).json()
    b = post_plan(url, {"agents": agents(tops[1:2], prefix="b"), "horizon": 2}).json()
    httpx.delete(url + f"/v1/plans/{b['id']}")

    def ids(**params) -> set[str]:
        r = httpx.get(url + "/v1/reservations", params=params)
        assert r.status_code == 200, r.text
        return {x["id"] for x in r.json()}

    a_ids = {x["id"] for x in a["reservations"]}
    b_ids = {x["id"] for x in b["reservations"]}
    assert ids() == a_ids | b_ids
    assert ids(plan_id=a["id"]) == a_ids
    assert ids(agent_id="b-0") == b_ids
    assert ids(status="held") == a_ids and ids(status="released") == b_ids
    assert ids(status="expired") == set()
    step0 = a["reservations"][0]
    assert ids(waypoint=step0["waypoint"], plan_id=a["id"]) >= {step0["id"]}
    # Overlap with [start, end): the first frame only.
    first_frame = {
        x["id"] for x in a["reservations"] + b["reservations"] if x["start"] == step0["start"]
    }
    assert ids(start=step0["start"], end=step0["end"]) == first_frame
    assert len(ids(limit=2)) == 2
    for bad in ({"status": "lost"}, {"start": "2024-01-01T00:00:00"}, {"limit": 0}):
        r = httpx.get(url + "/v1/reservations", params=bad)
        assert r.status_code == 422, bad


def test_a_retry_with_the_idempotency_key_returns_the_first_plan(served):
    url = served.url
    body = {"agents": agents(top_waypoints(url)[:2]), "horizon": 2}
    first = post_plan(url, body, **{"Idempotency-Key": "mission-7/plan-1"})
    assert first.status_code == 201, first.text
    assert "idempotent-replayed" not in first.headers
    again = post_plan(url, body, **{"Idempotency-Key": "mission-7/plan-1"})
    assert again.status_code == 201
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json() == first.json()
    assert again.headers["location"] == first.headers["location"]
    # Nothing more is held: only the first plan's six holds exist.
    held = httpx.get(url + "/v1/reservations", params={"status": "held"}).json()
    assert {x["id"] for x in held} == {x["id"] for x in first.json()["reservations"]}
    # Still the first response after the plan is released (the status in GET is current).
    httpx.delete(url + f"/v1/plans/{first.json()['id']}")
    third = post_plan(url, body, **{"Idempotency-Key": "mission-7/plan-1"})
    assert third.json() == first.json()
    assert httpx.get(url + "/v1/reservations", params={"status": "held"}).json() == []
    # The same key with another request is refused, and a new key plans afresh.
    other = dict(body, horizon=1)
    reused = post_plan(url, other, **{"Idempotency-Key": "mission-7/plan-1"})
    assert reused.status_code == 422 and "different request" in reused.json()["error"]["message"]
    fresh = post_plan(url, other, **{"Idempotency-Key": "mission-7/plan-2"})
    assert fresh.status_code == 201 and fresh.json()["id"] != first.json()["id"]
    for bad in ("", "x" * 201, "with space"):
        r = post_plan(url, body, **{"Idempotency-Key": bad})
        assert r.status_code == 422, bad


def test_the_sweep_writes_plan_graphs_that_are_behind(sweeping):
    # As plans from before migration 0002 stand, or one whose process died before its graph
    # was written: the database does not know the graph to be current.
    url, state = sweeping.url, sweeping.app.state
    plan = post_plan(url, {"agents": agents(top_waypoints(url)[:1]), "horizon": 2}).json()
    graph = f"https://w3id.org/waitr/graph/plan/{plan['id']}"
    state.store.replace_graphs({}, drop=[graph], bump_version=False)
    with state.engine.begin() as conn:
        conn.execute(
            text("UPDATE plan SET graph_revision = NULL WHERE id = :id"), {"id": plan["id"]}
        )

    def revisions() -> tuple:
        with state.engine.connect() as conn:
            return tuple(
                conn.execute(
                    text("SELECT revision, graph_revision FROM plan WHERE id = :id"),
                    {"id": plan["id"]},
                ).one()
            )

    # The sweep writes the graph, then records it in the database: wait for both.
    wait_for(lambda: graph_statuses(url, plan["id"]) == {"held": 3} and revisions() == (1, 1))
