"""Planners over plain data (app.planner.models): WAITR, the greedy baselines and the MILP
oracle, by name, with the predictors, the metrics and the evaluation protocol.

Pure: no store, no database, no I/O; it may import the standard library, numpy, scipy,
networkx, app.errors and app.geo (tests/planner/test_imports.py).
"""

import inspect
from collections.abc import Callable

from app.errors import InvalidRequestError
from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.models import PlanResult, Problem
from app.planner.oracle import plan_oracle
from app.planner.waitr import plan_waitr

PLANNERS: dict[str, Callable[..., PlanResult]] = {
    "waitr": plan_waitr,
    "greedy": plan_greedy,
    "greedy-reachable": plan_greedy_reachable,
    "oracle": plan_oracle,
}


def run_planner(problem: Problem, name: str, **options: object) -> PlanResult:
    """Run the planner registered under name with its keyword options."""
    planner = PLANNERS.get(name) if isinstance(name, str) else None
    if planner is None:
        known = ", ".join(sorted(PLANNERS))
        raise InvalidRequestError(f"unknown planner {name!r}; known: {known}")
    try:
        inspect.signature(planner).bind(problem, **options)
    except TypeError as exc:
        raise InvalidRequestError(f"planner {name!r}: {exc}") from None
    return planner(problem, **options)
