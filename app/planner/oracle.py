"""The optimum (oracle): the joint plan of maximum true event coverage, by a MILP (HiGHS)."""

# The model, on the time-expanded graph. Variables, all in [0, 1]:
# - binary x[a, k, i]: agent a at node i at frame k, only for the (k, i) on some complete legal
#   path of the agent (reachable from its start, not blocked, able to go on; moves only up to its
#   last step K and on its recovery node from K on, see models.Agent);
# - z[a, k, e] for each move e = i -> j of frame k's reach table between two such positions;
# - o[c, k, i] = sum of x[a, k, i] over the agents of one observation radius c, where two or more
#   of them can be at (k, i): who stands on a node does not change what it sees, so events refer
#   to o (fewer nonzeros than to each x), and o <= 1 keeps those agents apart;
# - y[g] for each group g of one frame's unclaimed true events that the same x / o cover, worth
#   the group's event count.
# Constraints: sum_i x[a, k, i] = 1; flow: the z out of (k, i) sum to x[a, k, i] and the z into
# (k+1, j) to x[a, k+1, j]; one agent per node per frame (o <= 1, and a row across radii);
# y[g] <= sum of the x / o covering g (a group that one variable covers adds to its gain instead).
# Objective: maximise sum weight[g] * y[g] - hazard_weight * sum exposure[e] * z[e].
#
# Only x needs to be integer: with one node per frame at k and k+1 the flow leaves z no choice
# but the one move between them, and y = min(1, cover) at an optimum. The smaller model without
# z, x[a, k+1, j] <= sum of x[a, k, i] over the i reaching j, is exact too (with one node per
# frame), but its relaxation lets an agent's fractional mass jump between distant branches: on
# 420-node lattices (3 agents, T = 6) its LP bound was about 4% above the optimum and HiGHS took
# 10-100 s, while the flow relaxation was integral on every such instance tried. So the LP
# relaxation is solved first, by the interior point method (2-3x faster there than the dual
# simplex that HiGHS's branch and bound uses); integral x prove the optimum at once, and only
# otherwise does the branch and bound run, on the same model.

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner.checks import blocked_masks, last_step, recovery_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage, truth_coverage
from app.planner.models import Agent, PlanResult, Problem
from app.planner.movement import ReachTable, entry, require_recovery, speed_tables
from app.planner.objective import sequential_plans
from app.planner.waitr import plan_waitr

if TYPE_CHECKING:
    from scipy.optimize import LinearConstraint, OptimizeResult

# HiGHS stops at this relative gap. Coverage counts are integers, so there the bound is rounded
# down and any gap below 1 / objective closes to exactly 0.
_MIP_REL_GAP = 1e-6
# Below this many seconds left there is no point in starting HiGHS.
_MIN_SOLVER_S = 0.01
# An LP solution's x this close to 0 or 1 counts as integral (HiGHS's tolerances are about 1e-7).
_INTEGRAL_TOL = 1e-6
_INFEASIBLE = (
    "no joint plan keeps the agents on distinct nodes within their movement limits and the"
    " reserved nodes"
)

Tables = dict[float, list[ReachTable]]


def _truth_values(problem: Problem) -> Coverage:
    """The true target events, worth 1 unless Problem.claims or Problem.claimed claim them."""
    cov = truth_coverage(problem, targeted=True)
    horizon = len(problem.frames)
    for k, lat, lon, radius_km in problem.claims:
        if 0 <= k < horizon:
            cov.claim_point(k, (lat, lon), radius_km)
    for k, indices in problem.claimed.items():
        if 0 <= k < horizon and indices:
            cov.zero(k, np.fromiter(indices, dtype=np.int64))
    return cov


def _alive(
    agent: Agent, last: int, tables: list[ReachTable], blocked: list[np.ndarray]
) -> list[np.ndarray]:
    """Per frame, the nodes an agent can occupy on some complete legal path (see Agent)."""
    n = len(blocked[0])
    alive = [np.zeros(n, dtype=bool) for _ in blocked]
    alive[0][agent.start] = True
    sources = [t.sources() for t in tables]
    for k, table in enumerate(tables):
        if k == last and agent.recovery is not None:
            alive[k] &= np.arange(n) == agent.recovery
        if k < last:
            alive[k + 1][table.targets[alive[k][sources[k]]]] = True
        else:
            alive[k + 1] = alive[k].copy()
        alive[k + 1] &= ~blocked[k + 1]
    if last == len(tables) and agent.recovery is not None:
        alive[last] &= np.arange(n) == agent.recovery
    # Backwards: a node whose every allowed next position is blocked leads nowhere.
    for k in range(len(tables) - 1, -1, -1):
        if k < last:
            has_next = np.zeros(n, dtype=bool)
            has_next[sources[k][alive[k + 1][tables[k].targets]]] = True
        else:
            has_next = alive[k + 1]
        alive[k] &= has_next
    return alive


