"""The ted predictor (persistence plus the recent trend) on hand-computed lines."""

import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.planner import run_planner
from app.planner.coverage import belief_coverage
from app.planner.models import Agent
from app.planner.predictors import PREDICTORS, persistence, ted, trend_factors
from app.planner.waitr import plan_waitr
from tests.planner.helpers import events_at, line_problem

# Line 0..4 (10 km apart), radius 4 km: each node sees only the events on it, and the clusters
# (20 km apart) see only themselves. Frame 0: 2 events at node 0, 1 at node 2, 3 at node 4.
# The frame before: 1 at node 0 (rising), 3 at node 2 (falling), 3 at node 4 (flat).
FRAME_0 = [0.0, 0.0, 20.0, 40.0, 40.0, 40.0]
BEFORE = [0.0, 20.0, 20.0, 20.0, 40.0, 40.0, 40.0]


def _problem(previous=BEFORE, predictor="ted", radius_km=4.0):
    previous_events = None if previous is None else events_at(previous)
    return line_problem(
        5,
        [2],
        [FRAME_0, [], []],
        radius_km=radius_km,
        predictor=predictor,
        previous_events=previous_events,
    )


def test_registered():
    assert PREDICTORS["ted"] is ted


def test_event_weights_by_hand():
    # g(e) = (rho_0 - rho_prev) / rho_0: node 0's events (2 - 1) / 2 = 0.5, node 2's
    # (1 - 3) / 1 = -2, node 4's 0. Weight c0^k * max(0, 1 + k g), c0 = 0.9.
    beliefs = ted(_problem())
    assert [b.is_truth for b in beliefs] == [True, False, False]
    for b in beliefs:
        assert np.array_equal(b.events, events_at(FRAME_0))
    assert beliefs[0].confidence == pytest.approx([1, 1, 1, 1, 1, 1])
    assert beliefs[1].confidence == pytest.approx(0.9 * np.array([1.5, 1.5, 0, 1, 1, 1]))
    assert beliefs[2].confidence == pytest.approx(0.81 * np.array([2, 2, 0, 1, 1, 1]))


def test_node_rewards_follow_the_trend_formula():
    # Each node sees its cluster whole, so its reward is exactly
    # c0^k * max(0, rho_0 + k * (rho_0 - rho_prev)): node 0 (2, 1), node 2 (1, 3), node 4 (3, 3).
    cov = belief_coverage(_problem())
    rho_0, rho_prev = np.array([2, 0, 1, 0, 3]), np.array([1, 0, 3, 0, 3])
    for k in range(3):
        expected = 0.9**k * np.maximum(0, rho_0 + k * (rho_0 - rho_prev))
        assert cov.node_values(k, 4.0) == pytest.approx(expected), k
    assert cov.node_values(2, 4.0) == pytest.approx([3.24, 0, 0, 0, 2.43])


def test_ted_heads_for_the_rising_node_where_persistence_goes_for_the_biggest():
    # Agent at 2, T = 2, gamma 0.9, lam 0.01; frame 0 counts the 1 event at node 2 (truth).
    # k = 2 at node 0 or node 4 (two hops); k = 1 on node 1 or 3 sees nothing.
    # persistence: node 4 1 + 0.81 * 3 * 0.81 - 0.01 * 10 * 1.9 = 2.7783 beats node 0
    #   (1 + 0.81 * 1.62 - 0.19 = 2.1222) and staying (1 + 0.81 + 0.6561 = 2.4661).
    # ted: node 0 1 + 0.81 * 3.24 - 0.19 = 3.4344 beats node 4 (2.7783); staying is worth 1
    #   (node 2's falling event is clipped to 0 from k = 1).
    pers = plan_waitr(_problem(predictor="persistence")).agents[0]
    assert pers.nodes == [2, 3, 4]
    assert pers.score == pytest.approx(2.7783)
    trend = run_planner(_problem(), "waitr").agents[0]
    assert trend.nodes == [2, 1, 0]
    assert trend.score == pytest.approx(3.4344)
    assert trend.expected_events == pytest.approx([1.0, 0.0, 3.24])


def test_without_a_previous_frame_ted_is_persistence():
    problem = _problem(previous=None)
    for a, b in zip(ted(problem), persistence(problem), strict=True):
        assert np.array_equal(a.events, b.events)
        assert np.array_equal(a.confidence, b.confidence)
        assert a.is_truth == b.is_truth
    assert (
        plan_waitr(problem).agents[0].nodes
        == plan_waitr(_problem(previous=None, predictor="persistence")).agents[0].nodes
    )


def test_an_empty_previous_frame_is_a_rise_from_nothing():
    # rho_prev = 0 everywhere: g = 1 and every event is believed to grow as 1 + k.
    assert trend_factors(_problem(previous=[]), 2) == pytest.approx([3] * 6)


def test_the_largest_radius_measures_the_densities():
    # Agents of 4 and 25 km: densities within 25 km. Events at 0: rho_0 = 3 (0, 0, 20),
    # rho_prev = 4 (0, 20 x3): g = -1/3. At 20: 6 and 7: g = -1/6. At 40: 4 and 6: g = -1/2.
    problem = _problem()
    problem.agents = [Agent("a0", 2, 1.0, 4.0), Agent("a1", 0, 1.0, 25.0)]
    factors = trend_factors(problem, 1)
    assert factors == pytest.approx([2 / 3, 2 / 3, 5 / 6, 0.5, 0.5, 0.5])


def test_bad_previous_events_are_invalid_requests():
    problem = _problem()
    problem.previous_events = np.array([1.0, 2.0, 3.0])
    with pytest.raises(InvalidRequestError):
        plan_waitr(problem)
    problem.previous_events = np.array([[np.nan, 0.0]])
    with pytest.raises(InvalidRequestError):
        plan_waitr(problem)
