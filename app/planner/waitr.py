"""WAITR: per agent, exact dynamic programming over the time-expanded graph (node, k)."""

import math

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


def step_costs(problem: Problem, tables: list[ReachTable]) -> list[np.ndarray]:
    """Per move k -> k+1, lambda * gamma^k * R of every entry of tables[k] (R: move_costs).

    They depend on the frame and speed only, so plan_waitr computes them once for all agents.
    """
    return [problem.lam * problem.gamma**k * move_costs(problem, t) for k, t in enumerate(tables)]


def _values(
    problem: Problem,
    agent: Agent,
    cov: Coverage,
    tables: list[ReachTable],
    blocked: list[np.ndarray],
    costs: list[np.ndarray],
) -> list[np.ndarray]:
    """Per frame k = 0..T, per node: the best S of a legal rest of the path from there (-inf: none).

    values[k] is what the moves out of frame k - 1 see (blocked and recovery masks applied); the
    dynamic programme of ALGORITHMS.md's WAITR, backwards from T. Paths follow in _path.
    """
    rewards = step_rewards(problem, agent, cov)
    gamma, horizon = problem.gamma, len(problem.frames) - 1
    last = last_step(problem, agent)
    values: list[np.ndarray] = [np.empty(0)] * (horizon + 1)
    value = gamma**horizon * rewards[horizon]
    value[blocked[horizon]] = -np.inf
    # After K only staying is allowed, and staying costs nothing: value adds up in place.
    for k in range(horizon - 1, last - 1, -1):
        values[k + 1] = value
        value = gamma**k * rewards[k] + value
        if k > 0:
            value[blocked[k]] = -np.inf
    if agent.recovery is not None:
        at_recovery = value[agent.recovery]
        value = np.full_like(value, -np.inf)
        value[agent.recovery] = at_recovery
    for k in range(last - 1, -1, -1):
        values[k + 1] = value
        table = tables[k]
        cand = value[table.targets] - costs[k]
        best = np.maximum.reduceat(cand, table.indptr[:-1])
        value = gamma**k * rewards[k] + best
        if k > 0:
            value[blocked[k]] = -np.inf
    values[0] = value
    return values


def _no_plan(agent: Agent) -> NoFeasiblePlanError:
    ends = "" if agent.recovery is None else " and reaches its recovery point in time"
    if agent.endurance_s is not None and agent.recovery is None:
        ends = f" and then stays put after its endurance of {agent.endurance_s / 3600.0:g} h"
    return NoFeasiblePlanError(
        f"agent {agent.id}: no path avoids the reserved nodes within its movement limits{ends}"
    )


def _path(
    problem: Problem,
    agent: Agent,
    values: list[np.ndarray],
    tables: list[ReachTable],
    costs: list[np.ndarray],
) -> list[int]:
    """Follow the best moves from the agent's start (values[0][start] must be finite)."""
    last = last_step(problem, agent)
    path = [int(agent.start)]
    for k in range(len(problem.frames) - 1):
        i = path[-1]
        if k >= last:
            path.append(i)
            continue
        table = tables[k]
        lo, hi = table.indptr[i], table.indptr[i + 1]
        cand = values[k + 1][table.targets[lo:hi]] - costs[k][lo:hi]
        # Targets ascend within a source's entries and argmax takes the first maximum: ties go
        # to the lowest node index, deterministically.
        path.append(int(table.targets[lo + int(np.argmax(cand))]))
    return path


def best_path(
    problem: Problem,
    agent: Agent,
    cov: Coverage,
    tables: list[ReachTable],
    blocked: list[np.ndarray],
    costs: list[np.ndarray] | None = None,
) -> tuple[float, list[int]]:
    """The path maximising S(p) for one agent, and its score; NoFeasiblePlanError if none.

    blocked[k] masks the nodes the agent may not occupy at frame k (k >= 1). The agent stays
    put after its last step K and stands on its recovery node at K if it has one (see Agent).
    costs are step_costs(problem, tables), computed here when not given.
    """
    if costs is None:
        costs = step_costs(problem, tables)
    values = _values(problem, agent, cov, tables, blocked, costs)
    score = float(values[0][agent.start])
    if not np.isfinite(score):
        raise _no_plan(agent)
    return score, _path(problem, agent, values, tables, costs)


