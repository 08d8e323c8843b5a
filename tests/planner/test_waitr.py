"""WAITR on hand-checked lines (nodes 10 km apart, one hop per frame) and against brute force."""

import math

import networkx as nx
import numpy as np
import pytest

from app.errors import NoFeasiblePlanError
from app.planner.coverage import belief_coverage
from app.planner.greedy import plan_greedy
from app.planner.metrics import evaluate
from app.planner.models import Agent, Frame, Node, Problem
from app.planner.movement import horizon_tables
from app.planner.objective import agent_plan, claim_path
from app.planner.waitr import plan_waitr
from tests.planner.helpers import (
    add_edge,
    at_km,
    brute_best,
    iterating_helps_problem,
    lattice_problem,
    line_problem,
    random_graph_problem,
)


def test_looks_ahead_where_greedy_stays():
    # Line 0..4 (0..40 km), agent at 0, radius 4 km (a node sees only its own events), T = 4.
    # Frame 3: 1 event at node 3; frame 4: 3 events at node 4. Greedy sees nothing rewarding in
    # range at any frame and stays. WAITR walks 0,1,2,3,4 (the only way to be at 4 by k = 4):
    # reward g^3 c^3 * 1 + g^4 c^4 * 3 = 0.9^6 + 3 * 0.9^8 = 1.82284263 (g = c0 = 0.9);
    # cost lam * 10 km * (1 + g + g^2 + g^3) = 0.1 * 3.439 = 0.3439; S = 1.47894263.
    # Stopping at 3 would give 0.9^6 - 0.1 * 2.71 = 0.260441; staying 0.
    problem = line_problem(5, [0], [[], [], [], [30.0], [40.0] * 3])
    waitr = plan_waitr(problem)
    greedy = plan_greedy(problem)
    plan = waitr.agents[0]
    assert plan.nodes == [0, 1, 2, 3, 4]
    assert plan.score == pytest.approx(1.47894263)
    assert plan.expected_events == pytest.approx([0, 0, 0, 0.9**3, 3 * 0.9**4])
    assert plan.distance_km == pytest.approx([0, 10, 10, 10, 10])
    assert greedy.agents[0].nodes == [0, 0, 0, 0, 0]
    assert greedy.agents[0].score == pytest.approx(0.0)
    assert evaluate(problem, waitr).covered == 4
    assert evaluate(problem, greedy).covered == 0


@pytest.mark.parametrize(("gamma", "expected"), [(0.9, [2, 3, 4]), (0.4, [2, 1, 1])])
def test_discount_changes_the_choice(gamma, expected):
    # Agent at node 2, c0 = 1, lam = 0.001. Frame 1: 1 event at node 1; frame 2: 2 events at node
    # 4 (two hops away, so only reachable at k = 2 via 3). Near: g * 1 - 0.01 (then stay);
    # far: 2 g^2 - 0.01 (1 + g). gamma 0.9: 0.89 vs 1.601 -> far. gamma 0.4: 0.39 vs 0.306 -> near.
    problem = line_problem(
        5, [2], [[], [10.0], [40.0, 40.0]], gamma=gamma, lam=0.001, confidence_decay=1.0
    )
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == expected
    near, far = gamma - 0.01, 2 * gamma**2 - 0.01 * (1 + gamma)
    assert plan.score == pytest.approx(max(near, far))


def test_two_agents_do_not_double_count_blocked_node():
    # A at 1, B at 3, radius 4, c0 = 1, T = 1. Frame 1: 3 events at node 2, 1 at node 4.
    # Alone both would go to 2 (0.9 * 3 - 0.1 = 2.6): a tie, so the given order, A first.
    # A takes 2; for B node 2 is reserved and its events claimed, so B goes to 4 (0.9 - 0.1).
    problem = line_problem(5, [1, 3], [[], [20.0] * 3 + [40.0]], confidence_decay=1.0)
    result = plan_waitr(problem)
    a, b = result.agents
    assert (a.nodes, b.nodes) == ([1, 2], [3, 4])
    assert (a.score, b.score) == pytest.approx((2.6, 0.8))
    assert evaluate(problem, result).covered == 4


