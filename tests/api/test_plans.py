"""The plan API through a live server and a real HTTP client."""

from datetime import datetime, timedelta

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
        # An agent that would never move (the floor is 0.05 m/s).
        (lambda b: b["agents"][0].update(speed_mps=1e-300), "agents.0.speed_mps"),
        (lambda b: b["agents"][0].update(speed_mps=0.049), "agents.0.speed_mps"),
        (lambda b: b["agents"][0]["position"].update(lat=91), "agents.0.position.lat"),
        (lambda b: b["agents"][0]["position"].update(lon=-181), "agents.0.position.lon"),
        (lambda b: b["agents"].append(dict(b["agents"][0])), "agents"),
        (lambda b: b.update(planner="astar"), "planner"),
        (lambda b: b.update(horizon=0), "horizon"),
        (lambda b: b.update(agents=[]), "agents"),
        (lambda b: b.update(target="everything"), "target"),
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


def test_positions_outside_the_data_sets_grid_are_refused(served):
    # Land inside a grid is refused as land (tests/api/test_water.py); the small data set
    # is all sea.
    tops = top_waypoints(served.url)
    bounds = "its grid covers latitudes 22.98 to 28.02 and longitudes -90.02 to -83.98"
    for position in ({"lat": 27.5, "lon": -82.3}, {"lat": 21.0, "lon": -93.0}):  # Tampa, sea
        r = httpx.post(served.url + "/v1/plans", json={"agents": agents([tops[0], position])})
        assert r.status_code == 422
        where = f"agents[1].position ({position['lat']}, {position['lon']})"
        message = f"{where} of agent auv-1 is outside the data set: {bounds}"
        assert r.json()["error"]["message"] == message


def test_the_start_position_snaps_to_a_node_nearby(served):
    tops = top_waypoints(served.url)
    nudged = {"lat": tops[0]["lat"] + 0.05, "lon": tops[0]["lon"]}
    plan = httpx.post(
        served.url + "/v1/plans", json={"agents": agents([nudged]), "reserve": False}
    ).json()
    first = plan["agents"][0]
    assert first["steps"][0]["waypoint"] == tops[0]["iri"]
    assert 5.0 < first["start_offset_km"] < 6.0  # 0.05 degree of latitude


def test_holds_last_until_their_frame_is_over_unless_a_ttl_is_given(served):
    tops = top_waypoints(served.url)
    body = {"agents": agents(tops[:1]), "horizon": 3}
    plan = httpx.post(served.url + "/v1/plans", json=body, timeout=60)
    for r in plan.json()["reservations"]:
        # The synthetic frames lie in 2024: the service's one-day lease is the later bound.
        assert r["expires_at"] > r["end"]
    leased = httpx.post(
        served.url + "/v1/plans",
        json={"agents": agents(tops[1:2], prefix="lease"), "reservation_ttl_s": 60},
        timeout=60,
    ).json()
    created = datetime.fromisoformat(leased["created_at"])
    for r in leased["reservations"]:
        assert datetime.fromisoformat(r["expires_at"]) - created == timedelta(seconds=60)


def test_start_must_carry_a_zone_and_lie_within_the_data(served):
    body = {"agents": agents([{"lat": 25.0, "lon": -87.0}]), "start": "2024-01-02T00:00:00"}
    r = httpx.post(served.url + "/v1/plans", json=body)
    assert r.status_code == 422 and "time zone" in r.json()["error"]["message"]
    body["start"] = "2031-01-01T00:00:00Z"
    r = httpx.post(served.url + "/v1/plans", json=body)
    assert r.status_code == 422 and "after the last frame" in r.json()["error"]["message"]
    # Before the data is refused the same way, not moved to the first frame.
    body["start"] = "2023-12-31T23:00:00Z"
    r = httpx.post(served.url + "/v1/plans", json=body)
    assert r.status_code == 422, r.text
    assert "before the first frame (2024-01-01T00:00:00+00:00)" in r.json()["error"]["message"]


def test_a_later_start_plans_from_that_frame(served):
    tops = top_waypoints(served.url)
    body = {"agents": agents(tops[:1]), "start": "2024-01-03T06:00:00Z", "reserve": False}
    plan = httpx.post(served.url + "/v1/plans", json=body).json()
    # Frame 2 (2024-01-03) is the one not over at that time; the data end after frame 5.
    assert plan["start"] == "2024-01-03T00:00:00Z" and plan["horizon"] == 3
    assert [s["frame"] for s in plan["agents"][0]["steps"]] == [2, 3, 4, 5]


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


def test_a_data_set_of_one_time_step_cannot_be_planned_on(live, tmp_path, hycom_dir):
    from tests.conftest import REAL_SMALL, run_waitr

    store = tmp_path / "single-kg"
    done = run_waitr("ingest", REAL_SMALL, env={"WAITR_STORE_URL": f"oxigraph:{store}"})
    assert done.returncode == 0, done.stderr
    server = live(store_url=f"oxigraph:{store}")
    body = {"agents": agents([{"lat": 22.0, "lon": -96.5}])}
    r = httpx.post(server.url + "/v1/plans", json=body)
    assert r.status_code == 409
    assert "single time step" in r.json()["error"]["message"]


