"""WAITR: per agent, exact dynamic programming over the time-expanded graph (node, k)."""

import math

import numpy as np

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner.checks import blocked_masks, last_step, recovery_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage
from app.planner.greedy import greedy_paths, reachable_rule, waypoint_rule
from app.planner.models import Agent, PlanResult, Problem
from app.planner.movement import ReachTable, require_recovery, speed_tables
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
    blocked: np.ndarray | list[np.ndarray],
    costs: list[np.ndarray],
) -> list[np.ndarray]:
    """Per frame k = 0..T, per node: the best S of a legal rest of the path from there (-inf: none).

    values[k] is what the moves out of frame k - 1 see (blocked and recovery masks applied); the
    dynamic programme of ALGORITHMS.md's WAITR, backwards from T. Paths follow in _path.
    """
    rewards = step_rewards(problem, agent, cov)
    gamma, horizon = problem.gamma, len(problem.frames) - 1
    last = last_step(problem, agent)
    # gamma^k * the reward of standing on each node at k, -inf where the agent may not stand
    # (frames k >= 1; the start is given): one step for all frames, so the loops below only add.
    gains = np.array([gamma**k for k in range(horizon + 1)])[:, None] * rewards
    masked = np.array(blocked, dtype=bool)
    if horizon:
        masked[0] = False
    gains[masked] = -np.inf
    values: list[np.ndarray] = [np.empty(0)] * (horizon + 1)
    value = gains[horizon]
    # After K only staying is allowed, and staying costs nothing: the gains add up.
    for k in range(horizon - 1, last - 1, -1):
        values[k + 1] = value
        value = gains[k] + value
    if agent.recovery is not None:
        at_recovery = value[agent.recovery]
        value = np.full_like(value, -np.inf)
        value[agent.recovery] = at_recovery
    cand = np.empty(max((len(t.targets) for t in tables[:last]), default=0))
    for k in range(last - 1, -1, -1):
        values[k + 1] = value
        table = tables[k]
        # The best move out of each node: max over its entries of value - cost. take into one
        # buffer, without bounds checks (targets are node indices), is the kernel's hot line.
        moves = cand[: len(table.targets)]
        np.take(value, table.targets, out=moves, mode="clip")
        moves -= costs[k]
        value = np.maximum.reduceat(moves, table.indptr[:-1])
        value += gains[k]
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
    blocked: np.ndarray | list[np.ndarray],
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


def _alone_values(
    problem: Problem,
    cov: Coverage,
    tables: dict[float, list[ReachTable]],
    costs: dict[float, list[np.ndarray]],
    base: list[np.ndarray],
) -> list[list[np.ndarray]]:
    """Each agent's dynamic programme on its own (no others' claims or positions), by agent.

    The values do not depend on the start, so agents that agree on speed, radius, K, recovery
    node and masks share one. Raises best_path's error for the first agent with no path.
    """
    shared: list[tuple[tuple, np.ndarray, list[np.ndarray]]] = []
    by_agent = []
    for a, agent in enumerate(problem.agents):
        key = (
            agent.speed_mps,
            agent.observation_radius_km,
            last_step(problem, agent),
            agent.recovery,
        )
        values = next(
            (v for k, masks, v in shared if k == key and np.array_equal(masks, base[a])),
            None,
        )
        if values is None:
            speed = agent.speed_mps
            values = _values(problem, agent, cov, tables[speed], base[a], costs[speed])
            shared.append((key, base[a], values))
        if not np.isfinite(values[0][agent.start]):
            raise _no_plan(agent)
        by_agent.append(values)
    return by_agent


