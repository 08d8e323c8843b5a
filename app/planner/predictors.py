"""What WAITR believes about each frame's events: one Belief per frame k = 0..T.

A predictor is a function Problem -> list[Belief], registered in PREDICTORS under the name that
Problem.predictor selects. Predictors that need more history (e.g. "ted", which needs the frame
before k = 0) take it from the Problem like the others, so adding one is one function and one entry.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.errors import InvalidRequestError
from app.planner.models import Problem


@dataclass(frozen=True)
class Belief:
    """The events believed to happen in one frame, each with a confidence in [0, 1].

    is_truth says the events are exactly that frame's true events in order, so that the indices
    of Problem.claimed[k] refer to them.
    """

    events: np.ndarray  # (m, 2) lat, lon
    confidence: np.ndarray  # (m,)
    is_truth: bool


def _events(problem: Problem, k: int) -> np.ndarray:
    return np.asarray(problem.frames[k].events, dtype=float).reshape(-1, 2)


def forecast(problem: Problem) -> list[Belief]:
    """Frame k's own events (the data set's forecast), with confidence c0^k."""
    c0 = problem.confidence_decay
    beliefs = []
    for k in range(len(problem.frames)):
        events = _events(problem, k)
        beliefs.append(Belief(events, np.full(len(events), c0**k), is_truth=True))
    return beliefs


def persistence(problem: Problem) -> list[Belief]:
    """Frame 0's events believed to persist in every frame, with confidence c0^k."""
    c0 = problem.confidence_decay
    events = _events(problem, 0)
    return [
        Belief(events, np.full(len(events), c0**k), is_truth=(k == 0))
        for k in range(len(problem.frames))
    ]


def oracle(problem: Problem) -> list[Belief]:
    """The true events of every frame with confidence 1 (for upper bounds only)."""
    return [
        Belief(events, np.ones(len(events)), is_truth=True)
        for events in (_events(problem, k) for k in range(len(problem.frames)))
    ]


PREDICTORS: dict[str, Callable[[Problem], list[Belief]]] = {
    "forecast": forecast,
    "persistence": persistence,
    "oracle": oracle,
    # "ted" (persistence plus the recent trend) comes with issue 3.
}


def predict(problem: Problem) -> list[Belief]:
    """The beliefs of the predictor that Problem.predictor names."""
    try:
        predictor = PREDICTORS[problem.predictor]
    except (KeyError, TypeError):
        known = ", ".join(sorted(PREDICTORS))
        raise InvalidRequestError(
            f"unknown predictor {problem.predictor!r}; known: {known}"
        ) from None
    return predictor(problem)
