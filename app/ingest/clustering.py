"""PR and WPR clustering: waypoints placed by greedy maximum coverage of recurring events.

Each waypoint's cluster is the set of event cells it covered when it was picked; PREP orders the
members of each cluster into a short tour (ALGORITHMS.md "PREP Mapper").
"""

from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidRequestError
from app.geo import KM_PER_DEG_LAT, disc_mask, disc_sum, haversine_km
from app.ingest.events import EventSet

TOPK_LEVELS = (1, 5, 10, 20)
MAX_CLUSTER_MEMBERS = 50  # the heaviest cells of a cluster that its tour keeps
TOUR_LAMBDA = 0.01  # PREP's lambda: objective lost per km of tour (the planner's default)
_IMPROVEMENT_KM = 1e-9  # a 2-opt move must shorten the tour by more than this


@dataclass
class ClusterMember:
    """One event cell of a waypoint's cluster, as its tour visits it."""

    row: int
    col: int
    lat: float
    lon: float
    weight: int  # events in this cell over all frames (not covered by earlier picks)


@dataclass
class WaypointPick:
    """One chosen waypoint: a grid cell and the scores it had when picked."""

    rank: int
    row: int
    col: int
    lat: float
    lon: float
    pr_score: float  # uncovered events within the radius when picked
    wpr_score: float  # alpha * C * V - beta * R when picked
    covered_events: int
    # PREP: the cluster's cells in tour order from the waypoint, at most max_members of them.
    cluster: list[ClusterMember] = field(default_factory=list)
    tour_length_km: float = 0.0  # waypoint -> first member -> ... -> last member
    prep_score: float = 0.0  # sum of member weights - lambda * tour_length_km


@dataclass
class Clustering:
    """The waypoints in pick order and the Table-2 style coverage of all events."""

    waypoints: list[WaypointPick]
    total_events: int
    coverage_topk: dict[str, float]  # "k" -> percent of all events covered by the top k
    max_members: int = MAX_CLUSTER_MEMBERS
    tour_lambda: float = TOUR_LAMBDA

    @property
    def prep_objective(self) -> float:
        """PREP's objective over all clusters: sum of their prep scores."""
        return float(sum(p.prep_score for p in self.waypoints))


def event_counts(events: EventSet, shape: tuple[int, int]) -> np.ndarray:
    """Number of events in each cell over all time steps."""
    counts = np.zeros(shape)
    for step in events.steps:
        np.add.at(counts, (step.rows, step.cols), 1.0)
    return counts


def select_waypoints(
    events: EventSet,
    ocean: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    *,
    k: int,
    radius_km: float,
    mean_severity: np.ndarray | None = None,
    alpha: float = 1.0,
    beta: float = 1.0,
    max_members: int = MAX_CLUSTER_MEMBERS,
    tour_lambda: float = TOUR_LAMBDA,
) -> Clustering:
    """Greedy WPR: repeatedly take the ocean cell of highest weight and remove what it covers.

    Weight W = alpha * C * V - beta * R (ALGORITHMS.md): V the uncovered events within the
    radius, C their mean confidence (1: the frames are observations), R the mean hazard
    severity within the radius. With beta = 0 this is plain PR. The event cells a pick removes
    are its cluster; its heaviest max_members cells are ordered into a PREP tour.
    """
    if max_members < 1:
        raise InvalidRequestError(f"max_members must be at least 1, got {max_members}")
    if not tour_lambda >= 0:
        raise InvalidRequestError(f"tour_lambda must be >= 0, got {tour_lambda}")
    counts = event_counts(events, ocean.shape)
    total = int(counts.sum())
    risk = np.zeros(ocean.shape)
    if mean_severity is not None and beta:
        water = disc_sum(ocean.astype(float), lat, lon, radius_km)
        risk = disc_sum(np.where(ocean, mean_severity, 0.0), lat, lon, radius_km)
        risk = np.divide(risk, water, out=np.zeros_like(risk), where=water > 0)
    uncovered = disc_sum(counts, lat, lon, radius_km)
    # The narrowest row spacing: Mercator-spaced latitudes (GOMl0.04) narrow to the north.
    dlat = float(np.min(np.abs(np.diff(lat)))) if lat.size > 1 else 1.0
    band = int(np.ceil(2 * radius_km / (KM_PER_DEG_LAT * dlat))) + 2
    picks: list[WaypointPick] = []
    covered_so_far = 0
    while len(picks) < k:
        weight = np.where(ocean & (uncovered > 0.5), alpha * uncovered - beta * risk, -np.inf)
        flat = int(np.argmax(weight))
        if not np.isfinite(weight.flat[flat]):
            break
        row, col = divmod(flat, ocean.shape[1])
        # The very cells uncovered counted: the pick's own score drops to exactly zero.
        near = disc_mask(lat, lon, row, col, radius_km)
        removed = np.where(near, counts, 0.0)
        covered = int(removed.sum())
        covered_so_far += covered
        cluster, length = cluster_tour(
            removed, lat, lon, float(lat[row]), float(lon[col]), max_members=max_members
        )
        picks.append(
            WaypointPick(
                rank=len(picks) + 1,
                row=row,
                col=col,
                lat=float(lat[row]),
                lon=float(lon[col]),
                pr_score=float(uncovered[row, col]),
                wpr_score=float(weight[row, col]),
                covered_events=covered,
                cluster=cluster,
                tour_length_km=length,
                prep_score=float(sum(m.weight for m in cluster) - tour_lambda * length),
            )
        )
        counts -= removed
        # Removing events changes the scores only within two radii of the pick.
        r0, r1 = max(0, row - band), min(ocean.shape[0], row + band + 1)
        c0, c1 = _column_band(lat, lon, row, col, 2 * radius_km)
        uncovered[r0:r1, c0:c1] -= disc_sum(
            removed[r0:r1, c0:c1], lat[r0:r1], lon[c0:c1], radius_km
        )
    return Clustering(
        picks,
        total,
        coverage_table(picks, total),
        max_members=max_members,
        tour_lambda=tour_lambda,
    )


