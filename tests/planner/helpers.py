"""Builders of tiny hand-checkable planning problems: nodes on the equator, x km east of 0 E."""

import math

import networkx as nx
import numpy as np

from app.planner.geo import EARTH_RADIUS_KM
from app.planner.models import Agent, Frame, Node, Problem

# Along the equator a great-circle distance is exactly R * delta-longitude, so positions given
# in km east of (0, 0) have exactly the distances written in the tests.
KM_PER_DEGREE = EARTH_RADIUS_KM * math.pi / 180.0


def at_km(x_km: float) -> tuple[float, float]:
    """(lat, lon) of the point x_km east of (0, 0) on the equator."""
    return (0.0, x_km / KM_PER_DEGREE)


def nodes_at(xs_km: list[float], kinds: list[str] | None = None) -> list[Node]:
    """Nodes at the given km positions, all waypoints unless kinds says otherwise."""
    kinds = kinds or ["waypoint"] * len(xs_km)
    return [
        Node(f"n{i}", *at_km(x), kind=kind)
        for i, (x, kind) in enumerate(zip(xs_km, kinds, strict=True))
    ]


def events_at(xs_km: list[float]) -> np.ndarray:
    """Event rows (lat, lon) at the given km positions (repeat a position for several events)."""
    return np.array([at_km(x) for x in xs_km], dtype=float).reshape(-1, 2)


def add_edge(
    g: nx.DiGraph,
    a: int,
    b: int,
    km: float,
    *,
    current: float = 0.0,
    exposure: float = 0.0,
    both: bool = True,
) -> None:
    """Edge a -> b (and b -> a with the opposite current unless both is False)."""
    g.add_edge(a, b, distance_km=km, hazard_exposure=exposure, current_along_mps=current)
    if both:
        g.add_edge(b, a, distance_km=km, hazard_exposure=exposure, current_along_mps=-current)


def line_graph(n: int, spacing_km: float = 10.0) -> nx.DiGraph:
    """Nodes 0..n-1 in a line, spacing_km apart, edges both ways, no current, no hazard."""
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    for i in range(n - 1):
        add_edge(g, i, i + 1, spacing_km)
    return g


def frames_for(
    graph: nx.DiGraph,
    n: int,
    events_by_frame: list[list[float]],
    duration_s: float = 10_000.0,
    hazards: dict | None = None,
) -> list[Frame]:
    """One frame per entry of events_by_frame (km positions), all sharing one graph."""
    hazards = hazards or {}
    frames = []
    for k, xs in enumerate(events_by_frame):
        hazard = np.zeros(n)
        for node, h in hazards.get(k, {}).items():
            hazard[node] = h
        frames.append(
            Frame(k, f"2024-01-0{k + 1}T00:00:00Z", duration_s, graph, hazard, events_at(xs))
        )
    return frames


def line_problem(
    n: int,
    starts: list[int],
    events_by_frame: list[list[float]],
    *,
    radius_km: float = 4.0,
    speed: float = 1.0,
    duration_s: float = 10_000.0,
    kinds: list[str] | None = None,
    hazards: dict | None = None,
    **options,
) -> Problem:
    """Agents on a line of n nodes 10 km apart: at 1 m/s and 10,000 s frames, one hop per frame."""
    graph = line_graph(n)
    agents = [Agent(f"a{i}", s, speed, radius_km) for i, s in enumerate(starts)]
    return Problem(
        nodes=nodes_at([10.0 * i for i in range(n)], kinds),
        frames=frames_for(graph, n, events_by_frame, duration_s, hazards),
        agents=agents,
        **options,
    )


def lattice_problem(
    seed: int, n_side: int = 6, horizon: int = 3, n_agents: int = 3, n_blocked: int = 0
) -> Problem:
    """Agents on an n_side x n_side 8-neighbour lattice 10 km apart; 8 events per frame, each on a
    random node (so many nodes tie); 15,000 s frames at 1 m/s: one step, straight or diagonal."""
    rng = np.random.default_rng(seed)
    g = nx.DiGraph()
    for y in range(n_side):
        for x in range(n_side):
            for dx, dy in ((1, 0), (0, 1), (1, 1), (-1, 1)):
                if 0 <= x + dx < n_side and 0 <= y + dy < n_side:
                    add_edge(
                        g, y * n_side + x, (y + dy) * n_side + x + dx, 10.0 * math.hypot(dx, dy)
                    )
    n = n_side * n_side
    nodes = [Node(f"n{i}", (i // n_side) * 0.09, (i % n_side) * 0.09) for i in range(n)]
    frames = []
    for k in range(horizon + 1):
        on = rng.integers(n, size=8)
        events = np.array([(nodes[i].lat, nodes[i].lon) for i in on])
        frames.append(Frame(k, f"t{k}", 15_000.0, g, np.zeros(n), events))
    starts = rng.choice(n, size=n_agents, replace=False)
    agents = [Agent(f"a{i}", int(s), 1.0, 12.0) for i, s in enumerate(starts)]
    blocked = {(int(rng.integers(1, horizon + 1)), int(rng.integers(n))) for _ in range(n_blocked)}
    return Problem(nodes, frames, agents, blocked=blocked)
