"""Metrics: each true event counted once, ECR, sums, and the restricted (top-K) denominator."""

import pytest

from app.errors import InvalidRequestError
from app.planner.metrics import coverage_near, ecr_near, evaluate
from app.planner.models import AgentPlan, PlanResult
from tests.planner.helpers import line_problem


def _plan(agent_id: str, nodes: list[int], distance: list[float], exposure: list[float]):
    return AgentPlan(agent_id, nodes, [0.0] * len(nodes), exposure, distance, 0.0)


def test_each_event_counts_once():
    # Nodes 0, 10, 20 km; agents at 0 and 2 with radius 12, both see the event at 10 km.
    # Frame 0 also has events at -30 km and 50 km that nobody sees. Frame 1: the agents moved to
    # 1 and 2 (A moved 10 km with exposure 0.5); one event at 20 km, seen from both.
    problem = line_problem(3, [0, 2], [[10.0, -30.0, 50.0], [20.0]], radius_km=12.0)
    result = PlanResult(
        "hand",
        [_plan("a0", [0, 1], [0.0, 10.0], [0.0, 0.5]), _plan("a1", [2, 2], [0.0, 0.0], [0.0, 0.0])],
    )
    m = evaluate(problem, result)
    assert m.covered_per_frame == [1, 1]
    assert m.total_per_frame == [3, 1]
    assert (m.covered, m.total) == (2, 4)
    assert m.ecr == pytest.approx(0.5)
    assert m.covered_per_agent == {"a0": 2, "a1": 2}
    assert m.distance_km == pytest.approx(10.0)
    assert m.hazard_exposure == pytest.approx(0.5)
    # Near node 0 within 35 km: frame 0's 10 and -30 km events (50 km is too far), and frame 1's
    # 20 km event: 3 events, 2 covered.
    assert coverage_near(problem, result, [0], 35.0) == (2, 3)
    assert ecr_near(problem, result, [0], 35.0) == pytest.approx(2 / 3)
    assert ecr_near(problem, result, [], 35.0) == 0.0


def test_no_events_gives_zero_ecr_and_mismatched_results_are_rejected():
    problem = line_problem(2, [0], [[], []])
    result = PlanResult("hand", [_plan("a0", [0, 0], [0.0, 0.0], [0.0, 0.0])])
    assert evaluate(problem, result).ecr == 0.0
    with pytest.raises(InvalidRequestError):
        evaluate(problem, PlanResult("hand", [_plan("zz", [0, 0], [0, 0], [0, 0])]))
    with pytest.raises(InvalidRequestError):
        evaluate(problem, PlanResult("hand", [_plan("a0", [0], [0], [0])]))