class _Model:
    """The MILP as it is gathered: variables in [0, 1] with a gain each, and sparse rows."""

    def __init__(self) -> None:
        self.gains: list[np.ndarray] = []
        self.extra: list[tuple[int, float]] = []
        self.integer: list[np.ndarray] = []
        self.n_vars = 0
        self.triplets: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.lower: list[np.ndarray] = []
        self.upper: list[np.ndarray] = []
        self.n_rows = 0

    def add_vars(self, count: int, *, integer: bool, gain: np.ndarray | float = 0.0) -> np.ndarray:
        """count new variables; returns their indices."""
        self.gains.append(np.broadcast_to(np.asarray(gain, dtype=float), (count,)).copy())
        self.integer.append(np.full(count, int(integer), dtype=np.uint8))
        self.n_vars += count
        return np.arange(self.n_vars - count, self.n_vars)

    def add_rows(
        self, sizes: np.ndarray, cols: np.ndarray, vals: np.ndarray, lower: float, upper: float
    ) -> None:
        """Rows lower <= sum vals * var[cols] <= upper; row r has the next sizes[r] entries."""
        sizes = np.asarray(sizes, dtype=np.int64)
        rows = np.repeat(np.arange(self.n_rows, self.n_rows + len(sizes)), sizes)
        self.triplets.append((rows, np.asarray(cols, dtype=np.int64), np.asarray(vals, float)))
        self.lower.append(np.full(len(sizes), lower))
        self.upper.append(np.full(len(sizes), upper))
        self.n_rows += len(sizes)

    def add_at_most(self, lhs: np.ndarray, members: np.ndarray, sizes: np.ndarray) -> None:
        """Rows lhs[r] <= sum of the variables of members, sizes[r] of them for row r."""
        self._add_lhs_rows(lhs, members, sizes, -np.inf)

    def add_sum(self, lhs: np.ndarray, members: np.ndarray, sizes: np.ndarray) -> None:
        """Rows lhs[r] = sum of the variables of members, sizes[r] of them for row r."""
        self._add_lhs_rows(lhs, members, sizes, 0.0)

    def _add_lhs_rows(
        self, lhs: np.ndarray, members: np.ndarray, sizes: np.ndarray, lower: float
    ) -> None:
        sizes = np.asarray(sizes, dtype=np.int64)
        starts = np.concatenate(([0], np.cumsum(sizes)[:-1])) if len(sizes) else sizes
        # Each row: its lhs, then its members (insert puts lhs[r] before member block r).
        cols = np.insert(np.asarray(members, dtype=np.int64), starts, lhs)
        vals = np.insert(-np.ones(len(members)), starts, 1.0)
        self.add_rows(sizes + 1, cols, vals, lower, 0.0)

    def add_gain(self, var: int, gain: float) -> None:
        """Add to one variable's gain."""
        self.extra.append((var, gain))

    def gain(self) -> np.ndarray:
        """The gain of every variable."""
        gain = np.concatenate(self.gains)
        for var, extra in self.extra:
            gain[var] += extra
        return gain

    def constraint(self) -> LinearConstraint:
        """All rows as one sparse constraint."""
        from scipy.optimize import LinearConstraint  # see _relaxation

        row, col, val = (np.concatenate(p) for p in zip(*self.triplets, strict=True))
        matrix = sp.csr_matrix((val, (row, col)), shape=(self.n_rows, self.n_vars))
        return LinearConstraint(matrix, np.concatenate(self.lower), np.concatenate(self.upper))


