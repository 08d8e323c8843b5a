"""The greedy baselines on hand-checked lines (nodes 10 km apart, one hop per frame)."""

import networkx as nx
import numpy as np
import pytest

from app.errors import NoFeasiblePlanError
from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.models import Agent, Frame, Problem
from tests.planner.helpers import add_edge, events_at, line_problem, nodes_at


def _tie_problem(events_km: list[float]) -> Problem:
    # Bridge A at 0 km (index 0), waypoint B at +10 km (1), waypoint C at -20 km (2); radius 22,
    # so B and C are both in range of A. B sees [-12, 32] km, C sees [-42, 2] km, A sees nothing
    # at +25 or -35. Edges A-B 10 km and A-C 20 km, 20,000 s frames: both reachable in one frame.
    g = nx.DiGraph()
    add_edge(g, 0, 1, 10.0)
    add_edge(g, 0, 2, 20.0)
    nodes = nodes_at([0.0, 10.0, -20.0], ["bridge", "waypoint", "waypoint"])
    frames = [
        Frame(0, "t0", 20_000.0, g, np.zeros(3), events_at(events_km)),
        Frame(1, "t1", 20_000.0, g, np.zeros(3), np.zeros((0, 2))),
    ]
    return Problem(nodes, frames, [Agent("a", 0, 1.0, 22.0)])


def test_ties_go_to_the_nearest():
    # One event at +25 (B's) and one at -35 (C's): rho(B) = rho(C) = 1, B is nearer (10 km).
    assert plan_greedy(_tie_problem([25.0, -35.0])).agents[0].nodes == [0, 1]
    assert plan_greedy_reachable(_tie_problem([25.0, -35.0])).agents[0].nodes == [0, 1]
    # Two events for C: the higher reward wins over the nearer node.
    assert plan_greedy(_tie_problem([25.0, -35.0, -35.0])).agents[0].nodes == [0, 2]


def test_moves_partway_along_the_shortest_path():
    # Line 0..4; nodes 0-2 bridges, 3-4 waypoints; radius 35; 1 event at node 3 in every frame.
    # From 0 the only waypoint in range is 3 (30 km): one hop per frame toward it, 0 -> 1 -> 2 -> 3.
    # At 1 and 2, waypoints 3 and 4 tie on reward and 3 is nearer; at 3 it stays.
    kinds = ["bridge", "bridge", "bridge", "waypoint", "waypoint"]
    problem = line_problem(5, [0], [[30.0]] * 5, radius_km=35.0, kinds=kinds)
    plan = plan_greedy(problem).agents[0]
    assert plan.nodes == [0, 1, 2, 3, 3]
    assert plan.expected_events == [1.0] * 5
    assert plan.distance_km == pytest.approx([0, 10, 10, 10, 0])
    # greedy-reachable: from 0 it reaches 0 and 1, both see the event (30 and 20 km): the tie
    # goes to the nearest, staying.
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 0, 0, 0, 0]


def test_stays_when_nothing_is_in_range():
    # Radius 4: the event at node 4 is out of range of the agent at 0 in every frame.
    problem = line_problem(5, [0], [[40.0]] * 3)
    assert plan_greedy(problem).agents[0].nodes == [0, 0, 0]
    # greedy-reachable looks only one hop (reach) ahead: still nothing rewarding reachable.
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 0, 0]


def test_greedy_reachable_goes_to_any_rewarding_node_in_reach():
    # Radius 4; bridge node 1 holds the event. greedy-reachable goes there; the paper's greedy
    # only considers waypoints in range (just node 0 itself, which sees nothing) and stays.
    kinds = ["waypoint", "bridge", "waypoint"]
    problem = line_problem(3, [0], [[10.0], []], kinds=kinds)
    assert plan_greedy_reachable(problem).agents[0].nodes == [0, 1]
    assert plan_greedy(problem).agents[0].nodes == [0, 0]


def test_fallbacks_next_candidate_stay_then_nearest_free():
    # Line 0..3, radius 4, greedy-reachable; 2 events at node 1 in frame 0. A at 0 and B at 2
    # both want node 1; A (first) takes it, B has no other candidate and stays at 2.
    problem = line_problem(4, [0, 2], [[10.0, 10.0], []])
    assert [p.nodes for p in plan_greedy_reachable(problem).agents] == [[0, 1], [2, 2]]
    # With (1, 2) blocked B cannot stay either: the nearest free reachable node is 3.
    problem = line_problem(4, [0, 2], [[10.0, 10.0], []], blocked={(1, 2)})
    assert [p.nodes for p in plan_greedy_reachable(problem).agents] == [[0, 1], [2, 3]]
    # And with 3 blocked too, nothing is free for B.
    problem = line_problem(4, [0, 2], [[10.0, 10.0], []], blocked={(1, 2), (1, 3)})
    with pytest.raises(NoFeasiblePlanError):
        plan_greedy_reachable(problem)


def test_blocked_target_falls_back_to_the_next_candidate():
    # Agent at 2, radius 12: waypoints 1, 2, 3 in range. Frame 0: 2 events at 5 km (node 1 sees
    # them, node 2 does not: 15 km), 1 event at 35 km (node 3 only). Best is 1, blocked at k = 1,
    # so the next candidate, 3.
    problem = line_problem(5, [2], [[5.0, 5.0, 35.0], []], radius_km=12.0, blocked={(1, 1)})
    assert plan_greedy(problem).agents[0].nodes == [2, 3]


def test_score_uses_the_waitr_objective():
    # Node 0 is a bridge, node 1 a waypoint; radius 15; 1 event at node 1 in frames 0 and 1.
    # Greedy moves 0 -> 1 (the only waypoint in range with a reward). Node 0 sees the event too
    # (10 km), so S = 1 (k = 0) + g * c0 * 1 - lam * 10 km = 1 + 0.81 - 0.1.
    problem = line_problem(
        3, [0], [[10.0], [10.0]], radius_km=15.0, kinds=["bridge", "waypoint", "bridge"]
    )
    plan = plan_greedy(problem).agents[0]
    assert plan.nodes == [0, 1]
    assert plan.score == pytest.approx(1.0 + 0.81 - 0.1)
    assert plan.expected_events == [1.0, 1.0]


def test_follows_the_papers_rules_frame_by_frame():
    # Seven waypoints 10 km apart (0..60 km), the agent at node 3, radius 12 km: in range are the
    # waypoints 0 or 10 km away. Frame by frame (the decision at frame k uses frame k's events):
    # k=0: one event at 40 km: rho(3) = rho(4) = 1, rho(2) = 0; the tie goes to the nearest,
    #      node 3 itself: stay.
    # k=1: events at 50 and 51 km: rho(4) = 2 (10 and 11 km), rho(3) = rho(2) = 0: go to 4.
    # k=2: one event at 20 km: from 4, rho(3) = 1, rho(4) = rho(5) = 0: back to 3.
    # k=3: the last frame: no decision left.
    problem = line_problem(
        7, [3], [[40.0], [50.0, 51.0], [20.0], [0.0]], radius_km=12.0, kinds=["waypoint"] * 7
    )
    plan = plan_greedy(problem).agents[0]
    assert plan.nodes == [3, 3, 4, 3]
    # What it observes where it is: 1 (40 km from 30), 0 (at 30, events 20+ km away), 0, 0.
    assert plan.expected_events == [1.0, 0.0, 0.0, 0.0]
    assert plan.distance_km == pytest.approx([0.0, 0.0, 10.0, 10.0])
