"""The oracle (MILP optimum): hand-computed optima, brute force, the baselines, time limits."""

import itertools
import math
import time

import networkx as nx
import numpy as np
import pytest
import scipy.optimize
from scipy.optimize import OptimizeResult

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner import PLANNERS, run_planner
from app.planner.checks import last_step
from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.metrics import evaluate
from app.planner.models import Agent, Frame, Node, PlanResult, Problem
from app.planner.movement import entry, reach_table
from app.planner.oracle import plan_oracle
from app.planner.waitr import plan_waitr
from tests.planner.helpers import (
    add_edge,
    assert_legal,
    at_km,
    frames_for,
    haversine,
    iterating_helps_problem,
    lattice_graph,
    lattice_nodes,
    line_problem,
    nodes_at,
)


def _assert_optimal(result: PlanResult, objective: float) -> None:
    stats = result.stats
    assert stats["status"] == "optimal"
    assert stats["objective"] == pytest.approx(objective)
    assert stats["bound"] == pytest.approx(objective)
    assert stats["gap"] == 0.0


# --- hand-computed optima ----------------------------------------------------------------------


def test_finds_the_joint_plan_that_sequential_waitr_misses():
    # Line 0..6 (10 km apart, one hop per frame), radius 6, T = 2, A at 2, B at 4; frame 2 holds
    # 5 events at 35 km (seen from nodes 3 and 4), 2 at node 0 and 3 at node 6.
    # WAITR in one order: B sees the 5 by staying (no travel cost) and beats A, who must move to
    # see them, so B plans first; the 5 are then claimed and A goes for node 0's 2: 7 events.
    # The optimum sends B to node 6 (4 -> 5 -> 6: 3 events) and A to the 5 (node 3 or 4 at k = 2):
    # 8 events. Every other pair of end points covers at most 7 (e.g. both at the 5: 5).
    # WAITR trying both orders finds it too (A first).
    problem = line_problem(7, [2, 4], [[], [], [35.0] * 5 + [0.0] * 2 + [60.0] * 3], radius_km=6.0)
    waitr = plan_waitr(problem, iterations=1, max_orders=1, guard=False)
    assert [p.nodes[-1] for p in waitr.agents] == [0, 4]
    assert evaluate(problem, waitr).covered == 7
    assert evaluate(problem, plan_waitr(problem)).covered == 8
    result = plan_oracle(problem)
    a, b = result.agents
    assert b.nodes == [4, 5, 6]
    assert a.nodes[2] in (3, 4)
    assert evaluate(problem, result).covered == 8
    _assert_optimal(result, 8.0)
    assert_legal(problem, result, planner="oracle", exposure=True)


def test_beats_one_pass_waitr_where_iterating_helps():
    # Nodes 0 (Y), 1 (A's start), 2 (X), 3 (B's start, no edges: B can only stay); radius 6.
    # Frame 1: 2 events at 25 km (seen from X and from B), 1 at X, 2 at Y. One WAITR pass sends
    # A to X (3 events alone, more than Y's 2) and leaves B nothing new: 3 events. The optimum:
    # A to Y (2), B stays and sees the 2 at 25 km: 4 events, what iterated WAITR also finds,
    # and WAITR trying both orders (B first).
    problem = iterating_helps_problem()
    assert (
        evaluate(problem, plan_waitr(problem, iterations=1, max_orders=1, guard=False)).covered == 3
    )
    assert evaluate(problem, plan_waitr(problem)).covered == 4
    result = plan_oracle(problem)
    assert [p.nodes for p in result.agents] == [[1, 0], [3, 3]]
    assert evaluate(problem, result).covered == 4
    _assert_optimal(result, 4.0)


def test_scores_its_paths_like_waitr():
    # WAITR's look-ahead example (test_waitr): the only way to see frame 3's event at node 3 and
    # frame 4's 3 events at node 4 is 0, 1, 2, 3, 4; the oracle takes it too (4 events), and its
    # AgentPlan carries the same belief, moves and S(p) as WAITR's.
    problem = line_problem(5, [0], [[], [], [], [30.0], [40.0] * 3])
    result = plan_oracle(problem)
    expected = plan_waitr(problem)
    assert result.agents == expected.agents
    assert result.agents[0].score == pytest.approx(1.47894263)
    _assert_optimal(result, 4.0)