def _positions(
    problem: Problem, tables: Tables, last: list[int], model: _Model
) -> list[list[np.ndarray]]:
    """The x variables: per agent and frame, each node's variable index (-1: none)."""
    base = blocked_masks(problem)
    n = len(problem.nodes)
    x = []
    for a, agent in enumerate(problem.agents):
        # The others' recovery holds too: every legal plan keeps them there from their K on.
        blocked = recovery_masks(problem, base, a)
        alive = _alive(agent, last[a], tables[agent.speed_mps], blocked)
        if not alive[0][agent.start]:
            raise NoFeasiblePlanError(
                f"agent {agent.id}: no path avoids the reserved nodes within its movement limits"
            )
        x.append([])
        for mask in alive:
            index = np.full(n, -1, dtype=np.int64)
            index[mask] = model.add_vars(int(mask.sum()), integer=True)
            x[-1].append(index)
            cols = index[mask]
            model.add_rows([len(cols)], cols, np.ones(len(cols)), 1.0, 1.0)
    return x


def _moves(
    problem: Problem,
    tables: Tables,
    last: list[int],
    x: list[list[np.ndarray]],
    model: _Model,
    hazard: float,
) -> None:
    """Flow rows: the moves out of (k, i) sum to x[a, k, i], those into (k+1, j) to x[a, k+1, j]."""
    for a, agent in enumerate(problem.agents):
        for k, table in enumerate(tables[agent.speed_mps]):
            here, there = x[a][k], x[a][k + 1]
            src, dst = table.sources(), table.targets
            keep = (here[src] >= 0) & (there[dst] >= 0)
            if k >= last[a]:
                keep &= src == dst  # past its last step K the agent stays
            src, dst = src[keep], dst[keep]
            z = model.add_vars(len(src), integer=False, gain=-hazard * table.hazard_exposure[keep])
            for ends, index in ((src, here), (dst, there)):
                order = np.argsort(ends, kind="stable")  # src is sorted already, dst is not
                nodes, sizes = np.unique(ends[order], return_counts=True)
                model.add_sum(index[nodes], z[order], sizes)


def _units(
    problem: Problem, x: list[list[np.ndarray]], model: _Model
) -> dict[float, list[np.ndarray]]:
    """Per radius and frame, each node's occupied variable (-1: none); adds the apart rows."""
    radii = sorted({float(a.observation_radius_km) for a in problem.agents})
    units: dict[float, list[np.ndarray]] = {r: [] for r in radii}
    for k in range(len(problem.frames)):
        for r in radii:
            stack = np.stack(
                [x[a][k] for a, ag in enumerate(problem.agents) if ag.observation_radius_km == r]
            )
            count = (stack >= 0).sum(axis=0)
            unit = stack.max(axis=0)  # the one x, where a single agent of radius r can be there
            shared = np.flatnonzero(count >= 2)
            if len(shared):
                o = model.add_vars(len(shared), integer=False)
                # Rows o - sum of the x = 0, each row its o and then its node's agents' x.
                cols = np.column_stack((o, stack[:, shared].T))
                vals = np.column_stack((np.ones(len(o)), -np.ones((len(o), len(stack)))))
                present = cols >= 0
                model.add_rows(present.sum(axis=1), cols[present], vals[present], 0.0, 0.0)
                unit[shared] = o
            units[r].append(unit)
        if len(radii) > 1:
            # Across radii: at most one occupied unit per node.
            stack = np.stack([units[r][k] for r in radii])
            shared = np.flatnonzero((stack >= 0).sum(axis=0) >= 2)
            if len(shared):
                sub = stack[:, shared].T
                ok = sub >= 0
                model.add_rows(ok.sum(axis=1), sub[ok], np.ones(int(ok.sum())), -np.inf, 1.0)
    return units


