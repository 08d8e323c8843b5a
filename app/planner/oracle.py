"""The optimum (oracle): a MILP over the time-expanded graph maximising the true event coverage.

Variables, all in [0, 1]:
- binary x[a, k, i]: agent a at node i at frame k, only for the (k, i) the agent can reach from
  its start and leave again without a reserved node;
- o[c, k, i] = sum of x[a, k, i] over the agents a of one observation radius c, where two or more
  of them can be at (k, i): who stands on a node does not change what it sees, so events refer
  to o (fewer nonzeros) and o <= 1 keeps those agents apart;
- y[g] for each group g of one frame's unclaimed true events that the same x / o cover, worth
  the group's event count (continuous: at an optimum y = min(1, cover), integral);
- z[a, k, e] for each hazardous move e = i -> j, only with a hazard weight.
Constraints:
- sum_i x[a, k, i] = 1, and x[a, 0, start] is the only frame 0 variable;
- x[a, k+1, j] <= sum of x[a, k, i] over the i that reach j in frame k: with one node per frame
  this is exact (the node of frame k must be a predecessor of the node of frame k+1), with far
  fewer variables than one per move; a hazardous move enters the sum as z[a, k, e] instead, with
  z <= x[a, k, i], so the move needs z = 1 and pays its exposure;
- at most one agent per node per frame (o <= 1 within a radius, a row across radii);
- y[g] <= sum of the x / o covering g; a group covered by one variable adds to its gain instead.
Objective: maximise sum weight[g] * y[g] - hazard_weight * sum exposure[e] * z[e].
"""

import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner.checks import blocked_masks, validate_problem
from app.planner.coverage import Coverage, belief_coverage, truth_coverage
from app.planner.models import PlanResult, Problem
from app.planner.movement import ReachTable, entry, horizon_tables
from app.planner.objective import sequential_plans
from app.planner.waitr import plan_waitr

# HiGHS stops at this relative gap. Coverage counts are integers, so there the bound is rounded
# down and any gap below 1 / objective closes to exactly 0.
_MIP_REL_GAP = 1e-6
# Below this many seconds left there is no point in starting HiGHS.
_MIN_SOLVER_S = 0.01

Tables = dict[float, list[ReachTable]]


def _truth_values(problem: Problem) -> Coverage:
    """The true events, worth 1 unless Problem.claims or Problem.claimed claim them."""
    cov = truth_coverage(problem)
    horizon = len(problem.frames)
    for k, lat, lon, radius_km in problem.claims:
        if 0 <= k < horizon:
            cov.claim_point(k, (lat, lon), radius_km)
    for k, indices in problem.claimed.items():
        if 0 <= k < horizon and indices:
            cov.value[k][np.fromiter(indices, dtype=np.int64)] = 0.0
    return cov


def _alive(start: int, tables: list[ReachTable], blocked: list[np.ndarray]) -> list[np.ndarray]:
    """Per frame, the nodes an agent can occupy on some complete path avoiding blocked nodes."""
    n = len(blocked[0])
    alive = [np.zeros(n, dtype=bool) for _ in blocked]
    alive[0][start] = True
    sources = [t.sources() for t in tables]
    for k, table in enumerate(tables):
        alive[k + 1][table.targets[alive[k][sources[k]]]] = True
        alive[k + 1] &= ~blocked[k + 1]
    # Backwards: a node whose every successor is blocked leads nowhere.
    for k in range(len(tables) - 1, -1, -1):
        has_next = np.zeros(n, dtype=bool)
        has_next[sources[k][alive[k + 1][tables[k].targets]]] = True
        alive[k] &= has_next
    return alive


class _Model:
    """The MILP as it is gathered: variables in [0, 1] with a gain each, and sparse rows."""

    def __init__(self) -> None:
        self.gains: list[np.ndarray] = []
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
        starts = np.concatenate(([0], np.cumsum(sizes)[:-1])) if len(sizes) else sizes
        # Each row: its lhs, then its members (insert puts lhs[r] before member block r).
        cols = np.insert(np.asarray(members, dtype=np.int64), starts, lhs)
        vals = np.insert(-np.ones(len(members)), starts, 1.0)
        self.add_rows(np.asarray(sizes) + 1, cols, vals, -np.inf, 0.0)

    def gain(self) -> np.ndarray:
        """The gain of every variable."""
        return np.concatenate(self.gains)

    def constraint(self) -> LinearConstraint:
        """All rows as one sparse constraint."""
        row, col, val = (np.concatenate(p) for p in zip(*self.triplets, strict=True))
        matrix = sp.csr_matrix((val, (row, col)), shape=(self.n_rows, self.n_vars))
        return LinearConstraint(matrix, np.concatenate(self.lower), np.concatenate(self.upper))


