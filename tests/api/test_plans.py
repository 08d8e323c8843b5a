"""The plan API through a live server and a real HTTP client."""

import httpx
import pytest

SPARQL_TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?w ?lat ?lon WHERE { "
    "?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?r LIMIT 6"
)


def top_waypoints(url: str) -> list[dict]:
    r = httpx.get(url + "/sparql", params={"query": SPARQL_TOP})
    assert r.status_code == 200
    return [
        {"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"]), "iri": b["w"]["value"]}
        for b in r.json()["results"]["bindings"]
    ]


def agents(positions, prefix="auv", speed=1.0):
    return [
        {"id": f"{prefix}-{i}", "position": {"lat": p["lat"], "lon": p["lon"]}, "speed_mps": speed}
        for i, p in enumerate(positions)
    ]


def held_pairs(plan: dict) -> set[tuple[str, str]]:
    return {(r["waypoint"], r["start"]) for r in plan["reservations"] if r["status"] == "held"}


def test_plan_lifecycle(served):
    url = served.url
    tops = top_waypoints(url)
    body = {"agents": agents(tops[:3]), "planner": "waitr", "horizon": 4}
    r = httpx.post(url + "/v1/plans", json=body, timeout=120)
    assert r.status_code == 201, r.text
    plan = r.json()
    assert r.headers["location"] == f"/v1/plans/{plan['id']}"
    assert plan["planner"] == "waitr" and plan["dataset"] == "small" and plan["status"] == "active"
    assert plan["horizon"] == 4 and len(plan["agents"]) == 3
    for agent in plan["agents"]:
        assert len(agent["steps"]) == 5
        assert [s["frame"] for s in agent["steps"]] == list(range(5))
        assert agent["expected_events"] == pytest.approx(
            sum(s["expected_events"] for s in agent["steps"]), abs=1e-3
        )
        for step in agent["steps"]:
            assert step["waypoint"].startswith("https://w3id.org/waitr/id/")
            assert -90 <= step["lat"] <= 90 and step["hazard_exposure"] >= 0
    # Every step of every agent is held, and no two agents hold a node in one frame.
    assert len(plan["reservations"]) == 15
    assert len(held_pairs(plan)) == 15
    assert sum(a["expected_events"] for a in plan["agents"]) > 0

    got = httpx.get(url + f"/v1/plans/{plan['id']}").json()
    assert got["agents"] == plan["agents"] and got["reservations"] == plan["reservations"]

    listed = httpx.get(url + "/v1/reservations", params={"agent_id": "auv-0", "active": True})
    assert listed.status_code == 200 and len(listed.json()) == 5

    assert httpx.delete(url + f"/v1/plans/{plan['id']}").status_code == 204
    after = httpx.get(url + f"/v1/plans/{plan['id']}").json()
    assert after["status"] == "released"
    assert {r["status"] for r in after["reservations"]} == {"released"}
    assert httpx.get(url + "/v1/reservations", params={"active": True}).json() == []
    assert httpx.get(url + "/v1/plans/no-such-plan").status_code == 404


def test_a_second_plan_never_gets_a_held_waypoint(served):
    url = served.url
    tops = top_waypoints(url)
    first = httpx.post(
        url + "/v1/plans", json={"agents": agents(tops[:3]), "horizon": 4}, timeout=120
    ).json()
    # Other agents start on the very same spots, over the same frames.
    second = httpx.post(
        url + "/v1/plans",
        json={"agents": agents(tops[:3], prefix="other"), "horizon": 4},
        timeout=120,
    )
    assert second.status_code == 201, second.text
    second = second.json()
    assert held_pairs(first).isdisjoint(held_pairs(second))
    # Its belief discounts what the first plan already covers.
    assert sum(a["expected_events"] for a in second["agents"]) < sum(
        a["expected_events"] for a in first["agents"]
    )
    # Once the first plan is released, its waypoints are free again.
    httpx.delete(url + f"/v1/plans/{first['id']}")
    third = httpx.post(
        url + "/v1/plans", json={"agents": agents(tops[:3], prefix="third"), "horizon": 4}
    ).json()
    assert held_pairs(third) & held_pairs(first)


def test_greedy_and_greedy_reachable_plans(served):
    tops = top_waypoints(served.url)
    for planner in ("greedy", "greedy-reachable"):
        r = httpx.post(
            served.url + "/v1/plans",
            json={"agents": agents(tops[:2], prefix=planner), "planner": planner, "reserve": False},
            timeout=120,
        )
        assert r.status_code == 201, r.text
        assert r.json()["planner"] == planner and r.json()["reservations"] == []


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: b["agents"][0].update(speed_mps=0), "agents.0.speed_mps"),
        (lambda b: b["agents"][0].update(speed_mps=-1), "agents.0.speed_mps"),
        (lambda b: b["agents"][0]["position"].update(lat=91), "agents.0.position.lat"),
        (lambda b: b["agents"][0]["position"].update(lon=-181), "agents.0.position.lon"),
        (lambda b: b["agents"].append(dict(b["agents"][0])), "agents"),
        (lambda b: b.update(planner="astar"), "planner"),
        (lambda b: b.update(horizon=0), "horizon"),
        (lambda b: b.update(agents=[]), "agents"),
    ],
)
def test_invalid_requests_get_422_naming_the_field(served, change, field):
    body = {"agents": agents([{"lat": 25.0, "lon": -87.0}])}
    change(body)
    r = httpx.post(served.url + "/v1/plans", json=body)
    assert r.status_code == 422
    error = r.json()["error"]
    assert error["code"] == "validation_error"
    assert field in [d["field"] for d in error["details"]]
    assert field in error["message"]


def test_a_position_on_land_is_refused(served):
    body = {"agents": agents([{"lat": 30.5, "lon": -86.0}])}  # inland Florida panhandle
    r = httpx.post(served.url + "/v1/plans", json=body)
    assert r.status_code == 422
    assert "agents[0].position" in r.json()["error"]["message"]


def test_planning_without_data_is_a_409(live):
    server = live()
    body = {"agents": agents([{"lat": 25.0, "lon": -87.0}])}
    r = httpx.post(server.url + "/v1/plans", json=body)
    assert r.status_code == 409
    assert r.json()["error"]["code"] == "no_data"
    assert "ingest" in r.json()["error"]["message"]


def test_health_and_readiness(served):
    assert httpx.get(served.url + "/healthz").json() == {"status": "ok"}
    ready = httpx.get(served.url + "/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