def cluster_tour(
    removed: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    start_lat: float,
    start_lon: float,
    *,
    max_members: int = MAX_CLUSTER_MEMBERS,
) -> tuple[list[ClusterMember], float]:
    """The cells of a removal set (events per cell) as a PREP tour from the waypoint: (members, km).

    Members are the distinct cells holding events, the heaviest max_members of them (ties by
    row, then column, so the result never depends on anything but the input).
    """
    rows, cols = np.nonzero(removed > 0)
    weights = np.rint(removed[rows, cols]).astype(int)
    keep = np.lexsort((cols, rows, -weights))[:max_members]
    rows, cols, weights = rows[keep], cols[keep], weights[keep]
    m_lat, m_lon = lat[rows].astype(float), lon[cols].astype(float)
    order, length = tour_order(start_lat, start_lon, m_lat, m_lon)
    members = [
        ClusterMember(int(rows[i]), int(cols[i]), float(m_lat[i]), float(m_lon[i]), int(weights[i]))
        for i in order
    ]
    return members, length


def tour_order(
    start_lat: float, start_lon: float, lats: np.ndarray, lons: np.ndarray
) -> tuple[list[int], float]:
    """An open tour from a start point through every point: (order of the points, length in km).

    Nearest neighbour from the start, then 2-opt and Or-opt moves until none shortens the
    tour; the start stays first and the end is free. Deterministic: ties go to the lowest index.
    """
    lats, lons = np.asarray(lats, float), np.asarray(lons, float)
    if lats.size == 0:
        return [], 0.0
    all_lat = np.concatenate([[start_lat], lats])
    all_lon = np.concatenate([[start_lon], lons])
    dist = haversine_km(all_lat[:, None], all_lon[:, None], all_lat[None, :], all_lon[None, :])
    path = improve_path(dist, _nearest_neighbour(dist))
    return [int(p) - 1 for p in path[1:]], path_length(dist, path)


def _nearest_neighbour(dist: np.ndarray) -> np.ndarray:
    """The path from node 0 that always moves to the nearest node not yet visited."""
    n = dist.shape[0]
    path = [0]
    left = np.ones(n, bool)
    left[0] = False
    for _ in range(n - 1):
        row = np.where(left, dist[path[-1]], np.inf)
        nxt = int(np.argmin(row))
        path.append(nxt)
        left[nxt] = False
    return np.array(path, dtype=int)


def improve_path(dist: np.ndarray, path: np.ndarray, max_rounds: int = 100) -> np.ndarray:
    """2-opt, then Or-opt, again and again until neither shortens the open path."""
    path = np.array(path, dtype=int)
    for _ in range(max_rounds):
        before = path_length(dist, path)
        path = or_opt(dist, two_opt(dist, path))
        if path_length(dist, path) >= before - _IMPROVEMENT_KM:
            break
    return path


