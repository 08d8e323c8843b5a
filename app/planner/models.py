"""Plain data the planners take and return: no I/O, no store, no HTTP."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import networkx as nx


@dataclass(frozen=True)
class Node:
    """A vertex of the movement graph: a waypoint or a bridge node, fixed for the data set."""

    id: str
    lat: float
    lon: float
    kind: str = "waypoint"  # "waypoint" or "bridge"


@dataclass
class Frame:
    """One time frame of the horizon: its movement graph, hazards and true events.

    graph is directed, keyed by node index; each edge a -> b carries distance_km,
    hazard_exposure (severity x km) and current_along_mps (mean current along a -> b; the
    edge b -> a carries its negative). Travel time for speed v is distance / (v + current),
    and an edge with v + current <= 0 cannot be traversed. edge_rows may stand in for graph:
    the same directed edges as an (E, 5) array of (a, b, distance_km, hazard_exposure,
    current_along_mps), each (a, b) once. The service keeps its prepared frames so (1.2 MB for
    a demo frame's 28,946 edges, against about 9 MB as a DiGraph by tracemalloc);
    movement_graph() gives either as a DiGraph.
    """

    index: int
    time: str  # ISO 8601 UTC of the frame's stamp
    duration_s: float  # time until the next frame: how long an agent has to move on
    graph: nx.DiGraph | None
    node_hazard: np.ndarray  # hazard severity in [0, 1] at each node, shape (n_nodes,)
    events: np.ndarray  # true events of the frame as (lat, lon) rows, shape (n_events, 2)
    edge_rows: np.ndarray | None = None

    def movement_graph(self) -> nx.DiGraph:
        """The frame's movement graph as a DiGraph (built from edge_rows when it has no graph)."""
        if self.graph is not None:
            return self.graph
        # The service plans from edge_rows: networkx (0.2 s to import) loads where a graph is
        # asked for.
        import networkx as nx

        graph = nx.DiGraph()
        graph.add_nodes_from(range(len(self.node_hazard)))
        for a, b, dist, exposure, along in self.edge_rows.tolist():
            attrs = {"distance_km": dist, "hazard_exposure": exposure, "current_along_mps": along}
            graph.add_edge(int(a), int(b), **attrs)
        return graph


@dataclass(frozen=True)
class Agent:
    """An AUV to plan for, already placed on a start node.

    recovery and endurance_s (both optional) end the agent's mission. Let K be the last k whose
    travel time sum(duration_s of frames 0..k-1) is at most endurance_s (K = T without one).
    The agent moves only up to k = K and then stays where it is for the remaining frames; with a
    recovery node it must stand there at k = K (so, without an endurance, at k = T). While it
    stays it keeps its node and its observations count like any other step's, so the planner's
    scores and app.planner.metrics see the same positions.
    """

    id: str
    start: int  # node index
    speed_mps: float
    observation_radius_km: float = 55.6
    recovery: int | None = None  # node index where the plan must end
    endurance_s: float | None = None  # seconds after frame 0's time the agent can move for


@dataclass
class Problem:
    """A planning problem over frames k = 0..T (T = len(frames) - 1).

    blocked holds (k, node) pairs that other plans reserve; claimed[k] holds indices of frame
    k's events that other plans already cover, so they are worth nothing here. claims holds
    (k, lat, lon, radius_km) positions other plans hold: the events of frame k within radius_km
    of one are claimed too (this works for any predictor's believed events, not only frame k's).
    """

    nodes: list[Node]
    frames: list[Frame]
    agents: list[Agent]
    blocked: set[tuple[int, int]] = field(default_factory=set)
    claimed: dict[int, set[int]] = field(default_factory=dict)
    gamma: float = 0.9
    lam: float = 0.01  # per km travelled
    alpha: float = 1.0
    beta: float = 1.0
    mu: float = 10.0  # km of weight per unit of hazard exposure
    predictor: str = "forecast"
    confidence_decay: float = 0.9
    # Shortest-travel-time tables by (frame index, speed) and coverage matrices, filled by the
    # planner; the caller may keep this dict across requests while the graph version and node
    # set are unchanged.
    reach_cache: dict = field(default_factory=dict)
    claims: list[tuple[int, float, float, float]] = field(default_factory=list)
    # True events of the frame before frames[0] as (lat, lon) rows, for the "ted" predictor's
    # trend; None when there is no such frame (ted then equals persistence).
    previous_events: np.ndarray | None = None
    # The target set of ALGORITHMS.md: the events worth observing. None counts every event
    # (target "all"); otherwise (lat, lon) rows of the top-K waypoints (target "waypoints"),
    # and an event counts when it lies within target_radius_km of one of them. Every planner
    # and the optimum value only these events, so they all pursue one objective.
    targets: np.ndarray | None = None
    target_radius_km: float = 55.6
    # True events of earlier frames, oldest first, ending with the frame before frames[0]
    # (the "blend" predictor's climatology); empty when none are known.
    history: list[np.ndarray] = field(default_factory=list)
    # The "forecast" predictor's error at one frame of lead, in km (0: a perfect forecast);
    # see predictors.forecast for the error model.
    forecast_error_km: float = 0.0


@dataclass
class AgentPlan:
    """One agent's path: a node index per frame k = 0..T, with what it expects and risks."""

    agent_id: str
    nodes: list[int]
    expected_events: list[float]  # the planner's belief per step (confidence-weighted)
    hazard_exposure: list[float]  # exposure of the move into each step (0.0 at k = 0)
    distance_km: list[float]  # length of the move into each step (0.0 at k = 0)
    score: float  # the objective S(p) of ALGORITHMS.md for this path


@dataclass
class PlanResult:
    """The planner's answer for all agents, in the order they were given."""

    planner: str
    agents: list[AgentPlan]
    # What the planner reports about its own run (the oracle: objective, bound, gap, status,
    # seconds); not part of the plan, so results compare equal without it.
    stats: dict = field(default_factory=dict, compare=False)