def test_a_blocked_node_is_avoided():
    # Line 0..4, agent at 0, one hop per frame. Frame 2: 3 events at node 2, 1 at node 0.
    # Free: 0 -> 1 -> 2 sees the 3. With node 1 reserved at k = 1 no path reaches node 2 by
    # k = 2, and node 0 is the only place left to be at k = 1: staying twice sees the 1.
    # (0, 0) is blocked too: frame 0 is exempt, the agent starts there.
    events = [[], [], [20.0] * 3 + [0.0]]
    free = line_problem(5, [0], events)
    assert plan_oracle(free).agents[0].nodes == [0, 1, 2]
    _assert_optimal(plan_oracle(free), 3.0)
    blocked = line_problem(5, [0], events, blocked={(1, 1), (0, 0)})
    result = plan_oracle(blocked)
    assert result.agents[0].nodes == [0, 0, 0]
    _assert_optimal(result, 1.0)
    assert_legal(blocked, result, planner="oracle", exposure=True)


def test_claimed_events_are_worth_nothing():
    # Agent at 2; frame 1: 2 events at node 1, 1 at node 3. Free: node 1 (2 events). Claimed
    # (by position, or by index), node 1's events are worth 0 and node 3's 1 wins. The metric
    # still counts the true events the plan covers, claimed or not.
    events = [[], [10.0, 10.0, 30.0]]
    free = plan_oracle(line_problem(5, [2], events))
    assert free.agents[0].nodes == [2, 1]
    _assert_optimal(free, 2.0)
    for options in ({"claims": [(1, *at_km(10.0), 1.0)]}, {"claimed": {1: {0, 1}}}):
        problem = line_problem(5, [2], events, **options)
        result = plan_oracle(problem)
        assert result.agents[0].nodes == [2, 3]
        _assert_optimal(result, 1.0)
        assert evaluate(problem, result).covered == 1
    # A claim at another frame, or outside the horizon, changes nothing.
    other = line_problem(5, [2], events, claims=[(0, *at_km(10.0), 1.0), (9, 0.0, 0.0, 1e4)])
    assert plan_oracle(other).agents[0].nodes == [2, 1]


@pytest.mark.parametrize("radii", [(4.0, 4.0), (4.0, 6.0)])
def test_agents_never_share_a_node_even_when_it_would_pay(radii):
    # A star: node 1 is the hub, 10 km from each leaf 0, 2, 3, 4 (edge lengths; the nodes lie
    # 100 km apart so that each sees only its own events). A at 0, B at 3, one hop per frame.
    # Frame 2: 3 events at node 2, 2 at node 4. Both leaves are two hops away through the hub,
    # and the hub holds one agent at k = 1: at most one of them gets anywhere, best to node 2
    # (3 events). Sharing the hub would give 5. Equal radii use o <= 1, different ones the row
    # across radii.
    g = nx.DiGraph()
    g.add_nodes_from(range(5))
    for leaf in (0, 2, 3, 4):
        add_edge(g, 1, leaf, 10.0)
    problem = Problem(
        nodes_at([0.0, 100.0, 200.0, 300.0, 400.0]),
        frames_for(g, 5, [[], [], [200.0] * 3 + [400.0] * 2]),
        [Agent("A", 0, 1.0, radii[0]), Agent("B", 3, 1.0, radii[1])],
    )
    result = plan_oracle(problem)
    _assert_optimal(result, 3.0)
    assert_legal(problem, result, planner="oracle", exposure=True)
    # One of them reaches node 2 (the other may step onto the hub at k = 2, seeing nothing).
    assert 2 in [p.nodes[2] for p in result.agents]


def test_hazard_weight_trades_events_for_exposure():
    # Nodes 0, 1, 2 (10 km apart), agent at 1, one hop per frame; the edge 1-2 has exposure 0.5.
    # Frame 1: 1 event at node 0, 2 at node 2. Objective of node 2: 2 - w * 0.5, of node 0: 1.
    # w = 0: node 2 (2); w = 1: still node 2 (1.5); w = 3: node 0 (1 > 0.5).
    g = nx.DiGraph()
    g.add_nodes_from(range(3))
    add_edge(g, 0, 1, 10.0)
    add_edge(g, 1, 2, 10.0, exposure=0.5)
    frames = frames_for(g, 3, [[], [0.0, 20.0, 20.0]])
    problem = Problem(nodes_at([0.0, 10.0, 20.0]), frames, [Agent("a", 1, 1.0, 4.0)])
    for weight, node, objective in ((0.0, 2, 2.0), (1.0, 2, 1.5), (3.0, 0, 1.0)):
        result = plan_oracle(problem, hazard_weight=weight)
        assert result.agents[0].nodes == [1, node]
        _assert_optimal(result, objective)
    assert plan_oracle(problem, hazard_weight=1.0).agents[0].hazard_exposure == [0.0, 0.5]


