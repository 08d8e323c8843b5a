"""Where an agent can be one frame later: shortest travel times within a frame, and their paths."""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from app.errors import InvalidRequestError
from app.planner.checks import last_step, recovery_masks, recovery_message
from app.planner.models import Agent, Frame, Problem

# Sources per dijkstra call: the call returns dense (sources, n) arrays, so this bounds memory
# (about 250k cells, a few MB) while keeping the per-call overhead small.
_CELLS_PER_CHUNK = 250_000


@dataclass(frozen=True)
class ReachTable:
    """Shortest-time moves within one frame's duration from every node, for one speed.

    Entries of source i are indptr[i]:indptr[i+1], their targets ascending; every source reaches
    itself (time 0), so staying is always an entry. distance_km and hazard_exposure are summed
    along the chosen shortest-time path; predecessor is the node before the target on it (-1 for
    the source itself). graph holds the travel time of each traversable edge.
    """

    frame_index: int
    speed_mps: float
    duration_s: float
    indptr: np.ndarray
    targets: np.ndarray
    time_s: np.ndarray
    distance_km: np.ndarray
    hazard_exposure: np.ndarray
    predecessor: np.ndarray
    graph: sp.csr_matrix

    @property
    def n_nodes(self) -> int:
        """Number of nodes the table covers."""
        return len(self.indptr) - 1

    def sources(self) -> np.ndarray:
        """The source node of every entry."""
        return np.repeat(np.arange(self.n_nodes), np.diff(self.indptr))

    def reachable(self, i: int) -> np.ndarray:
        """Nodes reachable from i within the frame, ascending (i itself included)."""
        return self.targets[self.indptr[i] : self.indptr[i + 1]]


def edge_arrays(frame: Frame, n_nodes: int, speed_mps: float) -> tuple[np.ndarray, ...]:
    """Traversable edges of a frame for a speed: (src, dst, time_s, distance_km, exposure)."""
    if frame.edge_rows is not None:
        return _traversable(frame, np.asarray(frame.edge_rows, dtype=float), n_nodes, speed_mps)
    try:
        rows = [
            (
                u,
                v,
                d["distance_km"],
                d.get("hazard_exposure", 0.0),
                d.get("current_along_mps", 0.0),
            )
            for u, nbrs in frame.graph.adjacency()
            for v, d in nbrs.items()
        ]
        data = np.array(rows, dtype=float).reshape(-1, 5)
    except KeyError as exc:
        raise InvalidRequestError(f"frame {frame.index}: an edge has no distance_km") from exc
    except (TypeError, ValueError) as exc:
        raise InvalidRequestError(
            f"frame {frame.index}: edges need numeric nodes and values"
        ) from exc
    return _traversable(frame, data, n_nodes, speed_mps)


def _traversable(frame: Frame, data: np.ndarray, n_nodes: int, speed_mps: float):
    """edge_arrays of (E, 5) edge rows, checked."""
    src, dst, dist, expo, current = data.reshape(-1, 5).T
    if np.any(src != np.floor(src)) or np.any(dst != np.floor(dst)):
        raise InvalidRequestError(f"frame {frame.index}: graph nodes must be node indices")
    if np.any((src < 0) | (src >= n_nodes) | (dst < 0) | (dst >= n_nodes)):
        raise InvalidRequestError(
            f"frame {frame.index}: the graph has a node index outside 0..{n_nodes - 1}"
        )
    if not np.all(np.isfinite(data)) or np.any(dist < 0) or np.any(expo < 0):
        raise InvalidRequestError(
            f"frame {frame.index}: edge distance_km and hazard_exposure must be finite and >= 0"
        )
    ground = speed_mps + current
    # Self-loops add nothing to staying, and a ground speed <= 0 means the edge cannot be crossed.
    keep = (ground > 0) & (src != dst)
    src, dst = src[keep].astype(np.int64), dst[keep].astype(np.int64)
    time_s = dist[keep] * 1000.0 / ground[keep]
    order = np.argsort(src * n_nodes + dst, kind="stable")
    return src[order], dst[order], time_s[order], dist[keep][order], expo[keep][order]


