"""GET /v1/comparison: the paper's protocol on the stored data set, on a live server."""

import shutil
import time

import httpx
import pytest

from app.config import Settings
from app.evaluation import evaluate_source
from tests.api.test_features import assert_error
from tests.conftest import make_settings, running

# What must agree, planner by planner, with `waitr evaluate` on the same source.
SAME = (
    "ecr",
    "ecr_all",
    "covered",
    "total",
    "covered_all",
    "total_all",
    "per_frame",
    "per_frame_all",
    "hazard_exposure",
    "distance_km",
    "paths",
)


@pytest.fixture(scope="module")
def server(ingested_kg, tmp_path_factory):
    """One live server over a copy of the store holding the small synthetic data set."""
    folder = tmp_path_factory.mktemp("comparison")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder), "embedded") as live:
        yield live


def test_the_numbers_agree_with_waitr_evaluate(server, small_synth):
    started = time.perf_counter()
    r = httpx.get(server.url + "/v1/comparison", params={"dataset": "small"}, timeout=300)
    first_s = time.perf_counter() - started
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/json")
    body = r.json()
    assert body["dataset"] == "small" and body["agents"] == 3 and body["horizon"] == 6
    assert body["kg_version"] == httpx.get(server.url + "/readyz").json()["kg_version"]
    assert list(body["planners"]) == ["waitr", "greedy"]
    # The same protocol on the same source, ingested afresh the way `waitr evaluate` does.
    expected = evaluate_source(small_synth, planners="waitr,greedy", settings=Settings())
    for key in ("frames", "nodes", "waypoints", "total", "total_all", "total_per_frame"):
        assert body[key] == expected[key], key
    assert [[s["lat"], s["lon"]] for s in body["starts"]] == [
        [a["lat"], a["lon"]] for a in expected["agents"]
    ]
    for label in ("waitr", "greedy"):
        for key in SAME:
            assert body["planners"][label][key] == expected["planners"][label][key], (label, key)
    waitr, greedy = body["planners"]["waitr"], body["planners"]["greedy"]
    assert waitr["total"] > 0 and waitr["ecr"] >= greedy["ecr"]

    # The same question again: the cached body, the same to the byte.
    started = time.perf_counter()
    again = httpx.get(server.url + "/v1/comparison", params={"dataset": "small"}, timeout=300)
    second_s = time.perf_counter() - started
    assert again.status_code == 200 and again.content == r.content
    print(f"comparison: first {first_s:.2f} s, cached {second_s:.3f} s")


def test_other_parameters_are_other_comparisons(server):
    params = {"dataset": "small", "agents": 2, "horizon": 3, "planners": "greedy-reachable"}
    body = httpx.get(server.url + "/v1/comparison", params=params, timeout=300).json()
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
