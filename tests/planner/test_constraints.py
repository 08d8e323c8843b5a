"""Every planner's answer obeys the movement rules and the reservations, on random lattices."""

import pytest

from app.errors import NoFeasiblePlanError
from app.planner import PLANNERS
from tests.planner.helpers import assert_legal, lattice_problem


@pytest.mark.parametrize("name", sorted(PLANNERS))
@pytest.mark.parametrize("seed", range(8))
def test_plans_are_legal(name, seed):
    problem = lattice_problem(seed, n_agents=4, n_blocked=6)
    try:
        result = PLANNERS[name](problem)
    except NoFeasiblePlanError:
        return
    assert_legal(problem, result)
