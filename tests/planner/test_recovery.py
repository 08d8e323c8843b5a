"""Recovery points and endurance: hand-checked lines (10 km apart, one hop per 10,000 s frame)
and WAITR against brute force on small random graphs."""

import math

import pytest

from app.errors import InvalidRequestError, NoFeasiblePlanError
from app.planner import run_planner
from app.planner.checks import blocked_masks, last_step, recovery_masks
from app.planner.coverage import belief_coverage
from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.metrics import evaluate
from app.planner.models import Agent, Problem
from app.planner.movement import entry, horizon_tables, reach_table
from app.planner.waitr import best_path, plan_waitr
from tests.planner.helpers import brute_best, legal_end, line_problem, random_graph_problem

GREEDIES = ["greedy", "greedy-reachable"]
# The planners of this file's rules (the oracle's MILP takes them up separately).
PLANNERS = ["waitr", *GREEDIES]


def _with(problem: Problem, **fields) -> Problem:
    """The problem with every agent given the same recovery / endurance fields."""
    problem.agents = [Agent(**{**a.__dict__, **fields}) for a in problem.agents]
    return problem


# --- the rules on lines -------------------------------------------------------------------------


def test_recovery_forces_the_last_step():
    # Agent at 2, T = 2, 2 events at node 4 in frame 2: free, WAITR walks there. Recovery 0:
    # the only way to stand on 0 at k = 2 is 2, 1, 0 (nothing seen): S = -0.01 * 10 * (1 + 0.9).
    events = [[], [], [40.0, 40.0]]
    assert plan_waitr(line_problem(5, [2], events)).agents[0].nodes == [2, 3, 4]
    problem = _with(line_problem(5, [2], events), recovery=0)
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == [2, 1, 0]
    assert plan.score == pytest.approx(-0.19)
    for name in GREEDIES:
        assert run_planner(problem, name).agents[0].nodes == [2, 1, 0], name


def test_without_endurance_the_agent_may_leave_and_come_back():
    # Recovery at the start 0, T = 2, 1 event at node 1 in frame 1: out and back,
    # S = 0.9 * 0.9 - 0.01 * 10 * 1.9 = 0.62.
    problem = _with(line_problem(3, [0], [[], [10.0], []]), recovery=0)
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == [0, 1, 0]
    assert plan.score == pytest.approx(0.62)


@pytest.mark.parametrize(
    ("endurance_s", "last", "nodes", "cost"),
    [
        (None, 3, [2, 2, 3, 3], 0.09),  # free: move as late as possible (lam * 10 * 0.9)
        (20_000.0, 2, [2, 2, 3, 3], 0.09),  # K = 2 exactly (elapsed 20,000 s): same
        (15_000.0, 1, [2, 3, 3, 3], 0.1),  # K = 1: the move must happen at k = 0
        (5_000.0, 0, [2, 2, 2, 2], None),  # K = 0: no move at all, nothing seen
    ],
)
def test_endurance_truncates(endurance_s, last, nodes, cost):
    # Agent at 2, T = 3; 3 events at node 3 in frames 2 and 3. Elapsed at k: 0, 1e4, 2e4, 3e4 s.
    # Seen from node 3: 0.81 * 0.81 * 3 + 0.729 * 0.729 * 3 = 3.562623.
    problem = _with(line_problem(5, [2], [[], [], [30.0] * 3, [30.0] * 3]), endurance_s=endurance_s)
    assert last_step(problem, problem.agents[0]) == last
    plan = plan_waitr(problem).agents[0]
    assert plan.nodes == nodes
    assert plan.score == pytest.approx(0.0 if cost is None else 3.562623 - cost)


def test_greedy_moves_stop_after_the_endurance():
    # Frame k has an event at node k + 1: greedy-reachable follows it, one hop per frame,
    # until K = 2 (endurance 20,000 s), then stays.
    events = [[10.0 * (k + 1)] for k in range(5)]
    problem = line_problem(5, [0], events)
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 1, 2, 3, 4]
    problem = _with(line_problem(5, [0], events), endurance_s=20_000.0)
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 1, 2, 2, 2]