def test_two_agents_do_not_double_count_shared_events():
    # Radius 6: the 3 events at 25 km are seen from node 2 and node 3 alike; 1 event at node 0.
    # B at 3 sees them by staying (0.9 * 3 = 2.7) and beats A's 2.6 (move to 2), so B plans
    # first. For A those events are then claimed: A goes to node 0 instead (0.9 - 0.1 = 0.8).
    problem = line_problem(5, [1, 3], [[], [25.0] * 3 + [0.0]], radius_km=6.0, confidence_decay=1.0)
    a, b = plan_waitr(problem).agents
    assert (a.nodes, b.nodes) == ([1, 0], [3, 3])
    assert (a.score, b.score) == pytest.approx((0.8, 2.7))


def test_claims_and_claimed_events_are_worth_nothing():
    # Agent at 2; frame 1: 2 events at node 1, 1 at node 3. Free choice: node 1.
    events = [[], [10.0, 10.0, 30.0]]
    assert plan_waitr(line_problem(5, [2], events)).agents[0].nodes == [2, 1]
    claimed_pos = line_problem(5, [2], events, claims=[(1, *at_km(10.0), 1.0)])
    assert plan_waitr(claimed_pos).agents[0].nodes == [2, 3]
    claimed_idx = line_problem(5, [2], events, claimed={1: {0, 1}})
    assert plan_waitr(claimed_idx).agents[0].nodes == [2, 3]
    # A claim at another frame, or outside the horizon, changes nothing.
    other = line_problem(5, [2], events, claims=[(0, *at_km(10.0), 1.0), (9, 0.0, 0.0, 1e4)])
    assert plan_waitr(other).agents[0].nodes == [2, 1]


def test_blocked_nodes_are_avoided():
    events = [[], [10.0, 10.0, 30.0]]
    problem = line_problem(5, [2], events, blocked={(1, 1), (0, 2)})  # k = 0 start is exempt
    assert plan_waitr(problem).agents[0].nodes == [2, 3]


def test_no_feasible_plan_when_every_reachable_node_is_blocked():
    problem = line_problem(3, [0], [[], []], blocked={(1, 0), (1, 1)})
    with pytest.raises(NoFeasiblePlanError):
        plan_waitr(problem)


def test_slow_agent_and_one_way_current():
    # At 0.5 m/s a 10 km hop takes 20,000 s > 10,000 s: the agent cannot reach the events.
    slow = line_problem(2, [0], [[], [10.0] * 5], speed=0.5)
    assert plan_waitr(slow).agents[0].nodes == [0, 0]
    # A -1 m/s current on 0 -> 1 stops a 1 m/s agent there; 1 -> 0 runs with the current.
    g = nx.DiGraph()
    add_edge(g, 0, 1, 10.0, current=-1.0)
    nodes = [Node("a", *at_km(0.0)), Node("b", *at_km(10.0))]
    for start, target, expected in [(0, 10.0, [0, 0]), (1, 0.0, [1, 0])]:
        frames = [
            Frame(k, "t", 10_000.0, g, np.zeros(2), np.array([at_km(target)] * k).reshape(-1, 2))
            for k in range(2)
        ]
        problem = Problem(nodes, frames, [Agent("a", start, 1.0, 4.0)])
        assert plan_waitr(problem).agents[0].nodes == expected


def test_staying_is_allowed_on_an_isolated_node_with_zero_duration():
    problem = line_problem(3, [1], [[0.0], [0.0], [0.0]], duration_s=0.0)
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == [1, 1, 1]
    assert plan.distance_km == [0.0, 0.0, 0.0]


def test_hazards_are_avoided():
    # Agent at 2; frame 1: one event at node 1, one at node 3. Node 1 has hazard 0.5 in frame 1:
    # 0.9 * (0.9 - 0.5) - 0.1 < 0.9 * 0.9 - 0.1, so node 3.
    events = [[], [10.0, 30.0]]
    problem = line_problem(5, [2], events, hazards={1: {1: 0.5}})
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == [2, 3]
    assert plan.score == pytest.approx(0.81 - 0.1)