def _positions(problem: Problem, tables: Tables, model: _Model) -> list[list[np.ndarray]]:
    """The x variables: per agent and frame, each node's variable index (-1: none)."""
    blocked = blocked_masks(problem)
    n = len(problem.nodes)
    x = []
    for agent in problem.agents:
        alive = _alive(int(agent.start), tables[agent.speed_mps], blocked)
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
    problem: Problem, tables: Tables, x: list[list[np.ndarray]], model: _Model, hazard: float
) -> None:
    """Rows x[a, k+1, j] <= sum over the moves into j of x[a, k, i] (z for a hazardous move)."""
    for a, agent in enumerate(problem.agents):
        for k, table in enumerate(tables[agent.speed_mps]):
            here, there = x[a][k], x[a][k + 1]
            src, dst = table.sources(), table.targets
            keep = (here[src] >= 0) & (there[dst] >= 0)
            src, dst, exposure = src[keep], dst[keep], table.hazard_exposure[keep]
            pred = here[src]
            if hazard > 0:
                risky = np.flatnonzero((exposure > 0) & (src != dst))
                z = model.add_vars(len(risky), integer=False, gain=-hazard * exposure[risky])
                model.add_at_most(z, pred[risky], np.ones(len(risky), dtype=np.int64))
                pred[risky] = z
            order = np.argsort(dst, kind="stable")
            targets, sizes = np.unique(dst[order], return_counts=True)
            model.add_at_most(there[targets], pred[order], sizes)


def _units(
    problem: Problem, x: list[list[np.ndarray]], model: _Model
) -> dict[float, list[np.ndarray]]:
    """Per radius and frame, the variable saying a node is occupied (-1: it cannot be); the
    rows that keep agents apart."""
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
                model.add_rows(ok.sum(axis=1), sub[ok], np.ones(int(ok.sum())), 0.0, 1.0)
    return units


def _coverage(
    problem: Problem, units: dict[float, list[np.ndarray]], model: _Model
) -> tuple[int, int]:
    """Gains and y rows of the unclaimed true events; returns (events coverable, y groups)."""
    truth = _truth_values(problem)
    gain = np.zeros(model.n_vars)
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
                gain[key[0]] += weight
            else:
                group_members.append(key)
                group_weight.append(weight)
    model.gains = [model.gain() + gain]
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


def plan_oracle(
    problem: Problem, *, time_limit_s: float = 30.0, hazard_weight: float = 0.0
) -> PlanResult:
    """The joint plan of maximum true event coverage, minus hazard_weight x move exposure.

    PlanResult.stats: objective, bound and gap (relative to max(|objective|, 1)); status
    "optimal", "time_limit" (the best plan found, gap > 0 possible) or "no_solution_waitr" (HiGHS
    found none in time: the WAITR plan, gap None); seconds, variables, constraints, events.
    """
    started = time.perf_counter()
    validate_problem(problem)
    time_limit_s = _number("time_limit_s", time_limit_s)
    hazard_weight = _number("hazard_weight", hazard_weight)
    if time_limit_s <= 0:
        raise InvalidRequestError(f"time_limit_s must be > 0, got {time_limit_s!r}")
    if hazard_weight < 0:
        raise InvalidRequestError(f"hazard_weight must be >= 0, got {hazard_weight!r}")
    agents = problem.agents
    tables = {a.speed_mps: horizon_tables(problem, a.speed_mps) for a in agents}

    model = _Model()
    x = _positions(problem, tables, model)
    n_x = model.n_vars
    _moves(problem, tables, x, model, hazard_weight)
    units = _units(problem, x, model)
    n_events, n_groups = _coverage(problem, units, model)
    gain = model.gain()
    # Integer gains and no hazard term: every plan's value is an integer, and so is the optimum.
    integral = hazard_weight == 0 and bool(np.all(gain == np.round(gain)))
    stats: dict = {
        "variables": model.n_vars,
        "binary_variables": n_x,
        "constraints": model.n_rows,
        "events": n_events,
        "groups": n_groups,
    }

    res = None
    remaining = time_limit_s - (time.perf_counter() - started)
    if remaining >= _MIN_SOLVER_S:
        res = milp(
            -gain,
            integrality=np.concatenate(model.integer),
            bounds=Bounds(0.0, 1.0),
            constraints=model.constraint(),
            options={"time_limit": remaining, "mip_rel_gap": _MIP_REL_GAP},
        )
        if res.status == 2:
            raise NoFeasiblePlanError(
                "no joint plan keeps the agents on distinct nodes within their movement limits"
                " and the reserved nodes"
            )
    bound = None
    dual = getattr(res, "mip_dual_bound", None)
    if dual is not None and math.isfinite(dual):
        bound = -float(dual)
        if integral:
            bound = float(math.floor(bound + 1e-6))

    if res is None or res.x is None:
        # Never empty-handed: WAITR's plan is feasible too, only not proven anything.
        paths = dict(enumerate(p.nodes for p in plan_waitr(problem).agents))
        status, optimal = "no_solution_waitr", False
    else:
        paths = {}
        for a in range(len(agents)):
            paths[a] = []
            for index in x[a]:
                nodes = np.flatnonzero(index >= 0)
                paths[a].append(int(nodes[np.argmax(res.x[index[nodes]])]))
        optimal = res.status == 0
        status = "optimal" if optimal else "time_limit"
    objective = _path_value(problem, _truth_values(problem), tables, paths, hazard_weight)
    if bound is not None:
        bound = max(bound, objective)
    elif optimal:
        bound = objective
    gap = _gap(objective, bound) if bound is not None and status != "no_solution_waitr" else None
    plans = sequential_plans(
        problem, list(range(len(agents))), paths, belief_coverage(problem), tables
    )
    stats.update(
        objective=objective,
        bound=bound,
        gap=gap,
        status=status,
        solver_message=getattr(res, "message", "not started: no time left after building"),
        seconds=time.perf_counter() - started,
    )
    return PlanResult("oracle", plans, stats=stats)