def test_recovered_agent_stays_and_still_observes():
    # Agent at 2, recovery 0 by K = 2 (endurance 20,000 s), T = 4. Node 4 tempts in frames 3, 4
    # (out of reach in time); node 0 has 1 event in frames 3 and 4, seen while waiting there:
    # S = 0.9^6 + 0.9^8 - 0.01 * 10 * 1.9 = 0.77190821.
    events = [[], [], [], [0.0, 40.0, 40.0], [0.0, 40.0, 40.0]]
    problem = _with(line_problem(5, [2], events), recovery=0, endurance_s=20_000.0)
    result = plan_waitr(problem)
    assert result.agents[0].nodes == [2, 1, 0, 0, 0]
    assert result.agents[0].score == pytest.approx(0.77190821)
    assert evaluate(problem, result).covered == 2
    for name in GREEDIES:
        assert run_planner(problem, name).agents[0].nodes == [2, 1, 0, 0, 0], name


def test_zero_endurance_on_the_recovery_node_stays():
    problem = _with(line_problem(3, [1], [[], [0.0], [0.0]]), recovery=1, endurance_s=0.0)
    for name in PLANNERS:
        assert run_planner(problem, name).agents[0].nodes == [1, 1, 1], name


@pytest.mark.parametrize("name", PLANNERS)
def test_unreachable_recovery_is_an_invalid_request(name):
    # Recovery 4 hops away but K = 1 (endurance 18,000 s = 5 h).
    problem = _with(line_problem(5, [0], [[], [], []]), recovery=4, endurance_s=18_000.0)
    with pytest.raises(InvalidRequestError) as info:
        run_planner(problem, name)
    assert info.value.message == (
        "agent a0 cannot reach its recovery point within its endurance of 5 h"
    )
    # No endurance, T = 2: node 2 is two hops away, but node 1 is reserved at k = 1.
    problem = _with(line_problem(5, [0], [[], [], []], blocked={(1, 1)}), recovery=2)
    with pytest.raises(InvalidRequestError) as info:
        run_planner(problem, name)
    assert "agent a0 cannot reach its recovery point" in info.value.message
    assert "end of the horizon (5.55556 h)" in info.value.message


def test_greedy_returns_in_time():
    # Line 0..6, radius 35 km, one event at 47 km in every frame, recovery 0, T = 4.
    # Free, the paper's greedy heads for waypoint 2 (the nearest of the rewarding ones in range,
    # 2 and 3) and sits there: 0, 1, 2, 2, 2. Staying at 2 at k = 3 would leave 2 hops for 1
    # frame, so it turns back: 0, 1, 2, 1, 0.
    events = [[47.0]] * 5
    assert plan_greedy(line_problem(7, [0], events, radius_km=35.0)).agents[0].nodes == [
        0,
        1,
        2,
        2,
        2,
    ]
    problem = _with(line_problem(7, [0], events, radius_km=35.0), recovery=0)
    assert plan_greedy(problem).agents[0].nodes == [0, 1, 2, 1, 0]


def test_greedy_reachable_returns_by_the_shortest_way():
    # Frame k has an event at node k + 1, radius 4 km. Recovery 0, no endurance (T = 4): out to
    # 2, then back, 0, 1, 2, 1, 0. With endurance 30,000 s (K = 3): at 1 (k = 1) going on to 2
    # would leave 2 hops for 1 frame, so home at once (earliest arrival, 0 at k = 2), then it
    # waits: nothing rewarding is within reach and leaving could not come back by K.
    events = [[10.0 * (k + 1)] for k in range(5)]
    problem = _with(line_problem(5, [0], events), recovery=0)
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 1, 2, 1, 0]
    problem = _with(line_problem(5, [0], events), recovery=0, endurance_s=30_000.0)
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 1, 0, 0, 0]


@pytest.mark.parametrize("name", PLANNERS)
def test_others_keep_off_a_recovery_node(name):
    # Line 0..2: A at 0, B at 2 with recovery 1 (T = 1, so B stands on 1 at k = 1). Node 1 has
    # 3 events in frames 0 and 1 (radius 4: only node 1 sees them): A alone would go there too,
    # but B must, so A stays.
    problem = line_problem(3, [0, 2], [[10.0] * 3, [10.0] * 3])
    problem.agents = [problem.agents[0], Agent("a1", 2, 1.0, 4.0, recovery=1)]
    a, b = run_planner(problem, name).agents
    assert (a.nodes, b.nodes) == ([0, 0], [2, 1])


