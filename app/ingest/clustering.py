"""PR and WPR clustering: waypoints placed by greedy maximum coverage of recurring events."""

from dataclasses import dataclass

import numpy as np

from app.ingest.events import EventSet
from app.ingest.geo import disc_sum, haversine_km

TOPK_LEVELS = (1, 5, 10, 20)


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


@dataclass
class Clustering:
    """The waypoints in pick order and the Table-2 style coverage of all events."""

    waypoints: list[WaypointPick]
    total_events: int
    coverage_topk: dict[str, float]  # "k" -> percent of all events covered by the top k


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
) -> Clustering:
    """Greedy WPR: repeatedly take the ocean cell of highest weight and remove what it covers.

    Weight W = alpha * C * V - beta * R (ALGORITHMS.md): V the uncovered events within the
    radius, C their mean confidence (1: the frames are observations), R the mean hazard
    severity within the radius. With beta = 0 this is plain PR.
    """
    counts = event_counts(events, ocean.shape)
    total = int(counts.sum())
    risk = np.zeros(ocean.shape)
    if mean_severity is not None and beta:
        water = disc_sum(ocean.astype(float), lat, lon, radius_km)
        risk = disc_sum(np.where(ocean, mean_severity, 0.0), lat, lon, radius_km)
        risk = np.divide(risk, water, out=np.zeros_like(risk), where=water > 0)
    uncovered = disc_sum(counts, lat, lon, radius_km)
    lat2d, lon2d = np.meshgrid(lat, lon, indexing="ij")
    dlat = abs(float(lat[1] - lat[0])) if lat.size > 1 else 1.0
    band = int(np.ceil(2 * radius_km / (111.0 * dlat))) + 2
    picks: list[WaypointPick] = []
    covered_so_far = 0
    while len(picks) < k:
        weight = np.where(ocean & (uncovered > 0.5), alpha * uncovered - beta * risk, -np.inf)
        flat = int(np.argmax(weight))
        if not np.isfinite(weight.flat[flat]):
            break
        row, col = divmod(flat, ocean.shape[1])
        near = haversine_km(lat[row], lon[col], lat2d, lon2d) <= radius_km
        removed = np.where(near, counts, 0.0)
        covered = int(removed.sum())
        covered_so_far += covered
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
            )
        )
        counts -= removed
        # Removing events changes the scores only within two radii of the pick.
        r0, r1 = max(0, row - band), min(ocean.shape[0], row + band + 1)
        c0, c1 = _column_band(lat, lon, row, col, 2 * radius_km)
        uncovered[r0:r1, c0:c1] -= disc_sum(
            removed[r0:r1, c0:c1], lat[r0:r1], lon[c0:c1], radius_km
        )
    return Clustering(picks, total, coverage_table(picks, total))


def _column_band(lat, lon, row, col, reach_km) -> tuple[int, int]:
    """Column range that holds every cell within reach_km of (row, col), with a margin."""
    if lon.size < 2:
        return 0, lon.size
    dlon = abs(float(lon[1] - lon[0]))
    coslat = max(np.cos(np.radians(min(abs(lat).max(), 89.0))), 1e-6)
    width = int(np.ceil(reach_km / (111.0 * coslat * dlon))) + 2
    return max(0, col - width), min(lon.size, col + width + 1)


def coverage_table(picks: list[WaypointPick], total: int) -> dict[str, float]:
    """Percent of all events covered by the top-k picks, for k = 1, 5, 10, 20."""
    cumulative = np.cumsum([p.covered_events for p in picks]) if picks else np.zeros(1)
    table = {}
    for level in TOPK_LEVELS:
        covered = cumulative[min(level, len(picks)) - 1] if picks else 0
        table[str(level)] = round(100.0 * float(covered) / total, 2) if total else 0.0
    return table
