"""The predictors that see no future frame (blend, station) and the forecast's error model."""

import dataclasses

import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.planner.predictors import (
    BLEND_PRESENT,
    DRIFT_SHARE,
    PRIOR_SKILL,
    RING,
    STATION_FLOOR,
    STATION_SHARE,
    blend,
    forecast,
    persistence,
    station,
    waypoint_skill,
)
from app.planner.waitr import plan_waitr
from tests.planner.helpers import KM_PER_DEGREE, events_at, line_problem

# Line 0..4 (10 km apart), radius 4 km. Frame 0: 2 events at node 0. The past: node 4 has held
# 3 events in each of two frames.
FRAME_0 = [0.0, 0.0]
PAST = [events_at([40.0, 40.0, 40.0]), events_at([40.0, 40.0, 40.0])]


def _problem(history=PAST, **options):
    return line_problem(
        5, [2], [FRAME_0, [], [], [], []], predictor="blend", history=history, **options
    )


def test_without_history_blend_is_persistence():
    problem = _problem(history=[])
    for mine, theirs in zip(blend(problem), persistence(problem), strict=True):
        assert np.array_equal(mine.events, theirs.events)
        assert np.allclose(mine.confidence, theirs.confidence)


def test_worth_moves_from_the_present_to_the_climatology_by_hand():
    beliefs = blend(_problem())
    c0 = 0.9
    assert np.allclose(beliefs[0].confidence, [1.0, 1.0]) and beliefs[0].is_truth
    for k in range(1, 5):
        keep = BLEND_PRESENT**k
        worth = beliefs[k].confidence
        at_node_0 = worth[np.isclose(beliefs[k].events[:, 1], 0.0)].sum()
        at_node_4 = worth[np.isclose(beliefs[k].events[:, 1], 40.0 / KM_PER_DEGREE)].sum()
        # Present: 2 events x keep; climatology over 3 known frames: frame 0's 2 and 3 + 3.
        assert at_node_0 == pytest.approx(c0**k * (2 * keep + (1 - keep) * 2 / 3))
        assert at_node_4 == pytest.approx(c0**k * (1 - keep) * 6 / 3)
        assert worth.sum() == pytest.approx(c0**k * 2 * keep + c0**k * (1 - keep) * 8 / 3)


def test_far_ahead_the_recurring_place_wins():
    # Over a long horizon the two events at node 0 fade and node 4's recurring three draw the
    # agent (start at node 2, one hop a frame); persistence stays with node 0's.
    problem = _problem()
    assert plan_waitr(problem).agents[0].nodes[-1] == 4
    assert plan_waitr(dataclasses.replace(problem, predictor="persistence")).agents[0].nodes[
        -1
    ] in (0, 1)


def test_forecast_error_displaces_by_lead_and_keeps_the_present():
    events = [[10.0 * i for i in range(5)] * 40] * 4
    problem = line_problem(5, [2], events, forecast_error_km=30.0)
    beliefs = forecast(problem)
    truth = np.asarray(problem.frames[0].events)
    assert np.array_equal(beliefs[0].events, truth) and beliefs[0].is_truth
    for k in (1, 2, 3):
        moved = (beliefs[k].events - np.asarray(problem.frames[k].events)) * KM_PER_DEGREE
        drift = np.hypot(*moved.mean(axis=0))
        # The common drift is DRIFT_SHARE x e x k; the scatter of 200 events averages out.
        assert drift == pytest.approx(DRIFT_SHARE * 30.0 * k, rel=0.15)
        assert not beliefs[k].is_truth
    again = forecast(problem)
    assert all(np.array_equal(a.events, b.events) for a, b in zip(beliefs, again, strict=True))
    perfect = forecast(dataclasses.replace(problem, forecast_error_km=0.0))
    assert all(b.is_truth for b in perfect)


@pytest.mark.parametrize(
    "change", [{"forecast_error_km": -1.0}, {"history": [np.array([[np.nan, 0.0]])]}]
)
def test_bad_settings_are_refused(change):
    with pytest.raises(InvalidRequestError):
        plan_waitr(dataclasses.replace(_problem(), **change))


def _per_waypoint(belief) -> np.ndarray:
    # station's believed events come RING per waypoint, waypoint after waypoint.
    return belief.confidence.reshape(-1, RING).sum(axis=1)


def test_station_by_hand():
    # The known frames: node 4 held 3 events twice, then frame 0 has 2 at node 0. Of the 6
    # waypoint events of the first two known frames, 3 were still there a frame later: skill
    # 0.5. The agent stands on waypoint 2: worth max(0, 0.75 x 2) + 2 whatever the lead.
    problem = dataclasses.replace(_problem(), predictor="station")
    assert waypoint_skill(problem, np.array([(n.lat, n.lon) for n in problem.nodes]), 4.0) == 0.5
    beliefs = station(problem)
    assert beliefs[0].is_truth and np.array_equal(beliefs[0].events, problem.frames[0].events)
    for k in range(1, 5):
        expected = [0.5**k * 2, 0, STATION_SHARE * 2 + STATION_FLOOR, 0, 0]
        assert _per_waypoint(beliefs[k]) == pytest.approx(expected)
        assert not beliefs[k].is_truth


def test_station_sees_no_future_frame():
    problem = dataclasses.replace(_problem(), predictor="station")
    other = line_problem(
        5, [2], [FRAME_0, [40.0] * 9, [0.0] * 9, [], [10.0]], predictor="station", history=PAST
    )
    for mine, theirs in zip(station(problem), station(other), strict=True):
        assert np.array_equal(mine.events, theirs.events)
        assert np.array_equal(mine.confidence, theirs.confidence)
    assert plan_waitr(problem).agents[0].nodes == plan_waitr(other).agents[0].nodes


@pytest.mark.parametrize(("history", "path"), [([], [2, 2, 2, 2, 2]), (None, [2, 3, 3, 3, 3])])
def test_station_leaves_only_for_a_place_that_stays_richer(history, path):
    # 40 events at the next waypoint now. Without a past, they are believed to fade by 0.8 a
    # frame: 32, 25.6, ... against the 0.75 x 40 + 2 = 32 of staying, so the agent stays (where
    # persistence would go). When the past shows them staying (skill 1), it goes.
    recurring = [events_at([30.0] * 40)] * 2 if history is None else history
    problem = line_problem(
        5, [2], [[30.0] * 40, [], [], [], []], predictor="station", history=recurring
    )
    assert plan_waitr(problem).agents[0].nodes == path
    if not recurring:
        assert PRIOR_SKILL == 0.8
        moved = plan_waitr(dataclasses.replace(problem, predictor="persistence"))
        assert moved.agents[0].nodes[1] == 3


def test_station_without_waypoints_is_persistence():
    problem = line_problem(
        5, [2], [FRAME_0, [], []], predictor="station", kinds=["bridge"] * 5, history=PAST
    )
    for mine, theirs in zip(station(problem), persistence(problem), strict=True):
        assert np.array_equal(mine.events, theirs.events)
        assert np.allclose(mine.confidence, theirs.confidence)