@pytest.mark.parametrize(
    "fields",
    [
        {"recovery": 9},
        {"recovery": -1},
        {"recovery": True},
        {"recovery": 1.0},
        {"endurance_s": -1.0},
        {"endurance_s": math.nan},
        {"endurance_s": math.inf},
    ],
)
def test_bad_recovery_fields(fields):
    with pytest.raises(InvalidRequestError):
        plan_waitr(_with(line_problem(3, [0], [[], []]), **fields))


def test_two_agents_cannot_share_a_recovery_node():
    problem = _with(line_problem(3, [0, 2], [[], []]), recovery=1)
    with pytest.raises(InvalidRequestError) as info:
        plan_waitr(problem)
    assert "a0" in info.value.message and "a1" in info.value.message


# --- brute force on random small graphs ---------------------------------------------------------


def _random_problem(seed: int, n_agents: int = 1) -> Problem:
    return random_graph_problem(
        seed,
        n_agents,
        n=7,
        span=0.3,
        edge_p=0.55,
        n_blocked=2,
        sparse_hazards=False,
        recovery=True,
        beta=False,
    )


def _check_legal(problem: Problem, agent: Agent, nodes: list[int]) -> None:
    assert nodes[0] == agent.start
    assert legal_end(problem, agent, nodes)
    for k in range(len(nodes) - 1):
        assert entry(reach_table(problem, k, agent.speed_mps), nodes[k], nodes[k + 1]) >= 0
        assert (k + 1, nodes[k + 1]) not in problem.blocked


def _infeasible_error(agent: Agent) -> type[Exception]:
    return InvalidRequestError if agent.recovery is not None else NoFeasiblePlanError


@pytest.mark.parametrize("seed", range(60))
def test_waitr_is_optimal_with_recovery_and_endurance(seed):
    problem = _random_problem(seed)
    agent = problem.agents[0]
    best = brute_best(problem, agent, [])
    if best == -math.inf:
        for name in PLANNERS:
            with pytest.raises(_infeasible_error(agent)):
                run_planner(problem, name)
        return
    # The dynamic programme alone: the guard may swap in a greedy plan of lower score.
    plan = plan_waitr(problem, iterations=1, guard=False).agents[0]
    assert plan.score == pytest.approx(best, abs=1e-9)
    _check_legal(problem, agent, plan.nodes)
    # One agent alone: the greedies always find a legal end when one exists.
    for name in GREEDIES:
        _check_legal(problem, agent, run_planner(problem, name).agents[0].nodes)


@pytest.mark.parametrize("seed", range(200, 220))
def test_each_agent_in_turn_is_optimal_with_recovery(seed):
    problem = _random_problem(seed, n_agents=2)
    alone = {a.id: brute_best(problem, a, []) for a in problem.agents}
    first, second = sorted(problem.agents, key=lambda a: -alone[a.id])
    try:
        plans = {
            p.agent_id: p
            for p in plan_waitr(problem, max_orders=1, iterations=1, guard=False).agents
        }
    except (InvalidRequestError, NoFeasiblePlanError):
        if alone[first.id] == -math.inf or alone[second.id] == -math.inf:
            return
        # Both can make it alone: then the second cannot around the first's chosen path.
        index = problem.agents.index(first)
        blocked = recovery_masks(problem, blocked_masks(problem), index)
        tables = horizon_tables(problem, first.speed_mps)
        path = best_path(problem, first, belief_coverage(problem), tables, blocked)[1]
        assert brute_best(problem, second, [(first, path)]) == -math.inf
        return
    assert plans[first.id].score == pytest.approx(alone[first.id], abs=1e-9)
    best_second = brute_best(problem, second, [(first, plans[first.id].nodes)])
    assert plans[second.id].score == pytest.approx(best_second, abs=1e-9)
    for agent in problem.agents:
        _check_legal(problem, agent, plans[agent.id].nodes)