def _occupied(base: np.ndarray, paths: list[list[int]]) -> np.ndarray:
    # Positions other agents hold at k >= 1 (starts are given, so frame 0 needs no mask).
    masks = base.copy()
    frames = np.arange(1, len(masks))
    for path in paths:
        masks[frames, path[1:]] = True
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
    alone_values: list[list[np.ndarray]],
) -> tuple[list[int], dict[int, list[int]], dict[int, float]]:
    """The agent order with the best team objective, each event counted once: its paths, scores.

    Agents plan in turn, each against the claims and positions of those before it; an agent's
    score is its path's S(p) then. With every_order, every order is searched depth first
    (orders sharing a prefix share its dynamic programmes); otherwise only the default. The
    default comes first, so it wins ties.
    """
    best: list = [-np.inf, default, {}, {}]
    failure: list[NoFeasiblePlanError] = []
    # An agent's view is the set of the others' paths before it, whatever their order: orders
    # that reach the same set (a, b, c and b, a, c when a and b do not meet) share its plan.
    planned: dict[tuple, tuple[float, list[int]] | NoFeasiblePlanError] = {}

    def plan(a: int, paths: dict[int, list[int]], cov: Coverage) -> tuple[float, list[int]]:
        agent = problem.agents[a]
        speed = agent.speed_mps
        if not paths:  # the first agent plans alone: its programme is done already
            return alone[a], _path(problem, agent, alone_values[a], tables[speed], costs[speed])
        key = (a, frozenset((b, tuple(p)) for b, p in paths.items()))
        if key not in planned:
            blocked = _occupied(base[a], list(paths.values()))
            try:
                planned[key] = best_path(problem, agent, cov, tables[speed], blocked, costs[speed])
            except NoFeasiblePlanError as exc:
                planned[key] = exc
        found = planned[key]
        if isinstance(found, NoFeasiblePlanError):
            raise found
        return found

    def visit(
        paths: dict[int, list[int]], scores: dict[int, float], total: float, cov: Coverage
    ) -> None:
        rest = [a for a in default if a not in paths]
        if not rest:
            if total > best[0] + _IMPROVEMENT_TOL:
                best[:] = [total, list(paths), paths, scores]
            return
        # Claims and positions taken only lower what an agent can get, so its score alone
        # bounds it: a prefix that cannot beat the best order even so is not worth finishing.
        if total + sum(alone[a] for a in rest) <= best[0] + _IMPROVEMENT_TOL:
            return
        choices = rest if every_order else rest[:1]
        for a in choices:
            try:
                score, path = plan(a, paths, cov)
            except NoFeasiblePlanError as exc:
                # Positions one order leaves no way around may not block another.
                failure.append(exc)
                continue
            child = cov
            if len(rest) > 1:
                # Siblings still need cov as it is; a lone branch may claim in place.
                child = cov.fork() if len(choices) > 1 else cov
                claim_path(child, problem.agents[a], path)
            visit({**paths, a: path}, {**scores, a: score}, total + score, child)

    visit({}, {}, 0.0, base_cov.fork())
    if not best[2]:
        raise failure[0]
    return best[1], best[2], best[3]


class _Team:
    """Who covers each event and who stands on each node, per frame, over the team's paths.

    Re-planning agent a needs the events and nodes no other agent holds: with counts that is
    one step over the frames, not a claim per other agent and frame.
    """

    def __init__(self, cov: Coverage, agents: list[Agent], paths: dict[int, list[int]]):
        self.cov, self.agents = cov, agents
        # The last view handed out: the next one differs from it in a few events only, so
        # its node values carry over (Coverage.with_flat).
        self.view = cov
        self.covers = np.zeros(len(cov.flat), dtype=np.int64)
        self.stands = np.zeros((len(cov.value), len(cov.node_xyz)), dtype=np.int64)
        for a, path in paths.items():
            self.add(a, path, 1)

    def add(self, a: int, path: list[int], sign: int) -> None:
        """Count agent a's path in (sign 1) or out (sign -1)."""
        # A path covers an event at most once and stands on one node per frame.
        events, _ = self.cov.path_events(path, self.agents[a].observation_radius_km)
        self.covers[events] += sign
        self.stands[np.arange(len(path)), path] += sign

    def shares(self, a: int, path: list[int]) -> bool:
        """Whether another agent also covers one of the valued events on agent a's path."""
        events, _ = self.cov.path_events(path, self.agents[a].observation_radius_km)
        return bool(((self.covers[events] > 1) & (self.cov.flat[events] > 0)).any())

    def without(self, a: int, path: list[int], base: np.ndarray):
        """Agent a's view, its path counted out (add it back after): coverage, blocked masks."""
        self.add(a, path, -1)
        masks = base | (self.stands > 0)
        masks[0] = base[0]  # starts are given
        self.view = self.view.with_flat(self.cov.flat * (self.covers == 0))
        return self.view, masks


def _replan_rounds(
    problem: Problem,
    order: list[int],
    paths: dict[int, list[int]],
    planned: dict[int, float],
    rounds: int,
    base_cov: Coverage,
    tables: dict[float, list[ReachTable]],
    costs: dict[float, list[np.ndarray]],
    base: list[np.ndarray],
) -> None:
    """Re-plan each agent against all the others, in place, until no agent improves.

    planned: each agent's score when the sequential pass planned it (against those before it).
    """
    agents = problem.agents
    team = _Team(base_cov, agents, paths)
    for round_ in range(rounds):
        improved = False
        for a in order:
            agent, speed = agents[a], agents[a].speed_mps
            # Until a path changes, an agent sees the claims and positions it planned against
            # plus those of the agents after it, which only lower what it can get: its best is
            # at most its planned score. If the others took nothing of its path, that path is
            # still its best, and the dynamic programme would find no improvement.
            settled = round_ == 0 and not improved
            if settled and not team.shares(a, paths[a]):
                continue  # no other agent covers any of its events: its score is as planned
            cov, blocked = team.without(a, paths[a], base[a])
            current = agent_plan(problem, agent, paths[a], cov, tables[speed]).score
            if settled and current + _IMPROVEMENT_TOL >= planned[a]:
                team.add(a, paths[a], 1)
                continue
            score, path = best_path(problem, agent, cov, tables[speed], blocked, costs[speed])
            if score > current + _IMPROVEMENT_TOL:
                paths[a] = path
                improved = True
            team.add(a, paths[a], 1)
        if not improved:
            break