def test_recovery_point_and_endurance_are_kept():
    # Line 0..4, agent at 0, one hop per frame (10,000 s). Frame 1: 1 event at node 1; frame 2:
    # 3 at node 2. Free: 0, 1, 2 (4 events). Recovery at node 0 by k = 2: 0, 1, 0 (1 event).
    # Endurance of one frame (K = 1): it stays wherever it is at k = 1: 0, 1, 1 (1 event).
    events = [[], [10.0], [20.0] * 3]
    problem = line_problem(5, [0], events)
    assert plan_oracle(problem).agents[0].nodes == [0, 1, 2]
    home = Agent("a0", 0, 1.0, 4.0, recovery=0)
    tired = Agent("a0", 0, 1.0, 4.0, endurance_s=10_000.0)
    for agent, path in ((home, [0, 1, 0]), (tired, [0, 1, 1])):
        problem.agents = [agent]
        result = plan_oracle(problem)
        assert result.agents[0].nodes == path
        _assert_optimal(result, 1.0)


def test_no_joint_plan_and_bad_options():
    # Alone each agent has a plan, together they have none: (1, 0) is reserved, so A must move
    # from 0 to node 1 (its one edge), and B, on node 1 with no edge out, must stay there.
    g = nx.DiGraph()
    g.add_nodes_from(range(2))
    g.add_edge(0, 1, distance_km=10.0, hazard_exposure=0.0, current_along_mps=0.0)
    problem = Problem(
        nodes_at([0.0, 10.0]),
        frames_for(g, 2, [[], []]),
        [Agent("A", 0, 1.0, 4.0), Agent("B", 1, 1.0, 4.0)],
        blocked={(1, 0)},
    )
    with pytest.raises(NoFeasiblePlanError):
        plan_oracle(problem)
    with pytest.raises(NoFeasiblePlanError):
        run_planner(line_problem(1, [0], [[], []], blocked={(1, 0)}), "oracle")
    ok = line_problem(3, [0], [[], [10.0]])
    for options in (
        {"time_limit_s": 0.0},
        {"time_limit_s": -1.0},
        {"time_limit_s": math.nan},
        {"time_limit_s": True},
        {"time_limit_s": "10"},
        {"hazard_weight": -1.0},
        {"hazard_weight": math.inf},
        {"iterations": 2},
    ):
        with pytest.raises(InvalidRequestError):
            run_planner(ok, "oracle", **options)
    assert PLANNERS["oracle"] is plan_oracle
    assert run_planner(ok, "oracle", time_limit_s=5, hazard_weight=0).agents[0].nodes == [0, 1]


# --- random problems: the baselines and brute force --------------------------------------------