def _coverage(
    problem: Problem, truth: Coverage, units: dict[float, list[np.ndarray]], model: _Model
) -> tuple[int, int]:
    """Gains and y rows of the unclaimed true events; returns (events coverable, y groups)."""
    n_events = 0
    group_weight: list[float] = []
    group_members: list[tuple[int, ...]] = []
    for k, value in enumerate(truth.value):
        live = np.flatnonzero(value > 0)
        if not len(live):
            continue
        blocks = []
        for r, per_frame in units.items():
            unit = per_frame[k]
            nodes = np.flatnonzero(unit >= 0)
            m = truth.matrix(k, r)[nodes][:, live].tocoo()
            blocks.append((unit[nodes][m.row], m.col))
        rows, cols = (np.concatenate(p) for p in zip(*blocks, strict=True))
        cover = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(model.n_vars, len(live)))
        cover.sum_duplicates()
        cover.sort_indices()
        groups: dict[tuple[int, ...], float] = {}
        for e in range(len(live)):
            members = cover.indices[cover.indptr[e] : cover.indptr[e + 1]]
            if len(members):
                key = tuple(members.tolist())
                groups[key] = groups.get(key, 0.0) + float(value[live[e]])
                n_events += 1
        for key, weight in groups.items():
            if len(key) == 1:
                model.add_gain(key[0], weight)
            else:
                group_members.append(key)
                group_weight.append(weight)
    if group_members:
        y = model.add_vars(len(group_members), integer=False, gain=np.array(group_weight))
        sizes = np.array([len(m) for m in group_members], dtype=np.int64)
        model.add_at_most(y, np.fromiter((v for m in group_members for v in m), np.int64), sizes)
    return n_events, len(group_members)


def _path_value(
    problem: Problem, truth: Coverage, tables: Tables, paths: dict[int, list[int]], hazard: float
) -> float:
    """The oracle's objective of given paths: unclaimed true events covered minus hazard."""
    value = 0.0
    for k, weights in enumerate(truth.value):
        seen = np.zeros(len(weights), dtype=bool)
        for a, agent in enumerate(problem.agents):
            seen[truth.covered(k, paths[a][k], agent.observation_radius_km)] = True
        value += float(weights[seen].sum())
    for a, agent in enumerate(problem.agents):
        for k, table in enumerate(tables[agent.speed_mps]):
            value -= hazard * float(table.hazard_exposure[entry(table, *paths[a][k : k + 2])])
    return value


def _gap(objective: float, bound: float) -> float:
    """Relative gap (bound - objective) / max(|objective|, 1), never negative."""
    return max(0.0, bound - objective) / max(abs(objective), 1.0)


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidRequestError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _relaxation(c: LinearConstraint, gain: np.ndarray, limit_s: float) -> OptimizeResult:
    """The LP relaxation by HiGHS's interior point method; crossover makes it a vertex."""
    # scipy.optimize (HiGHS) takes a tenth of a second to import and is needed only when an
    # optimum is asked for, so the service loads it then, not at start.
    from scipy.optimize import linprog

    # Every row is an equation or has only an upper side (see _Model's callers).
    a = sp.csr_matrix(c.A)
    equal = c.lb == c.ub
    upper = ~equal
    return linprog(
        -gain,
        A_ub=a[upper] if upper.any() else None,
        b_ub=c.ub[upper] if upper.any() else None,
        A_eq=a[equal],
        b_eq=c.lb[equal],
        bounds=(0.0, 1.0),
        method="highs-ipm",
        options={"time_limit": limit_s},
    )


def _paths(x: list[list[np.ndarray]], values: np.ndarray) -> dict[int, list[int]]:
    """Each agent's node per frame: its largest x of the frame."""
    paths = {}
    for a, per_frame in enumerate(x):
        paths[a] = []
        for index in per_frame:
            nodes = np.flatnonzero(index >= 0)
            paths[a].append(int(nodes[np.argmax(values[index[nodes]])]))
    return paths


def _waitr_paths(problem: Problem) -> dict[int, list[int]]:
    """WAITR's paths, per agent index."""
    return dict(enumerate(p.nodes for p in plan_waitr(problem).agents))


