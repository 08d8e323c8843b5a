"""Configured limits through a live server: each refusal is a 413 or 422 with the error body."""

import shutil

import httpx
import pytest

from tests.api.test_plans import agents, top_waypoints

LIMITS = {
    "max_body_kb": 4,
    "max_agents": 2,
    "max_horizon": 3,
    "graph_store_max_upload_mb": 0.01,
    "sparql_max_query_chars": 500,
}


@pytest.fixture
def limited(live, ingested_kg, tmp_path, empty_db_url):
    """A live server over the small data set, with small limits."""
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    return live(store_url=f"oxigraph:{copy}", database_url=empty_db_url, **LIMITS)


def error(r: httpx.Response, status: int, code: str) -> str:
    assert r.status_code == status, r.text
    body = r.json()["error"]
    assert body["code"] == code
    return body["message"]


def plans(limited) -> int:
    return len({r["plan_id"] for r in httpx.get(limited.url + "/v1/reservations").json()})


def test_agents_and_horizon_over_the_limits_are_422(limited):
    url = limited.url + "/v1/plans"
    tops = top_waypoints(limited.url)
    three = {"agents": agents(tops[:3]), "planner": "greedy", "horizon": 2}
    message = error(httpx.post(url, json=three), 422, "invalid_request")
    assert "3 agents; at most 2" in message and "WAITR_MAX_AGENTS" in message
    long = {"agents": agents(tops[:1]), "planner": "greedy", "horizon": 4}
    r = httpx.post(url, json=long)
    assert "4 frames; at most 3" in error(r, 422, "invalid_request")
    assert r.json()["error"]["details"] == [{"field": "horizon", "message": "4 frames; at most 3"}]
    assert plans(limited) == 0
    # At the limits, it plans.
    fits = {"agents": agents(tops[:2]), "planner": "greedy", "horizon": 3}
    assert httpx.post(url, json=fits, timeout=120).status_code == 201
    assert plans(limited) == 1


def test_bodies_over_the_limit_are_413_declared_or_streamed(limited):
    url = limited.url + "/v1/plans"
    tops = top_waypoints(limited.url)
    body = {"agents": agents(tops[:1]), "planner": "greedy", "horizon": 2, "pad": "x" * 5000}
    message = error(httpx.post(url, json=body), 413, "payload_too_large")
    assert "4096" in message
    # Without a Content-Length (chunked), the body is cut off as it arrives.
    chunks = (b'{"agents": [], "pad": "' + b"x" * 1024 for _ in range(8))
    r = httpx.post(url, content=chunks, headers={"content-type": "application/json"})
    error(r, 413, "payload_too_large")
    assert plans(limited) == 0


def test_graph_store_uploads_have_their_own_limit(limited):
    url = limited.url + "/graph-store"
    triple = "<urn:s> <urn:p> <urn:o> .\n"
    small = triple * 200  # 5 KiB: over the 4 KiB body limit, under the 10 KiB upload limit
    r = httpx.put(
        url, params={"graph": "urn:g"}, content=small, headers={"content-type": "text/turtle"}
    )
    assert r.status_code == 201, r.text
    big = triple * 600  # 15 KiB
    r = httpx.post(
        url, params={"graph": "urn:g"}, content=big, headers={"content-type": "text/turtle"}
    )
    error(r, 413, "payload_too_large")
    # The refused upload changed nothing.
    r = httpx.get(url, params={"graph": "urn:g"}, headers={"accept": "application/n-triples"})
    assert r.text.count("\n") == 1


def test_sparql_text_over_its_limit_is_413(limited):
    url = limited.url + "/sparql"
    long = "ASK {} #" + "x" * 500
    assert "500" in error(httpx.get(url, params={"query": long}), 413, "payload_too_large")
    assert httpx.get(url, params={"query": "ASK {}"}).status_code == 200
