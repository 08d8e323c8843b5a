"""The movement network: waypoints and bridge nodes, water segments between them, per step."""

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from app.geo import chord, haversine_km, unit_vectors
from app.ingest.clustering import WaypointPick
from app.ingest.events import EventSet

SAMPLE_KM = 2.0  # spacing of the points that test a segment for land and sample currents


@dataclass
class NetworkNodes:
    """Waypoints first (in rank order), then bridge nodes; all on ocean grid cells."""

    kind: list[str]  # "waypoint" or "bridge"
    rows: np.ndarray
    cols: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    picks: list[WaypointPick]

    def __len__(self) -> int:
        return len(self.kind)


@dataclass
class Segments:
    """Water segments a -> b (a < b) usable both ways, and their per-step conditions."""

    a: np.ndarray
    b: np.ndarray
    distance_km: np.ndarray  # (E,)
    current_along_mps: np.ndarray  # (S, E): mean current along a -> b in each step
    hazard_exposure: np.ndarray  # (S, E): sum of severity x km along the segment


def build_nodes(
    picks: list[WaypointPick],
    ocean: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    *,
    spacing_deg: float,
) -> NetworkNodes:
    """The waypoints plus bridge nodes on ocean cells of a lattice every spacing_deg."""
    dlat = abs(float(lat[1] - lat[0])) if lat.size > 1 else spacing_deg
    dlon = abs(float(lon[1] - lon[0])) if lon.size > 1 else spacing_deg
    # The lattice is snapped to whole grid strides so every bridge node is a grid cell.
    row_stride = max(1, round(spacing_deg / dlat))
    col_stride = max(1, round(spacing_deg / dlon))
    taken = {(p.row, p.col) for p in picks}
    bridge = [
        (r, c)
        for r in range(row_stride // 2, ocean.shape[0], row_stride)
        for c in range(col_stride // 2, ocean.shape[1], col_stride)
        if ocean[r, c] and (r, c) not in taken
    ]
    rows = np.array([p.row for p in picks] + [r for r, _ in bridge], dtype=int)
    cols = np.array([p.col for p in picks] + [c for _, c in bridge], dtype=int)
    kind = ["waypoint"] * len(picks) + ["bridge"] * len(bridge)
    return NetworkNodes(kind, rows, cols, lat[rows], lon[cols], picks)


@dataclass
class SegmentLines:
    """Where the segments run: their ends, lengths, sample cells and unit directions."""

    a: np.ndarray
    b: np.ndarray
    distance_km: np.ndarray  # (E,)
    rows: np.ndarray  # (E, samples): grid cells along each segment
    cols: np.ndarray
    east: np.ndarray  # (E,): unit direction a -> b
    north: np.ndarray


def segment_lines(
    nodes: NetworkNodes, ocean: np.ndarray, lat: np.ndarray, lon: np.ndarray, *, max_km: float
) -> SegmentLines:
    """Segments between nodes at most max_km apart whose straight line stays in water."""
    empty = np.zeros(0, dtype=int)
    none = SegmentLines(empty, empty, np.zeros(0), np.zeros((0, 2), int), np.zeros((0, 2), int),
                        np.zeros(0), np.zeros(0))  # fmt: skip
    if len(nodes) < 2:
        return none
    pairs = cKDTree(unit_vectors(np.column_stack((nodes.lat, nodes.lon)))).query_pairs(
        chord(max_km), output_type="ndarray"
    )
    if pairs.size == 0:
        return none
    a, b = pairs[:, 0], pairs[:, 1]
    dist = haversine_km(nodes.lat[a], nodes.lon[a], nodes.lat[b], nodes.lon[b])
    n_samples = max(2, int(np.ceil(max_km / SAMPLE_KM)) + 1)
    frac = np.linspace(0.0, 1.0, n_samples)
    # Straight lines in lat/lon are close enough to great circles over a few tens of km.
    s_lat = nodes.lat[a, None] + (nodes.lat[b] - nodes.lat[a])[:, None] * frac
    s_lon = nodes.lon[a, None] + (nodes.lon[b] - nodes.lon[a])[:, None] * frac
    s_row = _nearest_index(lat, s_lat)
    s_col = _nearest_index(lon, s_lon)
    wet = ocean[s_row, s_col].all(axis=1)
    a, b, dist = a[wet], b[wet], dist[wet]
    s_row, s_col = s_row[wet], s_col[wet]
    mid_lat = np.radians((nodes.lat[a] + nodes.lat[b]) / 2)
    east = (nodes.lon[b] - nodes.lon[a]) * np.cos(mid_lat)
    north = nodes.lat[b] - nodes.lat[a]
    norm = np.hypot(east, north)
    return SegmentLines(a, b, dist, s_row, s_col, east / norm, north / norm)


def segment_conditions(
    lines: SegmentLines, u: np.ndarray, v: np.ndarray, severity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One step's (mean current along a -> b, severity x km) of each segment; u, v without NaN."""
    r, c = lines.rows, lines.cols
    along = (u[r, c] * lines.east[:, None] + v[r, c] * lines.north[:, None]).mean(axis=1)
    return along, severity[r, c].mean(axis=1) * lines.distance_km


def _nearest_index(axis: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Index of the nearest grid coordinate for each value on an ascending axis."""
    if axis.size < 2:
        return np.zeros(np.shape(values), dtype=int)
    steps = np.diff(axis)
    step = float(steps[0])
    if np.allclose(steps, step, rtol=0.01):
        # Even to within float32 noise: one division, ties rounded as rint does.
        return np.clip(np.rint((values - axis[0]) / step).astype(int), 0, axis.size - 1)
    # Uneven (GOMl0.04's Mercator latitudes): the nearer of the two neighbours.
    right = np.clip(np.searchsorted(axis, values), 1, axis.size - 1)
    left = right - 1
    return np.where(values - axis[left] <= axis[right] - values, left, right)


def node_densities(
    nodes: NetworkNodes, events: EventSet, lat: np.ndarray, lon: np.ndarray, radius_km: float
) -> np.ndarray:
    """rho_s(i): events of step s within radius_km of node i, shape (S, n_nodes)."""
    density = np.zeros((len(events.steps), len(nodes)), dtype=int)
    if len(nodes) == 0:
        return density
    node_vectors = unit_vectors(np.column_stack((nodes.lat, nodes.lon)))
    for s, step in enumerate(events.steps):
        if step.rows.size == 0:
            continue
        tree = cKDTree(unit_vectors(np.column_stack((lat[step.rows], lon[step.cols]))))
        density[s] = tree.query_ball_point(node_vectors, chord(radius_km), return_length=True)
    return density


def significant_changes(density: np.ndarray, percentile: float = 90.0, delta: float | None = None):
    """TED: changes of density between steps and the flag change > delta (default: p90 of rises)."""
    change = np.diff(density, axis=0)
    if delta is None:
        rises = change[change > 0]
        delta = float(np.percentile(rises, percentile)) if rises.size else 0.0
    return change, change > delta, delta