def _random_problem(
    seed: int, n: int, n_agents: int, horizon: int, *, claims: bool = False
) -> Problem:
    """Nodes within 0.35 degree, edges under 15 km, one or two hops a frame, clustered events."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 0.35, size=(n, 2))
    nodes = [Node(f"n{i}", float(p[0]), float(p[1])) for i, p in enumerate(pos)]
    frames = []
    for k in range(horizon + 1):
        g = nx.DiGraph()
        g.add_nodes_from(range(n))
        for a, b in itertools.combinations(range(n), 2):
            km = haversine(pos[a], pos[b])
            if km < 15.0:
                add_edge(
                    g,
                    a,
                    b,
                    km * rng.uniform(1.0, 1.2),
                    current=rng.uniform(-0.3, 0.3),
                    exposure=rng.uniform(0, 2) * (rng.random() < 0.3),
                )
        centres = rng.uniform(0, 0.35, size=(3, 2))
        m = int(rng.integers(3, 16))
        events = centres[rng.integers(3, size=m)] + rng.normal(0, 0.04, size=(m, 2))
        duration = float(rng.uniform(8_000, 20_000))
        hazard = rng.uniform(0, 1, n) * (rng.random(n) < 0.3)
        frames.append(Frame(k, f"t{k}", duration, g, hazard, events))
    starts = rng.choice(n, size=n_agents, replace=False)
    agents = [
        Agent(f"a{i}", int(s), float(rng.uniform(0.8, 1.3)), float(rng.uniform(5, 12)))
        for i, s in enumerate(starts)
    ]
    blocked = {(int(rng.integers(1, horizon + 1)), int(rng.integers(n))) for _ in range(2)}
    blocked -= {(k, int(s)) for k in range(horizon + 1) for s in starts}
    claim_list = []
    if claims:
        for _ in range(2):
            lat, lon = rng.uniform(0, 0.35, size=2)
            claim_list.append((int(rng.integers(0, horizon + 1)), float(lat), float(lon), 8.0))
    return Problem(nodes, frames, agents, blocked=blocked, claims=claim_list)


@pytest.mark.parametrize("seed", range(15))
def test_never_beaten_by_the_baselines(seed):
    n, n_agents, horizon = 8 + (seed * 7) % 23, 1 + seed % 3, 2 + seed % 3
    problem = _random_problem(seed, n, n_agents, horizon)
    result = plan_oracle(problem)
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert result.stats["status"] == "optimal"
    assert result.stats["gap"] == 0.0
    covered = evaluate(problem, result).covered
    # Without claims and hazard weight, the objective is exactly the metric.
    assert result.stats["objective"] == covered == result.stats["bound"]
    for planner in (plan_waitr, plan_greedy, plan_greedy_reachable):
        try:
            other = planner(problem)
        except NoFeasiblePlanError:
            continue
        assert evaluate(problem, other).covered <= covered, planner.__name__
    assert evaluate(problem, plan_waitr(problem, iterations=3)).covered <= covered


def _timed_out(*args, **kwargs) -> OptimizeResult:
    """A stand-in for linprog that ran out of time."""
    return OptimizeResult(status=1, x=None, fun=None, message="time limit")


def _seen(problem: Problem) -> list[list[list[int]]]:
    """Per agent, frame and node: the bit set of the unclaimed events it sees (haversine)."""
    claimed = [set() for _ in problem.frames]
    for k, lat, lon, r in problem.claims:
        if 0 <= k < len(problem.frames):
            for e, ev in enumerate(problem.frames[k].events):
                if haversine((lat, lon), ev) <= r:
                    claimed[k].add(e)
    seen = []
    for agent in problem.agents:
        seen.append([])
        for k, frame in enumerate(problem.frames):
            masks = []
            for node in problem.nodes:
                bits = 0
                for e, ev in enumerate(frame.events):
                    near = haversine((node.lat, node.lon), ev) <= agent.observation_radius_km
                    if near and e not in claimed[k]:
                        bits |= 1 << e
                masks.append(bits)
            seen[-1].append(masks)
    return seen


def _value(problem: Problem, seen, paths: list[list[int]], hazard_weight: float) -> float:
    """Events seen (each once) minus hazard_weight x the moves' exposure."""
    value = 0.0
    for k in range(len(problem.frames)):
        bits = 0
        for a, path in enumerate(paths):
            bits |= seen[a][k][path[k]]
        value += bin(bits).count("1")
    for agent, path in zip(problem.agents, paths, strict=True):
        for k in range(len(path) - 1):
            table = reach_table(problem, k, agent.speed_mps)
            value -= hazard_weight * float(
                table.hazard_exposure[entry(table, path[k], path[k + 1])]
            )
    return value


def _brute_force(problem: Problem, hazard_weight: float) -> float:
    """Best objective over every joint legal plan (claimed events worth 0); -inf if none."""
    horizon = len(problem.frames) - 1
    seen = _seen(problem)
    per_agent = []
    for agent in problem.agents:
        last = last_step(problem, agent)
        paths = [[int(agent.start)]]
        for k in range(horizon):
            table = reach_table(problem, k, agent.speed_mps)
            paths = [
                path + [int(j)]
                for path in paths
                for j in (table.reachable(path[-1]) if k < last else [path[-1]])
                if (k + 1, int(j)) not in problem.blocked
            ]
        if agent.recovery is not None:
            paths = [path for path in paths if path[last] == agent.recovery]
        per_agent.append(paths)
    best = -math.inf
    for joint in itertools.product(*per_agent):
        if all(len({p[k] for p in joint}) == len(joint) for k in range(horizon + 1)):
            best = max(best, _value(problem, seen, list(joint), hazard_weight))
    return best


