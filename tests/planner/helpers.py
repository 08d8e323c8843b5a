"""Builders of tiny hand-checkable planning problems (nodes on the equator, x km east of 0 E),
random small problems, and the independent checks (networkx moves, brute force) tests share."""

import itertools
import math

import networkx as nx
import numpy as np
import pytest

from app.geo import EARTH_RADIUS_KM
from app.planner.models import Agent, Frame, Node, PlanResult, Problem
from app.planner.movement import entry, reach_table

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


def lattice_graph(n_side: int, *, nodes_first: bool = False) -> nx.DiGraph:
    """An n_side x n_side 8-neighbour lattice, 10 km apart (diagonals 10 * sqrt 2), edges both
    ways; nodes_first adds the nodes 0..n-1 in order before the edges."""
    g = nx.DiGraph()
    if nodes_first:
        g.add_nodes_from(range(n_side * n_side))
    for y in range(n_side):
        for x in range(n_side):
            for dx, dy in ((1, 0), (0, 1), (1, 1), (-1, 1)):
                if 0 <= x + dx < n_side and 0 <= y + dy < n_side:
                    add_edge(
                        g, y * n_side + x, (y + dy) * n_side + x + dx, 10.0 * math.hypot(dx, dy)
                    )
    return g


def lattice_nodes(n_side: int) -> list[Node]:
    """The lattice's nodes, row-major, 0.09 degree apart."""
    return [
        Node(f"n{i}", (i // n_side) * 0.09, (i % n_side) * 0.09) for i in range(n_side * n_side)
    ]


def lattice_problem(
    seed: int, n_side: int = 6, horizon: int = 3, n_agents: int = 3, n_blocked: int = 0
) -> Problem:
    """Agents on an n_side x n_side 8-neighbour lattice 10 km apart; 8 events per frame, each on a
    random node (so many nodes tie); 15,000 s frames at 1 m/s: one step, straight or diagonal."""
    rng = np.random.default_rng(seed)
    g = lattice_graph(n_side)
    n = n_side * n_side
    nodes = lattice_nodes(n_side)
    frames = []
    for k in range(horizon + 1):
        on = rng.integers(n, size=8)
        events = np.array([(nodes[i].lat, nodes[i].lon) for i in on])
        frames.append(Frame(k, f"t{k}", 15_000.0, g, np.zeros(n), events))
    starts = rng.choice(n, size=n_agents, replace=False)
    agents = [Agent(f"a{i}", int(s), 1.0, 12.0) for i, s in enumerate(starts)]
    blocked = {(int(rng.integers(1, horizon + 1)), int(rng.integers(n))) for _ in range(n_blocked)}
    return Problem(nodes, frames, agents, blocked=blocked)


def iterating_helps_problem() -> Problem:
    """Nodes 0 (Y), 1 (A's start), 2 (X), 3 (B's start, no edges: B can only stay); radius 6,
    c0 = 1. Frame 1: 2 events at 25 km (seen from X and from B), 1 at X, 2 at Y."""
    g = nx.DiGraph()
    g.add_nodes_from(range(4))
    add_edge(g, 0, 1, 10.0)
    add_edge(g, 1, 2, 10.0)
    nodes = [Node(f"n{i}", *at_km(10.0 * i)) for i in range(4)]
    events = np.array([at_km(x) for x in (25.0, 25.0, 20.0, 0.0, 0.0)])
    frames = [
        Frame(0, "t0", 10_000.0, g, np.zeros(4), np.zeros((0, 2))),
        Frame(1, "t1", 10_000.0, g, np.zeros(4), events),
    ]
    agents = [Agent("A", 1, 1.0, 6.0), Agent("B", 3, 1.0, 6.0)]
    return Problem(nodes, frames, agents, confidence_decay=1.0)


def assert_legal(
    problem: Problem, result: PlanResult, *, planner: str | None = None, exposure: bool = False
) -> None:
    """Moves within each frame's reach table, no blocked node (k >= 1), one agent per node;
    planner: also the result's planner name; exposure: also each move's hazard exposure."""
    horizon = len(problem.frames) - 1
    if planner is not None:
        assert result.planner == planner
    assert [p.agent_id for p in result.agents] == [a.id for a in problem.agents]
    for agent, plan in zip(problem.agents, result.agents, strict=True):
        assert plan.nodes[0] == agent.start
        assert len(plan.nodes) == len(plan.expected_events) == horizon + 1
        assert plan.distance_km[0] == plan.hazard_exposure[0] == 0.0
        for k in range(horizon):
            table = reach_table(problem, k, agent.speed_mps)
            e = entry(table, plan.nodes[k], plan.nodes[k + 1])
            assert e >= 0, "a move beyond the frame's reach"
            assert plan.distance_km[k + 1] == pytest.approx(table.distance_km[e])
            if exposure:
                assert plan.hazard_exposure[k + 1] == pytest.approx(table.hazard_exposure[e])
        for k in range(1, horizon + 1):
            assert (k, plan.nodes[k]) not in problem.blocked
    for k in range(horizon + 1):
        at_k = [p.nodes[k] for p in result.agents]
        assert len(set(at_k)) == len(at_k), f"two agents share a node at frame {k}"


# --- random small graphs and brute force ---------------------------------------------------------


def haversine(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Great-circle distance in km, written out independently of app.geo."""
    la1, lo1, la2, lo2 = map(math.radians, (*a, *b))
    h = (
        math.sin((la2 - la1) / 2) ** 2
        + math.cos(la1) * math.cos(la2) * math.sin((lo2 - lo1) / 2) ** 2
    )
    return 2 * EARTH_RADIUS_KM * math.asin(math.sqrt(h))


def random_graph_problem(
    seed: int,
    n_agents: int,
    *,
    n: int,
    span: float,
    edge_p: float,
    n_blocked: int,
    sparse_hazards: bool,
    recovery: bool,
    beta: bool,
) -> Problem:
    """n nodes within span degrees, T = 3, a random graph per frame (each pair an edge with
    probability edge_p, 1 to 1.3 x the great circle), 3 to 11 events a frame, n_blocked random
    reservations, random lam, mu, gamma (and beta if beta).
    sparse_hazards: edge exposure and node hazard U(0, 1) on about 30 % (else U(0, 0.5) edge
    exposure, U(0, 0.3) node hazard everywhere). recovery: each agent gets a recovery node
    (80 %) and an endurance of 0.3 to 1.1 x the horizon's time (70 %)."""
    rng = np.random.default_rng(seed)
    horizon = 3
    pos = rng.uniform(0, span, size=(n, 2))
    nodes = [Node(f"n{i}", float(p[0]), float(p[1])) for i, p in enumerate(pos)]
    frames = []
    for k in range(horizon + 1):
        g = nx.DiGraph()
        g.add_nodes_from(range(n))
        for a, b in itertools.combinations(range(n), 2):
            if rng.random() < edge_p:
                km = haversine(pos[a], pos[b]) * rng.uniform(1.0, 1.3)
                current = rng.uniform(-0.8, 0.8)
                if sparse_hazards:
                    exposure = rng.uniform(0, 1) * (rng.random() < 0.3)
                else:
                    exposure = rng.uniform(0, 0.5)
                add_edge(g, a, b, km, current=current, exposure=exposure)
        events = rng.uniform(0, span, size=(int(rng.integers(3, 12)), 2))
        duration = float(rng.uniform(8_000, 40_000))
        if sparse_hazards:
            hazard = rng.uniform(0, 1, n) * (rng.random(n) < 0.3)
        else:
            hazard = rng.uniform(0, 0.3, n)
        frames.append(Frame(k, f"t{k}", duration, g, hazard, events))
    starts = rng.choice(n, size=n_agents, replace=False)
    if recovery:
        total = sum(f.duration_s for f in frames[:-1])
        recoveries = rng.choice(n, size=n_agents, replace=False)
        agents = []
        for i, s in enumerate(starts):
            home = int(recoveries[i]) if rng.random() < 0.8 else None
            endurance = float(rng.uniform(0.3, 1.1) * total) if rng.random() < 0.7 else None
            agents.append(
                Agent(
                    f"a{i}",
                    int(s),
                    float(rng.uniform(0.6, 1.5)),
                    float(rng.uniform(8, 20)),
                    recovery=home,
                    endurance_s=endurance,
                )
            )
    else:
        agents = [
            Agent(f"a{i}", int(s), float(rng.uniform(0.6, 1.5)), float(rng.uniform(8, 20)))
            for i, s in enumerate(starts)
        ]
    blocked = {(int(rng.integers(1, horizon + 1)), int(rng.integers(n))) for _ in range(n_blocked)}
    weights = {"lam": float(rng.uniform(0, 0.05))}
    if beta:
        weights["beta"] = float(rng.uniform(0, 1))
    weights["mu"] = float(rng.uniform(0, 5))
    weights["gamma"] = float(rng.uniform(0.5, 1.0))
    return Problem(nodes, frames, agents, blocked=blocked, **weights)


def shortest_time_moves(
    problem: Problem, agent: Agent, k: int
) -> dict[int, dict[int, tuple[float, float]]]:
    """networkx's independent answer: i -> {j: (distance, exposure)} of shortest-time moves."""
    frame = problem.frames[k]
    g = frame.graph

    def weight(u, v, d):
        ground = agent.speed_mps + d["current_along_mps"]
        return d["distance_km"] * 1000.0 / ground if ground > 0 else None

    out = {}
    for i in g.nodes:
        times, paths = nx.single_source_dijkstra(g, i, weight=weight)
        out[i] = {}
        for j, t in times.items():
            if t <= frame.duration_s:
                legs = list(itertools.pairwise(paths[j]))
                out[i][j] = (
                    sum(g.edges[e]["distance_km"] for e in legs),
                    sum(g.edges[e]["hazard_exposure"] for e in legs),
                )
    return out


def last_k(problem: Problem, agent: Agent) -> int:
    """K written out independently: the last k whose elapsed time fits the endurance."""
    if agent.endurance_s is None:
        return len(problem.frames) - 1
    elapsed, last = 0.0, 0
    for k in range(1, len(problem.frames)):
        elapsed += problem.frames[k - 1].duration_s
        if elapsed <= agent.endurance_s:
            last = k
    return last


def legal_end(problem: Problem, agent: Agent, path: list[int]) -> bool:
    """The path stays put from K on, and stands on the recovery node (if any) there."""
    last = last_k(problem, agent)
    if any(node != path[last] for node in path[last:]):
        return False
    return agent.recovery is None or path[last] == agent.recovery


def brute_best(
    problem: Problem,
    agent: Agent,
    taken: list[tuple[Agent, list[int]]],
    *,
    recovery_rules: bool = True,
) -> float:
    """Best S(p) over every feasible path, given the agents already planned (taken); -inf if
    none. recovery_rules: also the end rules (legal_end) and the other agents' recovery nodes
    held from their K on."""
    horizon = len(problem.frames) - 1
    moves = [shortest_time_moves(problem, agent, k) for k in range(horizon)]
    blocked = set(problem.blocked) | {(k, p[k]) for _, p in taken for k in range(1, horizon + 1)}
    if recovery_rules:
        # Agents planned later hold their recovery nodes from their K on, whatever their path.
        for other in problem.agents:
            if other.id != agent.id and other.recovery is not None:
                blocked |= {
                    (k, other.recovery) for k in range(max(1, last_k(problem, other)), horizon + 1)
                }
    claimed = [set() for _ in problem.frames]
    for other, p in taken:
        for k, node in enumerate(p):
            node_pos = (problem.nodes[node].lat, problem.nodes[node].lon)
            for e, ev in enumerate(problem.frames[k].events):
                if haversine(node_pos, ev) <= other.observation_radius_km:
                    claimed[k].add(e)
    c0, g = problem.confidence_decay, problem.gamma

    def reward(k, node):
        node_pos = (problem.nodes[node].lat, problem.nodes[node].lon)
        w = sum(
            c0**k
            for e, ev in enumerate(problem.frames[k].events)
            if e not in claimed[k] and haversine(node_pos, ev) <= agent.observation_radius_km
        )
        return problem.alpha * w - problem.beta * problem.frames[k].node_hazard[node]

    best = -math.inf
    for tail in itertools.product(range(len(problem.nodes)), repeat=horizon):
        path = [agent.start, *tail]
        if recovery_rules and not legal_end(problem, agent, path):
            continue
        if any((k, path[k]) in blocked for k in range(1, horizon + 1)):
            continue
        if any(path[k + 1] not in moves[k][path[k]] for k in range(horizon)):
            continue
        s = sum(g**k * reward(k, path[k]) for k in range(horizon + 1))
        for k in range(horizon):
            d, x = moves[k][path[k]][path[k + 1]]
            s -= problem.lam * g**k * (d + problem.mu * x)
        best = max(best, s)
    return best
