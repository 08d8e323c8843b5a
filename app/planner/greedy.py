"""The greedy baselines: the paper's (waypoints in range) and greedy-reachable (nodes in reach).

Both move on the true events of the target set (Problem.targets) of the current frame only.
"""

import itertools
from collections.abc import Callable, Iterator

import numpy as np

from app.errors import NoFeasiblePlanError
from app.planner.checks import blocked_masks, last_step, recovery_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage, truth_coverage
from app.planner.geo import great_circle_km
from app.planner.models import PlanResult, Problem
from app.planner.movement import (
    ReachTable,
    farthest_toward,
    finish_frames,
    require_recovery,
    speed_tables,
)
from app.planner.objective import sequential_plans

# A rule gets (table, current node, reward rho per node, km from the current node per node,
# the waypoints within the agent's observation radius of the current node) and returns the
# positions for k+1, best first.
Rule = Callable[[ReachTable, int, np.ndarray, np.ndarray, np.ndarray], Iterator[int]]


def _ranked(nodes: np.ndarray, rho: np.ndarray, km: np.ndarray) -> np.ndarray:
    # Highest reward first, ties to the nearest, then to the lowest index.
    return nodes[np.lexsort((nodes, km[nodes], -rho[nodes]))]


def waypoint_rule(
    table: ReachTable, i: int, rho: np.ndarray, km: np.ndarray, near: np.ndarray
) -> Iterator[int]:
    """Toward the rewarding waypoints within observation range, best first (the paper's rule)."""
    targets = _ranked(near[rho[near] > 0], rho, km)
    steps = (farthest_toward(table, i, int(t)) for t in targets)
    # A waypoint with no path at all cannot be moved toward: the next one is tried.
    return (s for s in steps if s is not None)


def reachable_rule(
    table: ReachTable, i: int, rho: np.ndarray, km: np.ndarray, near: np.ndarray
) -> Iterator[int]:
    """The rewarding nodes of any kind reachable within this frame, best first."""
    reach = table.reachable(i)
    return (int(j) for j in _ranked(reach[rho[reach] > 0], rho, km))


def _return_step(table: ReachTable, i: int, arrival: np.ndarray, free: np.ndarray) -> int | None:
    """The free move from i that keeps the recovery point in time, soonest there first."""
    lo, hi = table.indptr[i], table.indptr[i + 1]
    reach, time_s = table.targets[lo:hi], table.time_s[lo:hi]
    ok = np.isfinite(arrival[reach]) & free[reach]
    if not ok.any():
        return None
    # Earliest arrival at the recovery node, then the shortest travel now, then the lowest index:
    # the first move of the shortest path home through the coming frames.
    reach, time_s = reach[ok], time_s[ok]
    return int(reach[np.lexsort((reach, time_s, arrival[reach]))[0]])


def _moves(problem: Problem) -> tuple:
    """What bounds every greedy move: reach tables, blocked and per-agent masks, arrival frames."""
    blocked = blocked_masks(problem)
    agents = problem.agents
    tables = speed_tables(problem)
    require_recovery(problem, tables, blocked)
    # Per agent: Problem.blocked plus the others' recovery holds (they stay there from their K).
    masks = [recovery_masks(problem, blocked, a) for a in range(len(agents))]
    # Only agents with an end to keep need the look-up (it costs as much as a WAITR pass).
    arrival = [
        None
        if agent.recovery is None and agent.endurance_s is None
        else finish_frames(problem, agent, tables[agent.speed_mps], masks[a])
        for a, agent in enumerate(agents)
    ]
    return tables, blocked, masks, arrival