def team_count(
    cov: Coverage, agents: list[Agent], paths: dict[int, list[int]], decay: float = 1.0
) -> float:
    """Believed events the team's paths cover, each once and undiscounted.

    An event counts its value over decay^k (the confidence at lead k taken off): 1 under the
    forecast and persistence, a trend's or a climatology's share under ted and blend. Under
    station, whose worth carries no c0^k, it is that worth over decay^k: the same scale for
    every candidate plan, which is all the guard needs.
    """
    seen = np.zeros(len(cov.flat), dtype=bool)
    by_radius: dict[float, list[list[int]]] = {}
    for a, agent in enumerate(agents):
        by_radius.setdefault(agent.observation_radius_km, []).append(paths[a])
    for radius, team in by_radius.items():
        seen[cov.paths_events(team, radius)] = True
    n_frames = len(cov.value)
    confidence = float(decay) ** np.arange(n_frames)
    per_frame = np.bincount(cov.event_frames[seen], weights=cov.flat[seen], minlength=n_frames)
    # Nothing is believed where the confidence is 0.
    live = confidence > 0
    return float((per_frame[live] / confidence[live]).sum())


def _greedy_rollouts(problem: Problem, cov: Coverage) -> list[dict[int, list[int]]]:
    """The window's plans of both greedy rules, moving on WAITR's own beliefs."""
    rollouts, memo = [], {}
    for rule in (waypoint_rule, reachable_rule):
        try:
            rollouts.append(dict(enumerate(greedy_paths(problem, rule, cov, memo))))
        except NoFeasiblePlanError:
            continue  # a greedy boxed in by others' holds is no plan to compare with
    return rollouts


def plan_waitr(
    problem: Problem, *, iterations: int | None = None, max_orders: int = 6, guard: bool = True
) -> PlanResult:
    """Plan every agent with WAITR in turn, then re-plan each against all the others.

    iterations - 1 rounds re-plan each agent against all the others, stopping early when none
    improves (1: a single sequential pass). None: 2 when every agent order is searched (see
    max_orders), else 1. For such a small team a round adds at most one programme per agent to
    the several the order search runs, and it lifted one scenario from 0.94 to 0.998 of the
    optimum (bench_quality); for a larger one it re-plans nearly every agent, doubling the time
    for 2.6 to 2.7 % of the objective (bench_planner's medium and large scales), which the
    caller may buy with iterations=2.

    Which agent plans first matters (the first takes the best path for itself, which may leave
    the others little): with at most max_orders agent orders (6: up to 3 agents) every order is
    tried and the one with the best team objective kept. With guard, the greedy rollouts of the
    window (both rules, on WAITR's beliefs) are candidates too, and the plan that covers the
    most believed target events (team_count: undiscounted, each once) wins, WAITR's own on
    ties: so WAITR never covers fewer events than the baseline would on what it believes. The
    count pays no heed to distance and hazard: covering events is the mission.
    """
    validate_problem(problem)
    for name, value in (("iterations", iterations), ("max_orders", max_orders)):
        if name == "iterations" and value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidRequestError(f"{name} must be an integer >= 1, got {value!r}")
    if not isinstance(guard, bool):
        raise InvalidRequestError(f"guard must be true or false, got {guard!r}")
    agents = problem.agents
    base_cov = belief_coverage(problem)
    tables = speed_tables(problem)
    reserved = blocked_masks(problem)
    require_recovery(problem, tables, reserved)
    # Every legal plan has each recovering agent on its recovery node from its K on, so the
    # others may as well avoid those (node, frame) pairs from the start: nothing is lost.
    # One (frames, nodes) array per agent, so masks compare and combine in one step each.
    base = [np.array(recovery_masks(problem, reserved, a)) for a in range(len(agents))]
    costs = {speed: step_costs(problem, t) for speed, t in tables.items()}

    # Default order: highest unconstrained best score first; the stable sort keeps the given
    # order on ties.
    alone_values = _alone_values(problem, base_cov, tables, costs, base)
    alone = [float(v[0][a.start]) for v, a in zip(alone_values, agents, strict=True)]
    default = sorted(range(len(agents)), key=lambda a: -alone[a])
    every_order = math.factorial(len(agents)) <= max_orders
    if iterations is None:
        iterations = 2 if every_order else 1
    order, paths, planned = _best_order(
        problem, default, every_order, alone, base_cov, tables, costs, base, alone_values
    )
    if iterations > 1:
        _replan_rounds(
            problem, order, paths, planned, iterations - 1, base_cov, tables, costs, base
        )

    if guard:
        decay = problem.confidence_decay
        best = team_count(base_cov, agents, paths, decay)
        for rollout in _greedy_rollouts(problem, base_cov):
            count = team_count(base_cov, agents, rollout, decay)
            # Above rounding: equal counts summed in another order must not swap plans.
            if count > best + _IMPROVEMENT_TOL:
                best, paths = count, rollout
    return PlanResult("waitr", sequential_plans(problem, order, paths, base_cov, tables))
