"""WAITR: per agent, exact dynamic programming over the time-expanded graph (node, k)."""

import numpy as np

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner.checks import blocked_masks, last_step, recovery_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage
from app.planner.models import Agent, PlanResult, Problem
from app.planner.movement import ReachTable, horizon_tables, require_recovery
from app.planner.objective import (
    agent_plan,
    claim_path,
    move_costs,
    sequential_plans,
    step_rewards,
)

# An agent's re-planned path must beat its current one by more than rounding noise, otherwise
# two equally good paths could swap forever.
_IMPROVEMENT_TOL = 1e-9


def best_path(
    problem: Problem,
    agent: Agent,
    cov: Coverage,
    tables: list[ReachTable],
    blocked: list[np.ndarray],
) -> tuple[float, list[int]]:
    """The path maximising S(p) for one agent, and its score; NoFeasiblePlanError if none.

    blocked[k] masks the nodes the agent may not occupy at frame k (k >= 1). The agent stays
    put after its last step K and stands on its recovery node at K if it has one (see Agent).
    """
    rewards = step_rewards(problem, agent, cov)
    gamma, horizon = problem.gamma, len(problem.frames) - 1
    last = last_step(problem, agent)
    value = gamma**horizon * rewards[horizon]
    value[blocked[horizon]] = -np.inf
    choice: list[np.ndarray] = [np.empty(0, dtype=np.int64)] * horizon
    stay = np.arange(len(problem.nodes))
    # After K only staying is allowed, and staying costs nothing: value adds up in place.
    for k in range(horizon - 1, last - 1, -1):
        choice[k] = stay
        value = gamma**k * rewards[k] + value
        if k > 0:
            value[blocked[k]] = -np.inf
    if agent.recovery is not None:
        at_recovery = value[agent.recovery]
        value = np.full_like(value, -np.inf)
        value[agent.recovery] = at_recovery
    for k in range(last - 1, -1, -1):
        table = tables[k]
        starts = table.indptr[:-1]
        cand = value[table.targets] - problem.lam * gamma**k * move_costs(problem, table)
        best = np.maximum.reduceat(cand, starts)
        # Targets ascend within each source's entries, so the first entry reaching the maximum
        # is the lowest node index: deterministic ties.
        hits = np.flatnonzero(cand == np.repeat(best, np.diff(table.indptr)))
        choice[k] = table.targets[hits[np.searchsorted(hits, starts)]]
        value = gamma**k * rewards[k] + best
        if k > 0:
            value[blocked[k]] = -np.inf
    score = float(value[agent.start])
    if not np.isfinite(score):
        ends = "" if agent.recovery is None else " and reaches its recovery point in time"
        if agent.endurance_s is not None and agent.recovery is None:
            ends = f" and then stays put after its endurance of {agent.endurance_s / 3600.0:g} h"
        raise NoFeasiblePlanError(
            f"agent {agent.id}: no path avoids the reserved nodes within its movement limits{ends}"
        )
    path = [int(agent.start)]
    for k in range(horizon):
        path.append(int(choice[k][path[-1]]))
    return score, path


def _occupied(base: list[np.ndarray], paths: list[list[int]]) -> list[np.ndarray]:
    # Positions other agents hold at k >= 1 (starts are given, so frame 0 needs no mask).
    masks = [m.copy() for m in base]
    for path in paths:
        for k in range(1, len(path)):
            masks[k][path[k]] = True
    return masks


def plan_waitr(problem: Problem, *, iterations: int = 1) -> PlanResult:
    """Plan every agent with WAITR in turn; iterations > 1 re-plans each against all the others."""
    validate_problem(problem)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise InvalidRequestError(f"iterations must be an integer >= 1, got {iterations!r}")
    agents = problem.agents
    base_cov = belief_coverage(problem)
    tables = {a.speed_mps: horizon_tables(problem, a.speed_mps) for a in agents}
    reserved = blocked_masks(problem)
    require_recovery(problem, tables, reserved)
    # Every legal plan has each recovering agent on its recovery node from its K on, so the
    # others may as well avoid those (node, frame) pairs from the start: nothing is lost.
    base = [recovery_masks(problem, reserved, a) for a in range(len(agents))]

    # Order: highest unconstrained best score first; the stable sort keeps the given order on ties.
    alone = [
        best_path(problem, agent, base_cov, tables[agent.speed_mps], base[a])[0]
        for a, agent in enumerate(agents)
    ]
    order = sorted(range(len(agents)), key=lambda a: -alone[a])

    paths: dict[int, list[int]] = {}
    cov = base_cov.fork()
    for a in order:
        agent = agents[a]
        blocked = _occupied(base[a], list(paths.values()))
        paths[a] = best_path(problem, agent, cov, tables[agent.speed_mps], blocked)[1]
        claim_path(cov, agent, paths[a])

    for _ in range(iterations - 1):
        improved = False
        for a in order:
            agent = agents[a]
            others = [b for b in order if b != a]
            cov = base_cov.fork()
            for b in others:
                claim_path(cov, agents[b], paths[b])
            blocked = _occupied(base[a], [paths[b] for b in others])
            current = agent_plan(problem, agent, paths[a], cov, tables[agent.speed_mps]).score
            score, path = best_path(problem, agent, cov, tables[agent.speed_mps], blocked)
            if score > current + _IMPROVEMENT_TOL:
                paths[a] = path
                improved = True
        if not improved:
            break

    return PlanResult("waitr", sequential_plans(problem, order, paths, base_cov, tables))
