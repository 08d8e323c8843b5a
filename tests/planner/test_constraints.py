"""Every planner's answer obeys the movement rules and the reservations, on random lattices."""

import pytest

from app.errors import NoFeasiblePlanError
from app.planner import PLANNERS
from app.planner.movement import entry, reach_table
from tests.planner.helpers import lattice_problem


@pytest.mark.parametrize("name", sorted(PLANNERS))
@pytest.mark.parametrize("seed", range(8))
def test_plans_are_legal(name, seed):
    problem = lattice_problem(seed, n_agents=4, n_blocked=6)
    try:
        result = PLANNERS[name](problem)
    except NoFeasiblePlanError:
        return
    horizon = len(problem.frames) - 1
    assert [p.agent_id for p in result.agents] == [a.id for a in problem.agents]
    for agent, plan in zip(problem.agents, result.agents, strict=True):
        assert plan.nodes[0] == agent.start
        assert len(plan.nodes) == len(plan.expected_events) == horizon + 1
        assert plan.distance_km[0] == plan.hazard_exposure[0] == 0.0
        for k in range(horizon):
            table = reach_table(problem, k, agent.speed_mps)
            e = entry(table, plan.nodes[k], plan.nodes[k + 1])
            assert e >= 0, "a move beyond the frame's reach"
            assert plan.distance_km[k + 1] == pytest.approx(table.distance_km[e])
        for k in range(1, horizon + 1):
            assert (k, plan.nodes[k]) not in problem.blocked
    for k in range(horizon + 1):
        at_k = [p.nodes[k] for p in result.agents]
        assert len(set(at_k)) == len(at_k), f"two agents share a node at frame {k}"