def test_persistence_believes_frame_zero_events_stay():
    # Agent at 2, T = 2. Frame 0: 2 events at node 4; frame 2 (truth): 1 event at node 0.
    # forecast/oracle head for node 0 by k = 2; persistence believes node 4 keeps its events.
    events = [[40.0, 40.0], [], [0.0]]
    for predictor, expected in [
        ("forecast", [2, 1, 0]),
        ("oracle", [2, 1, 0]),
        ("persistence", [2, 3, 4]),
    ]:
        plan = plan_waitr(line_problem(5, [2], events, predictor=predictor)).agents[0]
        assert plan.nodes == expected, predictor
    oracle = plan_waitr(line_problem(5, [2], events, predictor="oracle")).agents[0]
    assert oracle.expected_events == [0.0, 0.0, 1.0]


def test_iterations_let_an_earlier_agent_make_room():
    # Nodes 0 (Y), 1 (A's start), 2 (X), 3 (B's start, no edges: B can only stay); radius 6,
    # c0 = 1. Frame 1: 2 events at 25 km (seen from X and from B), 1 at X, 2 at Y.
    # Alone: A -> X 0.9 * 3 - 0.1 = 2.6 beats A -> Y 1.7 and B's 1.8, so A first takes X and
    # B is left with nothing (0). Re-planned against B, X is worth 0.8 to A and Y 1.7: A moves
    # to Y, B keeps its 2 events: 4 events covered instead of 3.
    problem = iterating_helps_problem()
    once = plan_waitr(problem, max_orders=1, **ONE_PASS)
    assert [p.nodes for p in once.agents] == [[1, 2], [3, 3]]
    assert [p.score for p in once.agents] == pytest.approx([2.6, 0.0])
    twice = plan_waitr(problem, iterations=3, max_orders=1, guard=False)
    assert [p.nodes for p in twice.agents] == [[1, 0], [3, 3]]
    assert [p.score for p in twice.agents] == pytest.approx([1.7, 1.8])
    assert evaluate(problem, once).covered == 3
    assert evaluate(problem, twice).covered == 4


@pytest.mark.parametrize(
    ("seed", "n_agents", "rounds"), [(6, 3, 2), (18, 3, 2), (0, 4, 1), (1, 4, 1)]
)
def test_the_default_re_plans_small_teams_only(seed, n_agents, rounds):
    # Seeds where the re-planning round changes the plan. With 3 agents every order is searched
    # and the default adds the round; with 4 it is one pass, the round an option.
    problem = lattice_problem(seed, n_agents=n_agents, horizon=4)
    plans = {r: plan_waitr(problem, iterations=r, guard=False) for r in (1, 2)}
    assert plans[1] != plans[2]
    assert plan_waitr(problem, guard=False) == plans[rounds]


# --- brute force on random small graphs --------------------------------------------------------


def _random_problem(seed: int, n_agents: int = 1) -> Problem:
    return random_graph_problem(
        seed,
        n_agents,
        n=8,
        span=0.4,  # about 45 km square
        edge_p=0.4,
        n_blocked=3,
        sparse_hazards=True,
        recovery=False,
        beta=True,
    )


def _brute_best(problem: Problem, agent: Agent, taken: list[tuple[Agent, list[int]]]) -> float:
    """Best S(p) over every feasible path (no recovery or endurance rules)."""
    return brute_best(problem, agent, taken, recovery_rules=False)


# The order search alone: one sequential pass, no re-planning rounds, no greedy candidates.
ONE_PASS = {"iterations": 1, "guard": False}


def _solo(problem: Problem, agent: Agent) -> Problem:
    return Problem(
        problem.nodes,
        problem.frames,
        [agent],
        blocked=problem.blocked,
        lam=problem.lam,
        beta=problem.beta,
        mu=problem.mu,
        gamma=problem.gamma,
    )


@pytest.mark.parametrize("seed", range(30))
def test_dp_is_optimal_against_brute_force(seed):
    problem = _random_problem(seed)
    try:
        plan = plan_waitr(problem, **ONE_PASS).agents[0]
    except NoFeasiblePlanError:
        assert _brute_best(problem, problem.agents[0], []) == -math.inf
        return
    assert plan.score == pytest.approx(_brute_best(problem, problem.agents[0], []), abs=1e-9)