def greedy_paths(
    problem: Problem, rule: Rule, rewards: Coverage, memo: dict | None = None
) -> list[list[int]]:
    """Each agent's node per frame under a greedy rule that moves on rewards' values.

    The greedies move on the true target events; WAITR rolls them out on its own beliefs to
    score the greedy plan of a window. memo keeps the legal moves, waypoint mask, rewards and
    distances for another rollout on the same rewards. Raises NoFeasiblePlanError when an
    agent is boxed in.
    """
    memo = {} if memo is None else memo
    if "moves" not in memo:
        memo["moves"] = _moves(problem)
    if "waypoint" not in memo:
        memo["waypoint"] = np.array([n.kind == "waypoint" for n in problem.nodes])
    tables, blocked, masks, arrival = memo["moves"]
    waypoint = memo["waypoint"]
    agents = problem.agents
    last = [last_step(problem, a) for a in agents]
    paths = [[int(a.start)] for a in agents]
    # Greedy claims nothing, so a frame's rewards and a node's distances hold for every agent
    # (and agents that stay ask for the same node again).
    rho_of: dict[tuple[int, float], np.ndarray] = memo.setdefault("rho", {})
    km_from: dict[int, np.ndarray] = memo.setdefault("km", {})
    near_of: dict[tuple[int, float], np.ndarray] = memo.setdefault("near", {})
    for k in range(len(problem.frames) - 1):
        taken = blocked[k + 1].copy()
        # Agents past their K stay put: their nodes are held before anyone moves.
        for a in range(len(agents)):
            if k >= last[a]:
                taken[paths[a][-1]] = True
        for a, agent in enumerate(agents):
            i = paths[a][-1]
            if k >= last[a]:
                paths[a].append(i)
                continue
            held = masks[a][k + 1]
            table = tables[agent.speed_mps][k]
            radius = agent.observation_radius_km
            if (k, radius) not in rho_of:
                rho_of[k, radius] = rewards.node_values(k, radius)
            rho = rho_of[k, radius]
            if i not in km_from:
                km_from[i] = great_circle_km(rewards.node_xyz, rewards.node_xyz[i])
            km = km_from[i]
            if (i, radius) not in near_of:
                near_of[i, radius] = np.flatnonzero(waypoint & (km <= radius))
            # Fallbacks when a position is taken: the next candidate, staying, then the free
            # reachable node nearest to the current one. Candidates are made lazily: the
            # first free one ends the search.
            options = itertools.chain(rule(table, i, rho, km, near_of[i, radius]), [i])
            pick = next((j for j in options if not (taken[j] or held[j])), None)
            if pick is None:
                reach = table.reachable(i)
                nearest = reach[np.lexsort((reach, km[reach]))]
                nearest = nearest[~(taken[nearest] | held[nearest])]
                pick = int(nearest[0]) if len(nearest) else None
            ends = arrival[a]
            if pick is not None and ends is not None and not np.isfinite(ends[k + 1][pick]):
                # Return when you must: the rule's move would leave no legal way to end the
                # path in time (recovery point, endurance), so head home instead.
                pick = _return_step(table, i, ends[k + 1], ~(taken | held))
            if pick is None:
                raise NoFeasiblePlanError(
                    f"agent {agent.id}: every node reachable at frame {k + 1} is taken"
                    + ("" if agent.recovery is None else " or too far from its recovery point")
                )
            taken[pick] = True
            paths[a].append(pick)
    return paths


def _plan(problem: Problem, name: str, rule: Rule) -> PlanResult:
    validate_problem(problem)
    truth = truth_coverage(problem, targeted=True)
    belief = belief_coverage(problem)  # only to score the paths, like WAITR's (fails fast too)
    paths = greedy_paths(problem, rule, truth)
    tables = speed_tables(problem)
    order = list(range(len(problem.agents)))
    plans = sequential_plans(problem, order, dict(enumerate(paths)), belief, tables)
    # What greedy "expects" is the plain true reward where it stands, not the belief.
    for plan, agent in zip(plans, problem.agents, strict=True):
        expected = truth.path_values(plan.nodes, agent.observation_radius_km)
        plan.expected_events = [float(w) for w in expected]
    return PlanResult(name, plans)


def plan_greedy(problem: Problem) -> PlanResult:
    """The paper's greedy baseline: toward the best rewarding waypoint in range, else stay."""
    return _plan(problem, "greedy", waypoint_rule)


def plan_greedy_reachable(problem: Problem) -> PlanResult:
    """The stronger greedy: to the best rewarding node reachable in this frame, else stay."""
    return _plan(problem, "greedy-reachable", reachable_rule)