def plan_oracle(
    problem: Problem, *, time_limit_s: float = 30.0, hazard_weight: float = 0.0
) -> PlanResult:
    """The joint plan of maximum unclaimed true coverage minus hazard_weight x move exposure."""
    # PlanResult.stats: objective (of the returned plan), bound, gap = (bound - objective) /
    # max(|objective|, 1); status "optimal", "time_limit" (the best plan found: gap >= 0) or
    # "no_solution_waitr" (none found in time: WAITR's plan, gap None); proof ("lp": the
    # relaxation was integral, "mip": branch and bound, None); plan_from ("highs", or "waitr"
    # when WAITR's plan is returned, better than HiGHS's at a time limit); seconds; variables,
    # binary_variables, constraints; events (coverable, unclaimed) and groups (y variables).
    started = time.perf_counter()
    validate_problem(problem)
    time_limit_s = _number("time_limit_s", time_limit_s)
    hazard_weight = _number("hazard_weight", hazard_weight)
    if time_limit_s <= 0:
        raise InvalidRequestError(f"time_limit_s must be > 0, got {time_limit_s!r}")
    if hazard_weight < 0:
        raise InvalidRequestError(f"hazard_weight must be >= 0, got {hazard_weight!r}")
    agents = problem.agents
    tables = speed_tables(problem)
    require_recovery(problem, tables, blocked_masks(problem))
    last = [last_step(problem, a) for a in agents]
    truth = _truth_values(problem)

    model = _Model()
    x = _positions(problem, tables, last, model)
    n_x = model.n_vars
    _moves(problem, tables, last, x, model, hazard_weight)
    units = _units(problem, x, model)
    n_events, n_groups = _coverage(problem, truth, units, model)
    gain = model.gain()
    constraint = model.constraint()
    # Integer gains and no hazard term: every plan's value is an integer, and so is the optimum.
    integral = hazard_weight == 0 and bool(np.all(gain == np.round(gain)))
    stats: dict = {
        "variables": model.n_vars,
        "binary_variables": n_x,
        "constraints": model.n_rows,
        "events": n_events,
        "groups": n_groups,
    }

    def left() -> float:
        return time_limit_s - (time.perf_counter() - started)

    def value_of(paths: dict[int, list[int]]) -> float:
        return _path_value(problem, truth, tables, paths, hazard_weight)

    def rounded(bound: float) -> float:
        return float(math.floor(bound + 1e-6)) if integral else bound

    paths, bound, status, proof, message = None, None, "time_limit", None, "no time left to solve"
    # Half the time at most for the relaxation: the branch and bound needs time to find a plan.
    if left() / 2 >= _MIN_SOLVER_S:
        lp = _relaxation(constraint, gain, left() / 2)
        if lp.status == 2:
            raise NoFeasiblePlanError(_INFEASIBLE)
        if lp.status == 0:
            bound = rounded(-float(lp.fun))
            xs = lp.x[:n_x]
            if np.all(np.abs(xs - np.round(xs)) <= _INTEGRAL_TOL):
                candidate = _paths(x, lp.x)
                # Proven when the plan reaches the bound (it always should: the check guards
                # against rounding).
                if value_of(candidate) >= bound - _MIP_REL_GAP * max(1.0, abs(bound)):
                    paths, status, proof, message = candidate, "optimal", "lp", lp.message
    if paths is None and left() >= _MIN_SOLVER_S:
        from scipy.optimize import Bounds, milp  # see _relaxation

        res = milp(
            -gain,
            integrality=np.concatenate(model.integer),
            bounds=Bounds(0.0, 1.0),
            constraints=constraint,
            options={"time_limit": left(), "mip_rel_gap": _MIP_REL_GAP},
        )
        if res.status == 2:
            raise NoFeasiblePlanError(_INFEASIBLE)
        message = res.message
        dual = getattr(res, "mip_dual_bound", None)
        if dual is not None and math.isfinite(dual):
            mip_bound = rounded(-float(dual))
            bound = mip_bound if bound is None else min(bound, mip_bound)
        if res.x is not None:
            paths = _paths(x, res.x)
            if res.status == 0:
                status, proof = "optimal", "mip"
    source = "highs"
    if paths is None:
        # Never empty-handed: WAITR's plan obeys the same rules, only nothing is proven about it.
        paths, status, source = _waitr_paths(problem), "no_solution_waitr", "waitr"
    elif status != "optimal":
        # HiGHS's first plans come from quick heuristics and can be far worse than WAITR's (a
        # tenth of its events on a paper-scale lattice): return the better of the two.
        try:
            fallback = _waitr_paths(problem)
        except NoFeasiblePlanError:
            fallback = None
        if fallback is not None and value_of(fallback) > value_of(paths):
            paths, source = fallback, "waitr"
    objective = value_of(paths)
    if status == "optimal" and bound is None:
        bound = objective
    if bound is not None:
        bound = max(bound, objective)
    gap = None if bound is None or status == "no_solution_waitr" else _gap(objective, bound)
    plans = sequential_plans(
        problem, list(range(len(agents))), paths, belief_coverage(problem), tables
    )
    stats.update(
        objective=objective,
        bound=bound,
        gap=gap,
        status=status,
        proof=proof,
        plan_from=source,
        solver_message=message,
        seconds=time.perf_counter() - started,
    )
    return PlanResult("oracle", plans, stats=stats)