def build_reach_table(frame: Frame, n_nodes: int, speed_mps: float) -> ReachTable:
    """Compute the reach table of a frame for a speed (no cache)."""
    src, dst, time_s, dist, expo = edge_arrays(frame, n_nodes, speed_mps)
    graph = sp.csr_matrix((time_s, (src, dst)), shape=(n_nodes, n_nodes))
    keys = src * n_nodes + dst  # sorted: finds the edge u -> v by binary search
    limit = float(frame.duration_s)
    chunk = max(1, _CELLS_PER_CHUNK // n_nodes)
    parts = []
    offset = 0
    for start in range(0, n_nodes, chunk):
        sources = np.arange(start, min(n_nodes, start + chunk))
        times, preds = dijkstra(
            graph, directed=True, indices=sources, return_predecessors=True, limit=limit
        )
        flat = np.flatnonzero(times.ravel() <= limit)  # row-major: by source, targets ascending
        row, col = np.divmod(flat, n_nodes)
        pred = preds.ravel()[flat].astype(np.int64)  # int64: pred * n_nodes must not overflow
        is_root = col == sources[row]
        pred[is_root] = -1
        # Entry of (source, predecessor): the parent of each entry in its shortest-path tree
        # (flat is sorted, and a predecessor is always reachable too).
        parent = np.searchsorted(flat, row * n_nodes + pred) + offset
        parent[is_root] = -1
        edge = np.where(is_root, -1, np.searchsorted(keys, pred * n_nodes + col))
        parts.append((sources[row], col, times.ravel()[flat], pred, parent, edge))
        offset += len(flat)
    root, col, times, pred, parent, edge = (np.concatenate(p) for p in zip(*parts, strict=True))
    # Sum distance and exposure along each tree path by walking every entry up one edge at a time
    # together: as many vectorised steps as the deepest path has edges.
    # A trailing 0 makes edge -1 (the source's own entry) add nothing.
    step_d = np.append(dist, 0.0)[edge]
    step_e = np.append(expo, 0.0)[edge]
    d_sum, e_sum = step_d.copy(), step_e.copy()
    active = np.flatnonzero(parent >= 0)
    cur = parent[active]
    while active.size:
        d_sum[active] += step_d[cur]
        e_sum[active] += step_e[cur]
        cur = parent[cur]
        keep = cur >= 0
        active, cur = active[keep], cur[keep]
    indptr = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(root, minlength=n_nodes), out=indptr[1:])
    return ReachTable(
        frame_index=frame.index,
        speed_mps=float(speed_mps),
        duration_s=limit,
        indptr=indptr,
        targets=col.astype(np.int64),
        time_s=times,
        distance_km=d_sum,
        hazard_exposure=e_sum,
        predecessor=pred,
        graph=graph,
    )


def reach_table(problem: Problem, k: int, speed_mps: float) -> ReachTable:
    """The reach table of frame k for a speed, from Problem.reach_cache or computed and stored."""
    frame = problem.frames[k]
    key = (frame.index, float(speed_mps))
    table = problem.reach_cache.get(key)
    n = len(problem.nodes)
    # A table from another node set or duration would silently give wrong moves: rebuild it.
    fits = isinstance(table, ReachTable) and table.n_nodes == n
    if not (fits and table.duration_s == frame.duration_s):
        table = build_reach_table(frame, n, speed_mps)
        problem.reach_cache[key] = table
    return table


def entry(table: ReachTable, i: int, j: int) -> int:
    """Index of the move i -> j in the table's arrays, or -1 when j is out of reach."""
    # Python ints and the array's own searchsorted: planners ask this at every step of a path.
    lo, hi = table.indptr[i : i + 2].tolist()
    pos = lo + int(table.targets[lo:hi].searchsorted(j))
    return pos if pos < hi and table.targets[pos] == j else -1


