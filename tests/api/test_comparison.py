"""GET /v1/comparison: the paper's protocol on the stored data set, on a live server."""

import shutil
import time

import httpx
import pytest

from app.config import Settings
from app.evaluation import evaluate_source
from tests.api.test_features import assert_error
from tests.conftest import make_settings
from tests.harness import running

# What must agree, planner by planner, with `waitr evaluate` on the same source.
SAME = (
    "ecr",
    "ecr_other",
    "covered",
    "total",
    "covered_other",
    "total_other",
    "per_frame",
    "per_frame_other",
    "hazard_exposure",
    "distance_km",
    "paths",
)
# ... and for the whole report.
SAME_TOP = (
    "target",
    "other_target",
    "frames",
    "nodes",
    "waypoints",
    "total",
    "total_other",
    "total_all",
    "total_per_frame",
    "total_per_frame_other",
)
# The optimum of the small data set takes a few seconds; its solver stops at 20 s.
OPTIMUM_DEADLINE_S = 180
# Small: the optimum of 2 agents is solved in a few seconds.
SMALL = {"dataset": "small", "agents": 2, "horizon": 3}


@pytest.fixture(scope="module")
def server(ingested_kg, tmp_path_factory):
    """One live server over a copy of the store holding the small synthetic data set."""
    folder = tmp_path_factory.mktemp("comparison")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder), "embedded") as live:
        yield live
    # The app's shutdown ended the optimum's worker.
    assert not live.app.state.comparisons.optima.alive


def _compare(server, **params) -> httpx.Response:
    return httpx.get(server.url + "/v1/comparison", params=params, timeout=300)


def _without_optimum(body: dict) -> dict:
    """The planners' report: what stays cached while the optimum is solved."""
    planners = {
        label: {k: v for k, v in entry.items() if k != "ratio_to_optimum"}
        for label, entry in body["planners"].items()
    }
    return {**{k: v for k, v in body.items() if k != "optimum"}, "planners": planners}


def _await_optimum(server, params: dict) -> tuple[dict, list[float]]:
    """The comparison once its optimum is known, and how long each answer took meanwhile."""
    deadline = time.monotonic() + OPTIMUM_DEADLINE_S
    waits = []
    while True:
        started = time.monotonic()
        r = _compare(server, **params)
        waits.append(time.monotonic() - started)
        assert r.status_code == 200, r.text
        body = r.json()
        if body["optimum"]["status"] != "pending":
            return body, waits
        assert time.monotonic() < deadline, "the optimum did not arrive in time"
        time.sleep(0.25)


def test_the_numbers_agree_with_waitr_evaluate(server, small_synth):
    started = time.perf_counter()
    r = _compare(server, dataset="small")
    first_s = time.perf_counter() - started
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/json")
    body = r.json()
    assert body["dataset"] == "small" and body["agents"] == 3 and body["horizon"] == 6
    assert body["kg_version"] == httpx.get(server.url + "/readyz").json()["kg_version"]
    assert list(body["planners"]) == ["waitr", "greedy"]
    # The first answer for these parameters does not wait for the optimum.
    assert body["optimum"] == {"status": "pending"}
    assert all(p["ratio_to_optimum"] is None for p in body["planners"].values())
    # The same protocol on the same source, ingested afresh the way `waitr evaluate` does.
    expected = evaluate_source(small_synth, planners="waitr,greedy", settings=Settings())
    for key in SAME_TOP:
        assert body[key] == expected[key], key
    assert body["target"] == "waypoints" and body["other_target"] == "all"
    assert [[s["lat"], s["lon"]] for s in body["starts"]] == [
        [a["lat"], a["lon"]] for a in expected["agents"]
    ]
    for label in ("waitr", "greedy"):
        for key in SAME:
            assert body["planners"][label][key] == expected["planners"][label][key], (label, key)
    waitr, greedy = body["planners"]["waitr"], body["planners"]["greedy"]
    assert waitr["total"] > 0 and waitr["ecr"] >= greedy["ecr"]

    # The same question again: the cached planners' report, the same to the byte.
    started = time.perf_counter()
    again = _compare(server, dataset="small")
    second_s = time.perf_counter() - started
    assert again.status_code == 200
    assert _without_optimum(again.json()) == _without_optimum(body)
    print(f"comparison: first {first_s:.2f} s, cached {second_s:.3f} s")


