"""The greedy baselines: the paper's (waypoints in range) and greedy-reachable (nodes in reach).

Both move on the true events of the target set (Problem.targets) of the current frame only.
"""

from collections.abc import Callable, Iterable, Iterator
from typing import NamedTuple

import numpy as np

from app.errors import NoFeasiblePlanError
from app.geo import great_circle_km
from app.planner.checks import blocked_masks, last_step, recovery_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage, truth_coverage
from app.planner.models import PlanResult, Problem
from app.planner.movement import (
    ReachTable,
    farthest_toward,
    finish_frames,
    require_recovery,
    speed_tables,
)
from app.planner.objective import sequential_plans


class Move(NamedTuple):
    """One agent's move out of frame k: the frame's reach table, its node, the rewards rho of
    frame k per node, and its observation radius."""

    table: ReachTable
    node: int
    rho: np.ndarray
    radius_km: float


class Distances:
    """Great-circle km between a problem's nodes, and the waypoints near each."""

    def __init__(self, problem: Problem, xyz: np.ndarray):
        self.xyz = xyz
        self.waypoints = np.flatnonzero([n.kind == "waypoint" for n in problem.nodes])
        self._near: dict[tuple[int, float], np.ndarray] = {}

    def between(self, nodes: np.ndarray, origins: np.ndarray | int) -> np.ndarray:
        """km from each origin (or the one origin) to the node beside it."""
        return great_circle_km(self.xyz[nodes], self.xyz[origins])

    def near(self, i: int, radius_km: float) -> np.ndarray:
        """The waypoints within radius_km of node i, ascending."""
        key = (i, radius_km)
        if key not in self._near:
            self._near[key] = self.waypoints[self.between(self.waypoints, i) <= radius_km]
        return self._near[key]


# A rule gets one frame's moves of the agents still moving and returns, per move, the
# positions for k+1 best first; they may be made lazily, as the first free one ends the search.
Rule = Callable[[Distances, list[Move]], list[Iterable[int]]]


def _ranked(distances: Distances, moves: list[Move], candidates: list[np.ndarray]) -> list[list]:
    """Per move, its candidates with a reward, highest first, ties to the nearest, then to the
    lowest index: every move's in one sort."""
    if not moves:
        return []
    nodes = np.concatenate(candidates)
    rho = np.concatenate([move.rho[c] for move, c in zip(moves, candidates, strict=True)])
    owner = np.repeat(np.arange(len(moves)), [len(c) for c in candidates])
    keep = rho > 0
    nodes, rho, owner = nodes[keep], rho[keep], owner[keep]
    origins = np.array([move.node for move in moves], dtype=np.int64)[owner]
    order = np.lexsort((nodes, distances.between(nodes, origins), -rho, owner))
    ranked = nodes[order].tolist()
    bounds = np.searchsorted(owner[order], np.arange(len(moves) + 1)).tolist()
    return [ranked[lo:hi] for lo, hi in zip(bounds, bounds[1:], strict=False)]


def waypoint_rule(distances: Distances, moves: list[Move]) -> list[Iterable[int]]:
    """Toward the rewarding waypoints within observation range, best first (the paper's rule)."""
    near = [distances.near(move.node, move.radius_km) for move in moves]
    ranked = _ranked(distances, moves, near)
    return [_toward(move, targets) for move, targets in zip(moves, ranked, strict=True)]


def _toward(move: Move, targets: list[int]) -> Iterator[int]:
    for target in targets:
        step = farthest_toward(move.table, move.node, target)
        # A waypoint with no path at all cannot be moved toward: the next one is tried.
        if step is not None:
            yield step


def reachable_rule(distances: Distances, moves: list[Move]) -> list[Iterable[int]]:
    """The rewarding nodes of any kind reachable within this frame, best first."""
    return _ranked(distances, moves, [move.table.reachable(move.node) for move in moves])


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
    """What bounds every greedy move: reach tables, per-agent masks, arrival frames."""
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
    return tables, masks, arrival


def greedy_paths(
    problem: Problem, rule: Rule, rewards: Coverage, memo: dict | None = None
) -> list[list[int]]:
    """Each agent's node per frame under a greedy rule that moves on rewards' values.

    The greedies move on the true target events; WAITR rolls them out on its own beliefs to
    score the greedy plan of a window. memo keeps the legal moves and distances for another
    rollout on the same rewards. Raises NoFeasiblePlanError when an agent is boxed in.
    """
    memo = {} if memo is None else memo
    if "moves" not in memo:
        memo["moves"] = _moves(problem)
        memo["km"] = Distances(problem, rewards.node_xyz)
    tables, masks, arrival = memo["moves"]
    distances = memo["km"]
    agents = problem.agents
    last = [last_step(problem, a) for a in agents]
    paths = [[int(a.start)] for a in agents]
    radii = [a.observation_radius_km for a in agents]
    for k in range(len(problem.frames) - 1):
        # The nodes agents stand on at k + 1 so far (masks[a] holds the blocked ones). Agents
        # past their K stay put: their nodes are held before anyone moves.
        taken: set[int] = set()
        moving = []
        for a, path in enumerate(paths):
            if k >= last[a]:
                taken.add(path[-1])
                path.append(path[-1])
            else:
                moving.append(a)
        # Greedy claims nothing, so a frame's rewards hold for every agent.
        rho = {r: rewards.node_values(k, r) for r in set(radii)}
        moves = [
            Move(tables[agents[a].speed_mps][k], paths[a][-1], rho[radii[a]], radii[a])
            for a in moving
        ]
        for a, move, options in zip(moving, moves, rule(distances, moves), strict=True):
            agent, table, i, held = agents[a], move.table, move.node, masks[a][k + 1]
            # Fallbacks when every position the rule offers is taken: staying, then the free
            # reachable node nearest to the current one.
            pick = next((j for j in options if j not in taken and not held[j]), None)
            if pick is None and i not in taken and not held[i]:
                pick = i
            ends = arrival[a]
            if pick is None or (ends is not None and not np.isfinite(ends[k + 1][pick])):
                unavailable = held.copy()
                unavailable[list(taken)] = True
                if pick is None:
                    reach = table.reachable(i)
                    nearest = reach[np.lexsort((reach, distances.between(reach, i)))]
                    nearest = nearest[~unavailable[nearest]]
                    pick = int(nearest[0]) if len(nearest) else None
                if pick is not None and ends is not None and not np.isfinite(ends[k + 1][pick]):
                    # Return when you must: the rule's move would leave no legal way to end
                    # the path in time (recovery point, endurance), so head home instead.
                    pick = _return_step(table, i, ends[k + 1], ~unavailable)
            if pick is None:
                raise NoFeasiblePlanError(
                    f"agent {agent.id}: every node reachable at frame {k + 1} is taken"
                    + ("" if agent.recovery is None else " or too far from its recovery point")
                )
            taken.add(pick)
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
