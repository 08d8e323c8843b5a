"""`waitr evaluate` as a user runs it: the real 44-step extract and a small synthetic file."""

import json

import pytest

from tests.conftest import REAL_SERIES, run_waitr

pytestmark = pytest.mark.process

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PLANNER_KEYS = {
    "ecr",
    "ecr_other",
    "covered",
    "total",
    "covered_other",
    "total_other",
    "per_frame",
    "hazard_exposure",
    "distance_km",
    "seconds",
    "ratio_to_oracle",
}


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    """6 daily steps over a 2.5 x 3 degree box of the eastern Gulf (about 135 nodes)."""
    from app.ingest.synth import write_synthetic

    path = tmp_path_factory.mktemp("evaluate") / "tiny.nc"
    return write_synthetic(
        path,
        seed=2,
        frames=6,
        hours_per_frame=24.0,
        lat_range=(24.0, 26.5),
        lon_range=(-88.0, -85.0),
    )


def evaluate_json(*args) -> dict:
    result = run_waitr("evaluate", *args, "--json")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def check_invariants(report: dict, frames: int) -> None:
    """The JSON shape of issue 3 and what must hold between its numbers."""
    assert report["frames"] == frames
    assert set(report["coverage_topk"]) >= {"1"}
    planners = report["planners"]
    oracle = planners["oracle"]
    assert oracle["gap"] == 0 and oracle["status"] == "optimal"
    assert oracle["objective"] == oracle["covered"]
    for name, p in planners.items():
        assert PLANNER_KEYS <= set(p), name
        assert len(p["per_frame"]) == frames and len(p["per_frame_other"]) == frames
        assert sum(p["per_frame"]) == p["covered"]
        assert sum(p["per_frame_other"]) == p["covered_other"]
        assert p["total"] == report["total"] == sum(report["total_per_frame"])
        assert p["total_other"] == report["total_all"] == sum(report["total_per_frame_other"])
        assert p["covered"] <= oracle["covered"], name
        assert p["ratio_to_oracle"] <= 1 + 1e-9, name
        assert p["ecr"] == pytest.approx(p["covered"] / p["total"], abs=1e-6)
        assert p["ecr_other"] == pytest.approx(p["covered_other"] / p["total_other"], abs=1e-6)
        assert p["hazard_exposure"] >= 0 and p["distance_km"] >= 0 and p["seconds"] >= 0
        assert all(len(path) == frames for path in p["paths"].values())
    # Frame 0 is the first time step: nothing has changed yet, so it has no events.
    assert report["total_per_frame_other"][0] == 0


def test_real_extract(hycom_dir):
    report = evaluate_json(
        REAL_SERIES,
        "--planners",
        "waitr,waitr@persistence,greedy,greedy-reachable,oracle",
        "--frame-hours",
        "native",
    )
    check_invariants(report, 44)
    assert report["target"] == "waypoints" and report["other_target"] == "all"
    assert report["event_variable"] == "current_speed"
    assert report["frame_hours"] == pytest.approx(5.0, abs=0.1)
    assert len(report["agents"]) == 3 and report["horizon"] == 6
    # A 2 x 2 degree box: fewer than 20 waypoints cover every event, so the denominators agree.
    assert report["waypoints"] < 20 and report["total"] == report["total_all"] > 0
    # Table 2 from the graph agrees with the ingest's own (k = 1, 5, 10 and K).
    for k, pct in report["coverage_topk"].items():
        if k in report["ingest_coverage_topk"]:
            assert pct == pytest.approx(report["ingest_coverage_topk"][k], abs=0.01)
    assert report["planners"]["greedy"]["predictor"] is None
    assert report["planners"]["waitr@persistence"]["predictor"] == "persistence"


@pytest.mark.slow
def test_real_extract_resampled_to_10_hour_frames(hycom_dir):
    report = evaluate_json(REAL_SERIES, "--planners", "waitr,oracle", "--frame-hours", "10")
    check_invariants(report, 22)
    assert report["frame_hours"] == pytest.approx(10.0, abs=0.1)


@pytest.mark.slow
def test_synthetic_tables_and_plots(tmp_path, tiny_synth):
    plots = tmp_path / "plots"
    result = run_waitr(
        "evaluate",
        tiny_synth,
        "--planners",
        "waitr,greedy,oracle",
        "--waypoints",
        "3",
        "--plot",
        plots,
    )
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "Top-k waypoints cover (Table 2)" in out and "top 1" in out
    assert "Covered events per frame (Table 3)" in out
    for row in ("total", "ECR", "all events", "ECR (all)", "hazard", "to optimum"):
        assert row in out
    assert "optimal, gap 0" in out
    pngs = sorted(p.name for p in plots.iterdir())
    assert pngs == ["ecr.png"] + [f"frame_{k:03d}.png" for k in range(6)]
    for name in pngs:
        data = (plots / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 2000


def test_synthetic_json_with_few_waypoints(tiny_synth):
    # Two waypoints: their events are a part of all events, so the two ECRs differ, and the
    # oracle (maximising the top-K events) still bounds every planner on the headline ECR.
    report = evaluate_json(
        tiny_synth,
        "--planners",
        "waitr,waitr@ted,greedy,oracle",
        "--waypoints",
        "2",
        "--agents",
        "2",
        "--horizon",
        "3",
        "--predictor",
        "persistence",
    )
    check_invariants(report, 6)
    assert report["waypoints"] == 2 and len(report["agents"]) == 2
    assert 0 < report["total"] < report["total_all"]
    assert set(report["coverage_topk"]) == {"1", "2"}
    assert report["planners"]["waitr"]["predictor"] == "persistence"
    assert report["planners"]["waitr@ted"]["predictor"] == "ted"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--planners", "waitr,dijkstra"], "known: greedy, greedy-reachable, oracle, waitr"),
        (["--predictor", "crystal-ball"], "unknown predictor"),
        (["--agents", "0"], "agents must be"),
        (["--horizon", "0"], "horizon must be"),
        (["--gamma", "2"], "gamma must be"),
        (["--frame-hours", "-1"], "frame_hours must be"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(hycom_dir, args, message):
    result = run_waitr("evaluate", REAL_SERIES, *args)
    assert result.returncode == 2
    assert message in result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("waitr evaluate: ")


def test_missing_source_and_too_many_agents(tmp_path, hycom_dir):
    result = run_waitr("evaluate", tmp_path / "missing.nc")
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    result = run_waitr("evaluate", REAL_SERIES, "--agents", "30", "--planners", "greedy")
    assert result.returncode == 2 and "waypoints" in result.stderr
