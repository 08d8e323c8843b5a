"""The planner registry, predictor selection and request validation."""

import pytest

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner import PLANNERS, run_planner
from app.planner.models import Agent
from app.planner.predictors import PREDICTORS
from tests.planner.helpers import line_problem


def test_registry_names():
    assert set(PLANNERS) == {"waitr", "greedy", "greedy-reachable", "oracle"}
    assert set(PREDICTORS) == {"forecast", "persistence", "ted", "blend", "station", "oracle"}


@pytest.mark.parametrize("name", ["waitr", "greedy", "greedy-reachable"])
def test_run_planner_by_name(name):
    result = run_planner(line_problem(3, [0], [[], [10.0]]), name)
    assert result.planner == name
    assert len(result.agents[0].nodes) == 2


def test_unknown_planner_lists_the_known_ones():
    with pytest.raises(InvalidRequestError) as info:
        run_planner(line_problem(3, [0], [[]]), "dijkstra")
    assert "greedy-reachable" in info.value.message and "waitr" in info.value.message


def test_options():
    problem = line_problem(3, [0], [[], [10.0]])
    assert run_planner(problem, "waitr", iterations=2).agents[0].nodes == [0, 1]
    with pytest.raises(InvalidRequestError):
        run_planner(problem, "waitr", iterations=0)
    with pytest.raises(InvalidRequestError):
        run_planner(problem, "greedy", iterations=2)


def test_unknown_predictor():
    with pytest.raises(InvalidRequestError) as info:
        run_planner(line_problem(3, [0], [[]], predictor="crystal-ball"), "waitr")
    assert "persistence" in info.value.message


@pytest.mark.parametrize(
    "options",
    [
        {"gamma": 0.0},
        {"gamma": 1.5},
        {"lam": -1.0},
        {"confidence_decay": 2.0},
        {"blocked": {(1, 99)}},
        {"claimed": {1: {5}}},
        {"claims": [(1, 0.0, 0.0)]},
    ],
)
def test_bad_values_are_invalid_requests(options):
    with pytest.raises(InvalidRequestError):
        run_planner(line_problem(3, [0], [[], [10.0]], **options), "waitr")


def test_two_agents_on_one_start_node():
    with pytest.raises(InvalidRequestError):
        run_planner(line_problem(3, [1, 1], [[], []]), "waitr")


def test_bad_agents():
    problem = line_problem(3, [0], [[], []])
    for agent in (Agent("a", 7, 1.0), Agent("a", 0, 0.0), Agent("a", 0, 1.0, -1.0)):
        problem.agents = [agent]
        with pytest.raises(InvalidRequestError):
            run_planner(problem, "greedy")


@pytest.mark.parametrize("name", ["waitr", "greedy", "greedy-reachable"])
def test_no_feasible_plan(name):
    # A single node with no edges, reserved at k = 1: the agent cannot stay or go anywhere.
    with pytest.raises(NoFeasiblePlanError):
        run_planner(line_problem(1, [0], [[], []], blocked={(1, 0)}), name)