def _alone_scores(
    problem: Problem,
    cov: Coverage,
    tables: dict[float, list[ReachTable]],
    costs: dict[float, list[np.ndarray]],
    base: list[list[np.ndarray]],
) -> list[float]:
    """Each agent's best score on its own (best_path's score, same errors in the same order).

    The values do not depend on the start, so agents that agree on speed, radius, K, recovery
    node and masks share one dynamic programme.
    """
    shared: list[tuple[tuple, list[np.ndarray], np.ndarray]] = []
    scores = []
    for a, agent in enumerate(problem.agents):
        key = (
            agent.speed_mps,
            agent.observation_radius_km,
            last_step(problem, agent),
            agent.recovery,
        )
        value = next(
            (v for k, masks, v in shared if k == key and all(map(np.array_equal, masks, base[a]))),
            None,
        )
        if value is None:
            speed = agent.speed_mps
            value = _values(problem, agent, cov, tables[speed], base[a], costs[speed])[0]
            shared.append((key, base[a], value))
        score = float(value[agent.start])
        if not np.isfinite(score):
            raise _no_plan(agent)
        scores.append(score)
    return scores


def _occupied(base: list[np.ndarray], paths: list[list[int]]) -> list[np.ndarray]:
    # Positions other agents hold at k >= 1 (starts are given, so frame 0 needs no mask).
    masks = [m.copy() for m in base]
    for path in paths:
        for k in range(1, len(path)):
            masks[k][path[k]] = True
    return masks


def _best_order(
    problem: Problem,
    default: list[int],
    every_order: bool,
    alone: list[float],
    base_cov: Coverage,
    tables: dict[float, list[ReachTable]],
    costs: dict[float, list[np.ndarray]],
    base: list[np.ndarray],
) -> tuple[list[int], dict[int, list[int]]]:
    """The agent order (and its paths) with the best team objective, each event counted once.

    Agents plan in turn, each against the claims and positions of those before it. With
    every_order, every order is searched depth first (orders sharing a prefix share its dynamic
    programmes); otherwise only the default. The default comes first, so it wins ties.
    """
    best: list = [-np.inf, default, {}]
    failure: list[NoFeasiblePlanError] = []

    def visit(paths: dict[int, list[int]], total: float, cov: Coverage) -> None:
        rest = [a for a in default if a not in paths]
        if not rest:
            if total > best[0] + _IMPROVEMENT_TOL:
                best[:] = [total, list(paths), paths]
            return
        # Claims and positions taken only lower what an agent can get, so its score alone
        # bounds it: a prefix that cannot beat the best order even so is not worth finishing.
        if total + sum(alone[a] for a in rest) <= best[0] + _IMPROVEMENT_TOL:
            return
        choices = rest if every_order else rest[:1]
        for a in choices:
            agent = problem.agents[a]
            blocked = _occupied(base[a], list(paths.values()))
            speed = agent.speed_mps
            try:
                score, path = best_path(problem, agent, cov, tables[speed], blocked, costs[speed])
            except NoFeasiblePlanError as exc:
                # Positions one order leaves no way around may not block another.
                failure.append(exc)
                continue
            child = cov
            if len(rest) > 1:
                # Siblings still need cov as it is; a lone branch may claim in place.
                child = cov.fork() if len(choices) > 1 else cov
                claim_path(child, agent, path)
            visit({**paths, a: path}, total + score, child)

    visit({}, 0.0, base_cov.fork())
    if not best[2]:
        raise failure[0]
    return best[1], best[2]


def plan_waitr(problem: Problem, *, iterations: int = 1, max_orders: int = 6) -> PlanResult:
    """Plan every agent with WAITR in turn; iterations > 1 re-plans each against all the others.

    Which agent plans first matters (the first takes the best path for itself, which may leave
    the others little): with at most max_orders agent orders (6: up to 3 agents) every order is
    tried and the one with the best team objective kept.
    """
    validate_problem(problem)
    for name, value in (("iterations", iterations), ("max_orders", max_orders)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidRequestError(f"{name} must be an integer >= 1, got {value!r}")
    agents = problem.agents
    base_cov = belief_coverage(problem)
    tables = {a.speed_mps: horizon_tables(problem, a.speed_mps) for a in agents}
    reserved = blocked_masks(problem)
    require_recovery(problem, tables, reserved)
    # Every legal plan has each recovering agent on its recovery node from its K on, so the
    # others may as well avoid those (node, frame) pairs from the start: nothing is lost.
    base = [recovery_masks(problem, reserved, a) for a in range(len(agents))]
    costs = {speed: step_costs(problem, t) for speed, t in tables.items()}

    # Default order: highest unconstrained best score first; the stable sort keeps the given
    # order on ties.
    alone = _alone_scores(problem, base_cov, tables, costs, base)
    default = sorted(range(len(agents)), key=lambda a: -alone[a])
    every_order = math.factorial(len(agents)) <= max_orders
    order, paths = _best_order(problem, default, every_order, alone, base_cov, tables, costs, base)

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
            speed = agent.speed_mps
            score, path = best_path(problem, agent, cov, tables[speed], blocked, costs[speed])
            if score > current + _IMPROVEMENT_TOL:
                paths[a] = path
                improved = True
        if not improved:
            break

    return PlanResult("waitr", sequential_plans(problem, order, paths, base_cov, tables))