def two_opt(dist: np.ndarray, path: np.ndarray, max_passes: int = 100) -> np.ndarray:
    """2-opt on an open path whose first node is fixed: reverse path[i..j] while it shortens it.

    For each i in turn the j of the largest gain is taken, so the result is deterministic;
    every move shortens the path, and passes repeat until one makes no move.
    """
    path = np.array(path, dtype=int)
    n = path.size
    if n < 3:
        return path
    for _ in range(max_passes):
        moved = False
        for i in range(1, n - 1):
            a, b = path[i - 1], path[i]
            js = np.arange(i + 1, n)
            c = path[js]
            # Reversing path[i..j] swaps edges (a, b), (c, d) for (a, c), (b, d); at the open
            # end (j = n - 1) there is no d and only the first edge changes.
            has_d = js < n - 1
            d = path[np.minimum(js + 1, n - 1)]
            gain = dist[a, b] - dist[a, c] + np.where(has_d, dist[c, d] - dist[b, d], 0.0)
            best = int(np.argmax(gain))
            if gain[best] > _IMPROVEMENT_KM:
                j = int(js[best])
                path[i : j + 1] = path[i : j + 1][::-1].copy()
                moved = True
        if not moved:
            break
    return path


def or_opt(
    dist: np.ndarray, path: np.ndarray, max_segment: int = 3, max_passes: int = 100
) -> np.ndarray:
    """Or-opt on an open path whose first node is fixed: move runs of up to 3 nodes elsewhere.

    A run may go in either direction at its new place, the end of the path included. For each
    run in turn the best place is taken when it shortens the path; passes repeat until one
    makes no move.
    """
    path = np.array(path, dtype=int)
    n = path.size
    if n < 3:
        return path
    for _ in range(max_passes):
        moved = False
        for length in range(1, min(max_segment, n - 2) + 1):
            for i in range(1, n - length + 1):
                gain, new = _best_relocation(dist, path, i, length)
                if gain > _IMPROVEMENT_KM:
                    path = new
                    moved = True
        if not moved:
            break
    return path


def _best_relocation(dist, path, i, length) -> tuple[float, np.ndarray]:
    """The best place for the run path[i : i + length]: (gain in km, the new path)."""
    n = path.size
    seg = path[i : i + length]
    first, last = seg[0], seg[-1]
    prev = path[i - 1]
    removed = dist[prev, first]
    if i + length < n:
        nxt = path[i + length]
        removed += dist[last, nxt] - dist[prev, nxt]
    rest = np.concatenate([path[:i], path[i + length :]])
    a, b = rest, rest[1:]
    # Inserting after rest[k]: between rest[k] and rest[k + 1], or at the end for the last k.
    tail = np.zeros(1)
    forward = dist[a, first] + np.concatenate([dist[last, b] - dist[a[:-1], b], tail])
    backward = dist[a, last] + np.concatenate([dist[first, b] - dist[a[:-1], b], tail])
    costs = np.concatenate([forward, backward])
    best = int(np.argmin(costs))
    gain = float(removed - costs[best])
    k = best % rest.size
    run = seg if best < rest.size else seg[::-1]
    return gain, np.concatenate([rest[: k + 1], run, rest[k + 1 :]])


def path_length(dist: np.ndarray, path) -> float:
    """The length of a path through a distance matrix."""
    path = np.asarray(path, dtype=int)
    return float(dist[path[:-1], path[1:]].sum()) if path.size > 1 else 0.0


def _column_band(lat, lon, row, col, reach_km) -> tuple[int, int]:
    """Column range that holds every cell within reach_km of (row, col), with a margin."""
    if lon.size < 2:
        return 0, lon.size
    dlon = abs(float(lon[1] - lon[0]))
    coslat = max(np.cos(np.radians(min(abs(lat).max(), 89.0))), 1e-6)
    width = int(np.ceil(reach_km / (KM_PER_DEG_LAT * coslat * dlon))) + 2
    return max(0, col - width), min(lon.size, col + width + 1)


def coverage_table(picks: list[WaypointPick], total: int) -> dict[str, float]:
    """Percent of all events covered by the top-k picks, for k = 1, 5, 10, 20."""
    cumulative = np.cumsum([p.covered_events for p in picks]) if picks else np.zeros(1)
    table = {}
    for level in TOPK_LEVELS:
        covered = cumulative[min(level, len(picks)) - 1] if picks else 0
        table[str(level)] = round(100.0 * float(covered) / total, 2) if total else 0.0
    return table