@pytest.mark.parametrize("seed", range(100, 110))
def test_each_agent_in_turn_is_optimal_given_the_earlier_ones(seed):
    problem = _random_problem(seed, n_agents=2)
    # The planning order in one pass: highest best score alone first.
    alone = {a.id: _brute_best(problem, a, []) for a in problem.agents}
    first, second = sorted(problem.agents, key=lambda a: -alone[a.id])
    try:
        plans = {p.agent_id: p for p in plan_waitr(problem, max_orders=1, **ONE_PASS).agents}
    except NoFeasiblePlanError:
        if alone[first.id] == -math.inf:
            return
        first_path = plan_waitr(_solo(problem, first), **ONE_PASS).agents[0].nodes
        assert _brute_best(problem, second, [(first, first_path)]) == -math.inf
        return
    assert plans[first.id].score == pytest.approx(alone[first.id], abs=1e-9)
    best_second = _brute_best(problem, second, [(first, plans[first.id].nodes)])
    assert plans[second.id].score == pytest.approx(best_second, abs=1e-9)


@pytest.mark.parametrize("seed", range(200, 230))
def test_rounds_that_stop_leave_each_agent_its_best_path_against_the_others(seed):
    # Rounds until none improves: then no agent has a better path against all the others'
    # paths (by brute force), also when the round skipped agents the others took nothing from.
    problem = _random_problem(seed, n_agents=3)
    try:
        result = plan_waitr(problem, iterations=50, max_orders=1, guard=False)
    except NoFeasiblePlanError:
        return
    cov = belief_coverage(problem)
    for a, agent in enumerate(problem.agents):
        tables = horizon_tables(problem, agent.speed_mps)
        others = [(problem.agents[b], p.nodes) for b, p in enumerate(result.agents) if b != a]
        view = cov.fork()
        for other, path in others:
            claim_path(view, other, path)
        current = agent_plan(problem, agent, result.agents[a].nodes, view, tables).score
        assert _brute_best(problem, agent, others) <= current + 1e-9


@pytest.mark.parametrize("seed", range(100, 110))
def test_the_better_of_both_orders_is_kept(seed):
    # Each order's team objective: the first agent's best path alone (the same dynamic
    # programme), then the second's best by brute force against it.
    problem = _random_problem(seed, n_agents=2)
    totals = []
    for first, second in (problem.agents, problem.agents[::-1]):
        try:
            path = plan_waitr(_solo(problem, first), **ONE_PASS).agents[0]
        except NoFeasiblePlanError:
            continue
        rest = _brute_best(problem, second, [(first, path.nodes)])
        if rest > -math.inf:
            totals.append(path.score + rest)
    if not totals:
        with pytest.raises(NoFeasiblePlanError):
            plan_waitr(problem)
        return
    team = sum(p.score for p in plan_waitr(problem, **ONE_PASS).agents)
    assert team == pytest.approx(max(totals), abs=1e-9)
    one_order = plan_waitr(problem, max_orders=1, **ONE_PASS) if len(totals) == 2 else None
    if one_order is not None:
        assert team >= sum(p.score for p in one_order.agents) - 1e-9


@pytest.mark.parametrize("seed", range(120, 126))
def test_more_agents_than_max_orders_allows_plan_in_one_order(seed):
    # 4 agents have 24 orders: more than the default 6, so only the default order is planned;
    # allowing all 24 can only raise the team objective.
    problem = _random_problem(seed, n_agents=4)
    try:
        one = plan_waitr(problem, max_orders=1, **ONE_PASS)
    except NoFeasiblePlanError:
        return
    assert plan_waitr(problem, **ONE_PASS) == one
    every = plan_waitr(problem, max_orders=24, **ONE_PASS)
    assert sum(p.score for p in every.agents) >= sum(p.score for p in one.agents) - 1e-9


def test_deterministic_and_cache_independent():
    # A uniform lattice with events on nodes is full of exact ties: results must still repeat.
    problem = lattice_problem(3)
    first = plan_waitr(problem, iterations=3)
    again = plan_waitr(problem, iterations=3)
    fresh = plan_waitr(lattice_problem(3), iterations=3)
    assert first == again == fresh
    assert plan_greedy(problem) == plan_greedy(lattice_problem(3))