def move_path(table: ReachTable, i: int, j: int) -> list[int]:
    """Nodes of the shortest-time path i -> j within the frame (raises if j is out of reach)."""
    e = entry(table, i, j)
    if e < 0:
        raise InvalidRequestError(f"node {j} is not reachable from node {i} within the frame")
    path = [j]
    while table.predecessor[e] >= 0:
        path.append(int(table.predecessor[e]))
        e = entry(table, i, path[-1])
    return path[::-1]


def shortest_from(table: ReachTable, source: int) -> tuple[np.ndarray, np.ndarray]:
    """Unlimited shortest travel times and predecessors from one source in the table's frame."""
    times, preds = dijkstra(table.graph, directed=True, indices=source, return_predecessors=True)
    return times, preds


def farthest_toward(table: ReachTable, source: int, target: int) -> int | None:
    """Farthest node on the shortest-time path source -> target reachable within the frame.

    None when the target cannot be reached at all.
    """
    if entry(table, source, target) >= 0:
        return target
    times, preds = shortest_from(table, source)
    if not np.isfinite(times[target]):
        return None
    node = target
    # Times only grow along a shortest path, so the first node from the end within the
    # frame's duration is the farthest one; every prefix of it is a shortest path too.
    while times[node] > table.duration_s:
        node = int(preds[node])
    return node


def horizon_tables(problem: Problem, speed_mps: float) -> list[ReachTable]:
    """Reach tables of the moves k -> k+1 for k = 0..T-1, for one speed."""
    return [reach_table(problem, k, speed_mps) for k in range(len(problem.frames) - 1)]


def speed_tables(problem: Problem) -> dict[float, list[ReachTable]]:
    """horizon_tables for each speed the agents move at, once per speed."""
    speeds = dict.fromkeys(a.speed_mps for a in problem.agents)
    return {speed: horizon_tables(problem, speed) for speed in speeds}


def finish_frames(
    problem: Problem, agent: Agent, tables: list[ReachTable], blocked: list[np.ndarray]
) -> list[np.ndarray]:
    """Per frame k, per node: the earliest frame at which the agent, there at k, can stand on its
    recovery node on a legal rest of its path (K for an agent without one); inf: no legal rest.

    Legal: moves within each frame's reach, no node of blocked[k] (k >= 1), and from K on the
    agent stays on its node (its recovery node, if it has one). For k > K the entries are K on
    the nodes it may stay on.
    """
    n, horizon = len(problem.nodes), len(problem.frames) - 1
    last = last_step(problem, agent)
    stay_ok = ~np.any(np.stack(blocked[max(1, last) :] or [np.zeros(n, bool)]), axis=0)
    target = stay_ok.copy()
    if agent.recovery is not None:
        target &= np.arange(n) == agent.recovery
    at_last = np.where(target, float(last), np.inf)
    arrival = [at_last] * (horizon + 1)
    for k in range(last - 1, -1, -1):
        table = tables[k]
        best = np.minimum.reduceat(arrival[k + 1][table.targets], table.indptr[:-1])
        if k > 0:
            best[blocked[k]] = np.inf
        r = agent.recovery
        if r is not None and np.isfinite(best[r]):
            best[r] = float(k)
        arrival[k] = best
    return arrival


def require_recovery(
    problem: Problem, tables: dict[float, list[ReachTable]], base: list[np.ndarray]
) -> None:
    """Raise InvalidRequestError for an agent whose recovery point is out of reach in time.

    base holds Problem.blocked's masks; the other agents' recovery holds are added per agent.
    """
    for a, agent in enumerate(problem.agents):
        if agent.recovery is None:
            continue
        masks = recovery_masks(problem, base, a)
        arrival = finish_frames(problem, agent, tables[agent.speed_mps], masks)
        if not np.isfinite(arrival[0][agent.start]):
            raise InvalidRequestError(recovery_message(problem, agent))