def test_the_pathlet_cache_serves_repeated_requests(served):
    tops = top_waypoints(served.url)
    body = {"agents": agents(tops[:2]), "reserve": False}
    first = httpx.post(served.url + "/v1/plans", json=body).json()
    second = httpx.post(served.url + "/v1/plans", json=body).json()
    assert first["agents"] == second["agents"]
    cache = served.app.state.planning.inputs.cache
    assert (cache.misses, cache.hits) == (1, 1)


def test_every_planner_and_predictor_is_selectable(served):
    tops = top_waypoints(served.url)
    for planner in ("waitr", "greedy", "greedy-reachable", "oracle"):
        for predictor in ("forecast", "persistence", "ted", "blend", "station", "oracle"):
            body = {
                "agents": agents(tops[:2], prefix=f"{planner}-{predictor}"),
                "planner": planner,
                "predictor": predictor,
                "horizon": 3,
                "start": "2024-01-02T00:00:00Z",
                "reserve": False,
            }
            r = httpx.post(served.url + "/v1/plans", json=body, timeout=120)
            assert r.status_code == 201, (planner, predictor, r.text)
            plan = r.json()
            assert plan["planner"] == planner and plan["predictor"] == predictor
            steps = [s for a in plan["agents"] for s in a["steps"]]
            assert all(isinstance(s["significant"], bool) for s in steps)
            if planner == "oracle":
                assert plan["solver"]["status"] == "optimal" and plan["solver"]["gap"] == 0
            else:
                assert plan["solver"] is None


def test_the_target_set_is_chosen_and_echoed(served):
    tops = top_waypoints(served.url)
    expected = {}
    for target in ("waypoints", "all"):
        body = {
            "agents": agents(tops[:2], prefix=f"target-{target}"),
            "target": target,
            "horizon": 3,
            "start": "2024-01-02T00:00:00Z",
            "reserve": False,
        }
        r = httpx.post(served.url + "/v1/plans", json=body, timeout=120)
        assert r.status_code == 201, r.text
        plan = r.json()
        assert plan["target"] == target
        again = httpx.get(f"{served.url}/v1/plans/{plan['id']}", timeout=30).json()
        assert again["target"] == target
        expected[target] = sum(a["expected_events"] for a in plan["agents"])
    # The waypoints' events are a subset of all events: never believed worth more.
    assert expected["waypoints"] <= expected["all"] + 1e-6


def test_recovery_and_endurance(served):
    tops = top_waypoints(served.url)
    start = {"lat": tops[0]["lat"], "lon": tops[0]["lon"]}
    home = {"lat": start["lat"] + 0.5, "lon": start["lon"]}  # 56 km north: within a day's reach
    body = {
        "agents": [
            {
                "id": "homing",
                "position": start,
                "speed_mps": 1.0,
                "recovery": home,
                "endurance_h": 72,
            }
        ],
        "horizon": 4,
        "reserve": False,
    }
    r = httpx.post(served.url + "/v1/plans", json=body, timeout=120)
    assert r.status_code == 201, r.text
    steps = r.json()["agents"][0]["steps"]
    # 72 h of 24 h frames: at the recovery node by frame 3 (k = 3), and staying there.
    assert steps[3]["waypoint"] == steps[4]["waypoint"]
    assert abs(steps[3]["lat"] - home["lat"]) < 0.2 and abs(steps[3]["lon"] - home["lon"]) < 0.2
    assert steps[4]["distance_km"] == 0.0


def test_an_unreachable_recovery_point_is_a_422_naming_the_agent(served):
    tops = top_waypoints(served.url)
    start, home = tops[0], tops[-1]
    body = {
        "agents": [
            {
                "id": "slowpoke",
                "position": {"lat": start["lat"], "lon": start["lon"]},
                "speed_mps": 0.05,
                "recovery": {"lat": home["lat"], "lon": home["lon"]},
            }
        ],
        "horizon": 2,
        "reserve": False,
    }
    r = httpx.post(served.url + "/v1/plans", json=body, timeout=120)
    assert r.status_code == 422, r.text
    message = r.json()["error"]["message"]
    assert "slowpoke" in message and "recovery" in message


def test_a_horizon_beyond_the_data_is_a_422(served):
    tops = top_waypoints(served.url)
    r = httpx.post(
        served.url + "/v1/plans", json={"agents": agents(tops[:1]), "horizon": 9, "reserve": False}
    )
    assert r.status_code == 422 and "beyond the data" in r.json()["error"]["message"]


def test_replan_over_http(served):
    url = served.url
    body = {"agents": agents(top_waypoints(url)[:2]), "horizon": 3}
    first = httpx.post(url + "/v1/plans", json=body, timeout=120).json()
    assert first["stale"] is False and first["stale_steps"] == []
    r = httpx.post(url + f"/v1/plans/{first['id']}/replan", timeout=120)
    assert r.status_code == 201, r.text
    second = r.json()
    assert r.headers["location"] == f"/v1/plans/{second['id']}"
    assert second["replaces"] == first["id"] and second["id"] != first["id"]
    # Nothing changed in the graph, so the same request gives the same steps.
    assert [a["steps"] for a in second["agents"]] == [a["steps"] for a in first["agents"]]
    assert httpx.get(url + f"/v1/plans/{first['id']}").json()["status"] == "released"
    again = httpx.post(url + f"/v1/plans/{first['id']}/replan")
    assert again.status_code == 422 and "only an active plan" in again.json()["error"]["message"]
    missing = httpx.post(url + "/v1/plans/no-such-plan/replan")
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"
