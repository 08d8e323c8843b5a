"""WAITR never plans less than the greedy baselines, and every planner pursues one target set."""

import dataclasses

import numpy as np
import pytest

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner.coverage import belief_coverage, target_mask, truth_coverage
from app.planner.greedy import (
    greedy_paths,
    plan_greedy,
    plan_greedy_reachable,
    reachable_rule,
    waypoint_rule,
)
from app.planner.metrics import evaluate
from app.planner.models import Problem
from app.planner.oracle import plan_oracle
from app.planner.waitr import plan_waitr, team_count
from tests.planner.helpers import at_km, line_problem, random_graph_problem


def _random(seed: int, *, predictor: str = "forecast", recovery: bool = False) -> Problem:
    problem = random_graph_problem(
        seed,
        int(np.random.default_rng(seed).integers(1, 4)),
        n=9,
        span=0.5,
        edge_p=0.35,
        n_blocked=2,
        sparse_hazards=True,
        recovery=recovery,
        beta=True,
    )
    rng = np.random.default_rng(1000 + seed)
    # Two earlier frames of random events: blend's climatology (the others ignore them).
    history = [rng.uniform(0, 0.5, size=(int(rng.integers(3, 9)), 2)) for _ in range(2)]
    # Half the problems value only the events near two of the nodes (target "waypoints").
    targets = None
    if seed % 2:
        targets = np.array([(n.lat, n.lon) for n in rng.choice(problem.nodes, 2, replace=False)])
    return dataclasses.replace(
        problem,
        predictor=predictor,
        targets=targets,
        target_radius_km=float(rng.uniform(5, 25)),
        history=history,
    )


def _paths(result) -> dict[int, list[int]]:
    return dict(enumerate(p.nodes for p in result.agents))


@pytest.mark.parametrize("predictor", ["forecast", "persistence", "ted", "blend", "station"])
@pytest.mark.parametrize("seed", range(60))
def test_the_team_covers_at_least_the_greedy_rollouts(seed, predictor):
    problem = _random(seed, predictor=predictor, recovery=seed % 3 == 0)
    try:
        waitr = plan_waitr(problem)
    except (NoFeasiblePlanError, InvalidRequestError):
        return  # no legal plan (boxed in, or a recovery point out of reach)
    cov = belief_coverage(problem)
    decay = problem.confidence_decay
    ours = team_count(cov, problem.agents, _paths(waitr), decay)
    for rule in (waypoint_rule, reachable_rule):
        try:
            rollout = greedy_paths(problem, rule, cov)
        except NoFeasiblePlanError:
            continue
        theirs = team_count(cov, problem.agents, dict(enumerate(rollout)), decay)
        assert ours >= theirs - 1e-9, rule.__name__


@pytest.mark.parametrize("seed", range(60))
def test_with_the_forecast_never_below_either_greedy_on_the_true_target_events(seed):
    # The forecast believes the true events (worth c0^k each), so the greedy rollouts on the
    # beliefs are the greedies themselves, and team_count counts true target events.
    problem = _random(seed)
    try:
        waitr = plan_waitr(problem)
    except NoFeasiblePlanError:
        return
    truth = truth_coverage(problem, targeted=True)
    ours = team_count(truth, problem.agents, _paths(waitr))
    for planner in (plan_greedy, plan_greedy_reachable):
        try:
            theirs = team_count(truth, problem.agents, _paths(planner(problem)))
        except NoFeasiblePlanError:
            continue  # a greedy boxed in by the reservations has no plan to beat
        assert ours >= theirs, planner.__name__


def test_where_the_dynamic_programme_covers_less_a_greedy_plan_is_taken():
    # WAITR's objective is discounted and pays for distance and hazard, so its own plan can
    # cover fewer events than a greedy one: then the guard takes the greedy plan, and the
    # count is the best rollout's. The random problems must hold such cases, or this test
    # proves nothing.
    replaced = 0
    for seed in range(60):
        problem = _random(seed)
        try:
            bare = plan_waitr(problem, guard=False)
            guarded = plan_waitr(problem)
        except NoFeasiblePlanError:
            continue
        cov = belief_coverage(problem)
        rollouts = []
        for rule in (waypoint_rule, reachable_rule):
            try:
                rollout = dict(enumerate(greedy_paths(problem, rule, cov)))
            except NoFeasiblePlanError:
                continue
            rollouts.append(team_count(cov, problem.agents, rollout, problem.confidence_decay))
        own = team_count(cov, problem.agents, _paths(bare), problem.confidence_decay)
        if rollouts and max(rollouts) > own + 1e-9:
            replaced += 1
            chosen = team_count(cov, problem.agents, _paths(guarded), problem.confidence_decay)
            assert chosen == pytest.approx(max(rollouts))
        else:
            assert guarded == bare
    assert replaced >= 3


def test_target_waypoints_values_only_the_events_near_them():
    # Nodes 0..4 on a line 10 km apart, radius 4 km. Frames 0 and 1: one event at node 1, two
    # at node 3 (in frame 0 too, so that the greedies, which move on the present, see them).
    # With every event the agent at 2 goes to 3; with node 1 the only target, to 1.
    events = [[10.0, 30.0, 30.0], [10.0, 30.0, 30.0]]
    every = line_problem(5, [2], events)
    near_one = dataclasses.replace(every, targets=np.array([at_km(10.0)]), target_radius_km=4.0)
    for planner in (plan_waitr, plan_greedy_reachable, plan_oracle):
        assert planner(every).agents[0].nodes == [2, 3], planner.__name__
        assert planner(near_one).agents[0].nodes == [2, 1], planner.__name__
    assert list(target_mask(near_one, np.array([at_km(x) for x in (10.0, 13.9, 30.0)]))) == [
        True,
        True,
        False,
    ]
    # The metrics count every event; the planners' objective only the target set.
    assert evaluate(near_one, plan_waitr(near_one)).covered == 1
    assert plan_waitr(near_one).agents[0].expected_events[1] == pytest.approx(0.9)


def test_no_target_left_means_nothing_is_worth_a_move():
    # With every event the greedy goes for node 3's two (see above); with no target, it stays.
    events = [[10.0, 30.0, 30.0], [10.0, 30.0, 30.0]]
    every = line_problem(5, [2], events)
    problem = dataclasses.replace(every, targets=np.empty((0, 2)), target_radius_km=4.0)
    assert all(v == 0 for v in plan_waitr(problem).agents[0].expected_events)
    assert plan_greedy_reachable(every).agents[0].nodes == [2, 3]
    assert plan_greedy_reachable(problem).agents[0].nodes == [2, 2]