@pytest.mark.parametrize(
    ("seed", "n", "n_agents", "horizon", "claims", "hazard_weight"),
    [
        (1, 6, 1, 3, False, 0.0),
        (2, 7, 2, 3, False, 0.0),
        (4, 6, 3, 2, False, 0.0),
        (6, 8, 3, 2, False, 0.3),
        (8, 7, 3, 2, True, 0.0),
        # Claims and the hazard term both change these optima (checked against plain coverage).
        (30, 8, 3, 2, True, 0.4),
        (39, 8, 3, 2, True, 0.4),
        (42, 7, 2, 3, True, 0.7),
        (46, 8, 3, 2, True, 0.4),
        (55, 7, 2, 3, True, 0.7),
    ],
)
@pytest.mark.parametrize("relaxation", [True, False])
def test_matches_brute_force(
    seed, n, n_agents, horizon, claims, hazard_weight, relaxation, monkeypatch
):
    # relaxation False: the LP shortcut "times out", so branch and bound proves the optimum.
    if not relaxation:
        # The oracle imports its solvers when it runs: patched where it finds them.
        monkeypatch.setattr(scipy.optimize, "linprog", _timed_out)
    problem = _random_problem(seed, n, n_agents, horizon, claims=claims)
    best = _brute_force(problem, hazard_weight)
    try:
        result = plan_oracle(problem, hazard_weight=hazard_weight)
    except NoFeasiblePlanError:
        assert best == -math.inf
        return
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert result.stats["status"] == "optimal"
    if not relaxation:
        assert result.stats["proof"] == "mip"
    assert result.stats["objective"] == pytest.approx(best, abs=1e-9)
    assert result.stats["gap"] == pytest.approx(0.0, abs=1e-6)
    # The reported objective is the returned plan's value, recomputed independently.
    paths = [p.nodes for p in result.agents]
    assert _value(problem, _seen(problem), paths, hazard_weight) == pytest.approx(best, abs=1e-9)
    if not claims and hazard_weight == 0:
        assert evaluate(problem, result).covered == best


@pytest.mark.parametrize("seed", range(6))
def test_matches_brute_force_with_recovery_and_endurance(seed):
    # Agent 0 must end on a node near its start, agent 1 stops moving after its first frames.
    problem = _random_problem(seed, 7, 2, 3)
    rng = np.random.default_rng(seed)
    first, second = problem.agents
    table = reach_table(problem, 0, first.speed_mps)
    home = int(rng.choice(table.reachable(first.start)))
    endurance = sum(f.duration_s for f in problem.frames[: 1 + seed % 2])
    problem.agents = [
        Agent(first.id, first.start, first.speed_mps, first.observation_radius_km, recovery=home),
        Agent(second.id, second.start, second.speed_mps, 10.0, endurance_s=endurance),
    ]
    best = _brute_force(problem, 0.0)
    try:
        result = plan_oracle(problem)
    except (NoFeasiblePlanError, InvalidRequestError):
        assert best == -math.inf
        return
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert result.stats["objective"] == best
    paths = [p.nodes for p in result.agents]
    assert paths[0][-1] == home
    stop = last_step(problem, problem.agents[1])
    assert all(node == paths[1][stop] for node in paths[1][stop:])


# --- time limits -------------------------------------------------------------------------------


def _lattice(seed: int, side: int = 12, horizon: int = 5, n_events: int = 300) -> Problem:
    """An 8-neighbour lattice 10 km apart, 25,000 s frames at 1 m/s (two hops), blobs of events."""
    rng = np.random.default_rng(seed)
    g = lattice_graph(side)
    n = side * side
    nodes = lattice_nodes(side)
    frames = []
    for k in range(horizon + 1):
        centres = rng.uniform(0, 0.09 * side, size=(5, 2))
        events = centres[rng.integers(5, size=n_events)] + rng.normal(0, 0.08, (n_events, 2))
        frames.append(Frame(k, f"t{k}", 25_000.0, g, np.zeros(n), events))
    starts = rng.choice(n, size=3, replace=False)
    agents = [Agent(f"a{i}", int(s), 1.0, 12.0) for i, s in enumerate(starts)]
    return Problem(nodes, frames, agents)