@pytest.mark.slow
@pytest.mark.parametrize("target", ["waypoints", "all"])
def test_the_optimum_arrives_later_and_bounds_the_planners(server, target):
    params = {**SMALL, "target": target}
    first = _compare(server, **params)
    assert first.status_code == 200, first.text
    assert first.json()["optimum"] == {"status": "pending"}
    body, waits = _await_optimum(server, params)
    # While it was solved, every answer came at once (the planners' report is cached).
    assert max(waits) < 5, waits
    optimum = body["optimum"]
    assert optimum["status"] in ("optimal", "time_limit"), optimum
    assert optimum["gap"] is not None and optimum["gap"] >= 0
    assert optimum["bound"] >= optimum["covered"] > 0
    assert optimum["total"] == body["total"] and optimum["solver_seconds"] > 0
    assert optimum["ecr"] == pytest.approx(optimum["covered"] / optimum["total"], abs=1e-6)
    assert body["target"] == target
    for label in ("waitr", "greedy"):
        planner = body["planners"][label]
        assert planner["ratio_to_optimum"] == pytest.approx(
            planner["covered"] / optimum["covered"], abs=1e-6
        )
        if optimum["status"] == "optimal":
            assert optimum["gap"] <= 1e-6
            assert planner["ratio_to_optimum"] <= 1 + 1e-9, (label, planner["covered"], optimum)
    # Another horizon: a new planners' report, the same optimum (it plans the whole episode).
    other = _compare(server, **{**params, "horizon": 2}).json()
    assert other["horizon"] == 2 and other["optimum"] == optimum


def test_the_target_set_names_the_events_counted(server):
    near = _compare(server, **SMALL, target="waypoints").json()
    every = _compare(server, **SMALL, target="all").json()
    assert (near["target"], near["other_target"]) == ("waypoints", "all")
    assert (every["target"], every["other_target"]) == ("all", "waypoints")
    # On this data set a few events lie beyond the radius of every top waypoint.
    assert every["total"] == every["total_all"] == near["total_other"]
    assert near["total"] == every["total_other"] < every["total"]
    for body in (near, every):
        assert sum(body["total_per_frame"]) == body["total"]
        for planner in body["planners"].values():
            assert planner["total"] == body["total"]
            assert planner["total_other"] == body["total_other"]
            assert sum(planner["per_frame"]) == planner["covered"] <= planner["total"]


def test_the_schema_names_the_target_sets(server):
    schema = httpx.get(server.url + "/openapi.json").json()
    parameters = schema["paths"]["/v1/comparison"]["get"]["parameters"]
    target = next(p for p in parameters if p["name"] == "target")
    assert target["in"] == "query" and target["schema"]["default"] == "waypoints"
    assert target["schema"]["enum"] == ["waypoints", "all"]


def test_other_parameters_are_other_comparisons(server):
    params = {"dataset": "small", "agents": 2, "horizon": 3, "planners": "greedy-reachable"}
    body = _compare(server, **params).json()
    assert body["agents"] == 2 and len(body["starts"]) == 2 and body["horizon"] == 3
    assert list(body["planners"]) == ["greedy-reachable"]
    assert all(
        len(p) == body["frames"] for p in body["planners"]["greedy-reachable"]["paths"].values()
    )


@pytest.mark.parametrize(
    ("params", "status", "code", "field"),
    [
        ({"planners": "oracle"}, 422, "invalid_request", "planners"),
        ({"planners": "waitr,nope"}, 422, "invalid_request", "planners"),
        ({"planners": ","}, 422, "invalid_request", "planners"),
        ({"agents": 11}, 422, "validation_error", "agents"),
        ({"agents": 0}, 422, "validation_error", "agents"),
        ({"horizon": 49}, 422, "invalid_request", "horizon"),
        ({"target": "nope"}, 422, "invalid_request", "target"),
        ({"target": ""}, 422, "invalid_request", "target"),
        ({"target": "x" * 21}, 422, "validation_error", "target"),
        ({"dataset": "no such"}, 422, "invalid_request", None),
        ({"dataset": "nope"}, 404, "not_found", None),
    ],
)
def test_bad_requests_are_refused_naming_the_field(server, params, status, code, field):
    r = httpx.get(server.url + "/v1/comparison", params=params, timeout=60)
    error = assert_error(r, status, code)
    if field is not None:
        details = error["details"]
        fields = [d["field"] for d in details] if isinstance(details, list) else [details["field"]]
        assert field in fields


def test_an_empty_store_has_nothing_to_compare(tmp_path):
    with running(make_settings(tmp_path, store_url="memory:"), "embedded") as live:
        assert_error(httpx.get(live.url + "/v1/comparison"), 409, "no_data")
