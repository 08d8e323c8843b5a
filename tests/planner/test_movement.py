"""Reach tables: shortest travel times within a frame, currents, speed limits, paths, caching."""

import networkx as nx
import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.planner.models import Agent, Frame, Problem
from app.planner.movement import (
    build_reach_table,
    entry,
    farthest_toward,
    move_path,
    reach_table,
)
from tests.planner.helpers import add_edge, frames_for, line_graph, nodes_at


def _frame(graph: nx.DiGraph, n: int, duration_s: float = 10_000.0) -> Frame:
    return Frame(0, "2024-01-01T00:00:00Z", duration_s, graph, np.zeros(n), np.zeros((0, 2)))


def test_one_hop_per_frame_on_the_line_boundary_included():
    # 10 km at 1 m/s takes exactly 10,000 s = the frame's duration: reachable (<=), two hops not.
    table = build_reach_table(_frame(line_graph(5), 5), 5, 1.0)
    assert table.reachable(0).tolist() == [0, 1]
    assert table.reachable(2).tolist() == [1, 2, 3]
    e = entry(table, 2, 3)
    assert table.time_s[e] == pytest.approx(10_000.0)
    assert table.distance_km[e] == pytest.approx(10.0)
    assert entry(table, 0, 2) == -1


def test_current_makes_an_edge_one_way():
    # 0 -> 1 against a 1 m/s current at 1 m/s: ground speed 0, not traversable. 1 -> 0 with the
    # current: ground speed 2 m/s, 10 km in 5,000 s.
    g = nx.DiGraph()
    add_edge(g, 0, 1, 10.0, current=-1.0)
    table = build_reach_table(_frame(g, 2), 2, 1.0)
    assert table.reachable(0).tolist() == [0]
    assert table.reachable(1).tolist() == [0, 1]
    assert table.time_s[entry(table, 1, 0)] == pytest.approx(5_000.0)


def test_too_slow_to_reach_within_the_frame():
    # 10 km at 0.5 m/s takes 20,000 s > 10,000 s: only staying; with 20,000 s frames it fits.
    g = line_graph(2)
    assert build_reach_table(_frame(g, 2), 2, 0.5).reachable(0).tolist() == [0]
    assert build_reach_table(_frame(g, 2, 20_000.0), 2, 0.5).reachable(0).tolist() == [0, 1]


def test_staying_is_always_an_entry_even_isolated_and_with_zero_duration():
    g = nx.DiGraph()
    g.add_nodes_from(range(3))
    table = build_reach_table(_frame(g, 3, 0.0), 3, 1.0)
    for i in range(3):
        assert table.reachable(i).tolist() == [i]
        assert table.distance_km[entry(table, i, i)] == 0.0
    assert move_path(table, 1, 1) == [1]


def test_shortest_time_path_not_shortest_distance_and_its_sums():
    # 0 -> 2 directly: 20 km against a 0.5 m/s current = 20,000/0.5 = 40,000 s. Via 1: two
    # 12 km edges with no current, 24,000 s. The faster path is the longer one (24 km), and its
    # exposure (1 + 2) is summed along it.
    g = nx.DiGraph()
    add_edge(g, 0, 2, 20.0, current=-0.5, both=False)
    add_edge(g, 0, 1, 12.0, exposure=1.0, both=False)
    add_edge(g, 1, 2, 12.0, exposure=2.0, both=False)
    table = build_reach_table(_frame(g, 3, 50_000.0), 3, 1.0)
    e = entry(table, 0, 2)
    assert table.time_s[e] == pytest.approx(24_000.0)
    assert table.distance_km[e] == pytest.approx(24.0)
    assert table.hazard_exposure[e] == pytest.approx(3.0)
    assert move_path(table, 0, 2) == [0, 1, 2]
    with pytest.raises(InvalidRequestError):
        move_path(table, 2, 0)


def test_farthest_toward_moves_partway_along_the_shortest_path():
    # Target 4 is 4 hops away; one hop fits in a frame, so the farthest node toward it is 1.
    table = build_reach_table(_frame(line_graph(5), 5), 5, 1.0)
    assert farthest_toward(table, 0, 4) == 1
    assert farthest_toward(table, 0, 1) == 1
    g = line_graph(3)
    g.remove_edge(1, 2)
    assert farthest_toward(build_reach_table(_frame(g, 3), 3, 1.0), 0, 2) is None


def test_matches_networkx_on_random_graphs():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = 12
        g = nx.DiGraph()
        g.add_nodes_from(range(n))
        for a in range(n):
            for b in range(a + 1, n):
                if rng.random() < 0.3:
                    add_edge(
                        g,
                        a,
                        b,
                        rng.uniform(1, 20),
                        current=rng.uniform(-1.2, 1.2),
                        exposure=rng.uniform(0, 2),
                    )
        table = build_reach_table(_frame(g, n, 25_000.0), n, 1.0)

        def weight(u, v, d):
            ground = 1.0 + d["current_along_mps"]
            return d["distance_km"] * 1000.0 / ground if ground > 0 else None

        for i in range(n):
            times = nx.single_source_dijkstra_path_length(g, i, weight=weight)
            expected = sorted(j for j, t in times.items() if t <= 25_000.0)
            assert table.reachable(i).tolist() == expected
            for j in expected:
                e = entry(table, i, j)
                assert table.time_s[e] == pytest.approx(times[j])
                path = move_path(table, i, j)
                assert path[0] == i and path[-1] == j
                legs = list(zip(path, path[1:], strict=False))
                assert table.distance_km[e] == pytest.approx(
                    sum(g.edges[u, v]["distance_km"] for u, v in legs)
                )
                assert table.hazard_exposure[e] == pytest.approx(
                    sum(g.edges[u, v]["hazard_exposure"] for u, v in legs)
                )


def test_tables_are_cached_by_frame_index_and_speed():
    graph = line_graph(3)
    problem = Problem(nodes_at([0, 10, 20]), frames_for(graph, 3, [[], []]), [Agent("a", 0, 1.0)])
    first = reach_table(problem, 0, 1.0)
    assert problem.reach_cache[(0, 1.0)] is first
    assert reach_table(problem, 0, 1.0) is first
    assert reach_table(problem, 0, 2.0) is not first


def test_bad_edges_are_invalid_requests():
    g = nx.DiGraph()
    g.add_edge(0, 1, distance_km=-1.0)
    with pytest.raises(InvalidRequestError):
        build_reach_table(_frame(g, 2), 2, 1.0)
    g = nx.DiGraph()
    g.add_edge(0, 5, distance_km=1.0)
    with pytest.raises(InvalidRequestError):
        build_reach_table(_frame(g, 2), 2, 1.0)
    g = nx.DiGraph()
    g.add_edge(0, 1)
    with pytest.raises(InvalidRequestError):
        build_reach_table(_frame(g, 2), 2, 1.0)