def test_a_tiny_time_limit_still_returns_a_legal_plan_quickly():
    problem = _lattice(1)
    started = time.perf_counter()
    result = plan_oracle(problem, time_limit_s=0.2)
    elapsed = time.perf_counter() - started
    # HiGHS checks its clock coarsely (presolve can overrun it by about half a second here).
    assert elapsed < 5.0
    assert_legal(problem, result, planner="oracle", exposure=True)
    stats = result.stats
    assert stats["status"] in ("optimal", "time_limit", "no_solution_waitr")
    assert stats["objective"] == evaluate(problem, result).covered
    if stats["status"] == "no_solution_waitr":
        assert stats["gap"] is None
        assert [p.nodes for p in result.agents] == [p.nodes for p in plan_waitr(problem).agents]
    else:
        assert stats["gap"] >= 0.0
        assert stats["bound"] >= stats["objective"]


def _fake_solvers(monkeypatch, milp_result):
    # The relaxation "times out", and milp answers what the test needs.
    monkeypatch.setattr(scipy.optimize, "linprog", _timed_out)
    monkeypatch.setattr(scipy.optimize, "milp", milp_result)


def test_time_limit_returns_the_incumbent_with_its_gap(monkeypatch):
    # milp stops at its time limit with the optimal plan as incumbent and a bound 3 above it.
    problem = line_problem(7, [2, 4], [[], [], [35.0] * 5 + [0.0] * 2 + [60.0] * 3], radius_km=6.0)
    real_milp = scipy.optimize.milp

    def stopped(*args, **kwargs):
        res = real_milp(*args, **kwargs)
        return OptimizeResult(
            status=1, x=res.x, fun=res.fun, mip_dual_bound=res.fun - 3.0, message="time limit"
        )

    _fake_solvers(monkeypatch, stopped)
    result = plan_oracle(problem)
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert (result.stats["status"], result.stats["plan_from"]) == ("time_limit", "highs")
    assert result.stats["objective"] == 8.0
    assert result.stats["bound"] == 11.0
    assert result.stats["gap"] == pytest.approx(3.0 / 8.0)


def test_no_solution_in_time_falls_back_to_waitr(monkeypatch):
    problem = line_problem(7, [2, 4], [[], [], [35.0] * 5 + [0.0] * 2 + [60.0] * 3], radius_km=6.0)
    _fake_solvers(
        monkeypatch,
        lambda *args, **kwargs: OptimizeResult(
            status=1, x=None, fun=None, mip_dual_bound=-9.5, message="time limit"
        ),
    )
    result = plan_oracle(problem)
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert [p.nodes for p in result.agents] == [p.nodes for p in plan_waitr(problem).agents]
    assert (result.stats["status"], result.stats["plan_from"]) == ("no_solution_waitr", "waitr")
    assert result.stats["gap"] is None
    assert result.stats["objective"] == 8.0  # WAITR's plan (see the first test)
    assert result.stats["bound"] == 9.0  # HiGHS's 9.5, rounded down: plans count whole events


def test_time_limit_keeps_waitr_when_the_incumbent_is_worse(monkeypatch):
    # milp stops with the worst plan as incumbent (it minimises coverage: 0 events), bound 8.
    # WAITR's plan (8 events) is better and is returned, with its gap to the bound (none).
    problem = line_problem(7, [2, 4], [[], [], [35.0] * 5 + [0.0] * 2 + [60.0] * 3], radius_km=6.0)
    real_milp = scipy.optimize.milp

    def worst(c, **kwargs):
        res = real_milp(-np.asarray(c), **kwargs)
        return OptimizeResult(status=1, x=res.x, fun=None, mip_dual_bound=-8.0, message="limit")

    _fake_solvers(monkeypatch, worst)
    result = plan_oracle(problem)
    assert_legal(problem, result, planner="oracle", exposure=True)
    assert [p.nodes for p in result.agents] == [p.nodes for p in plan_waitr(problem).agents]
    stats = result.stats
    assert (stats["status"], stats["plan_from"]) == ("time_limit", "waitr")
    assert (stats["objective"], stats["bound"]) == (8.0, 8.0)
    assert stats["gap"] == 0.0
