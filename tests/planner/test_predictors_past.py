"""The blend predictor (the present relaxed toward the past) and the forecast's error model."""

import dataclasses

import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.planner.predictors import BLEND_PRESENT, DRIFT_SHARE, blend, forecast, persistence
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
