"""Events (POIs) from changes of the event variable, and strong-current hazards."""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from app.errors import InvalidSourceError


@dataclass
class StepEvents:
    """The events of one time step s >= 1: cells where |X_s - X_{s-1}| >= theta."""

    rows: np.ndarray
    cols: np.ndarray
    values: np.ndarray  # |X_s - X_{s-1}| at each event cell


@dataclass
class EventSet:
    """Events of every time step (step 0 has none: nothing came before it)."""

    theta: float | None  # None when the data set has a single time step
    steps: list[StepEvents]

    @property
    def total(self) -> int:
        """Number of events over all steps."""
        return sum(len(s.rows) for s in self.steps)


@dataclass
class Hazard:
    """One connected region of strong current in one time step."""

    lat: float  # centroid
    lon: float
    severity: float  # the largest severity in the region, in [0, 1]
    max_speed_mps: float
    cell_count: int
    wkt: str


def compute_events(
    values: np.ndarray,
    ocean: np.ndarray,
    *,
    percentile: float = 95.0,
    theta: float | None = None,
    previous: np.ndarray | None = None,
) -> EventSet:
    """Events of ALGORITHMS.md: D_t = |X_{t+1} - X_t| >= theta over ocean cells.

    previous, when given, is X at the step before values[0] (a data set being continued), so
    step 0 gets events too; otherwise step 0 has none (nothing came before it).
    """
    empty = StepEvents(np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    if previous is not None:
        # In the source's own precision: a float32 field must give float32 differences, as
        # one ingest of all the steps would.
        values = np.concatenate([previous[None].astype(values.dtype), values])
    if values.shape[0] < 2:
        return EventSet(theta=theta, steps=[empty])
    diffs = np.abs(np.diff(values, axis=0))
    diffs[:, ~ocean] = np.nan
    if theta is None:
        ocean_diffs = diffs[:, ocean]
        finite = ocean_diffs[np.isfinite(ocean_diffs)]
        if finite.size == 0:
            raise InvalidSourceError("the event variable has no finite values over the ocean")
        theta = float(np.percentile(finite, percentile))
        # A constant field would make every cell an event at theta = 0.
        theta = max(theta, float(np.finfo(np.float32).eps))
    steps = [] if previous is not None else [empty]
    for d in diffs:
        rows, cols = np.nonzero(np.nan_to_num(d, nan=-1.0) >= theta)
        steps.append(StepEvents(rows, cols, d[rows, cols].astype(float)))
    return EventSet(theta=theta, steps=steps)


def hazard_severity(speed: np.ndarray, threshold_mps: float) -> np.ndarray:
    """Severity min(1, (speed - v_h) / v_h) where speed >= v_h, else 0 (NaN counts as 0)."""
    sev = np.clip((np.nan_to_num(speed, nan=0.0) - threshold_mps) / threshold_mps, 0.0, 1.0)
    return np.where(np.nan_to_num(speed, nan=0.0) >= threshold_mps, sev, 0.0)


def find_hazards(
    speed: np.ndarray, ocean: np.ndarray, lat: np.ndarray, lon: np.ndarray, threshold_mps: float
) -> list[Hazard]:
    """Connected (8-neighbour) regions of current speed >= threshold in one time step."""
    strong = ocean & (np.nan_to_num(speed, nan=0.0) >= threshold_mps)
    labels, count = ndimage.label(strong, structure=np.ones((3, 3), bool))
    if count == 0:
        return []
    severity = hazard_severity(speed, threshold_mps)
    dlat = abs(float(lat[1] - lat[0])) if lat.size > 1 else 0.04
    dlon = abs(float(lon[1] - lon[0])) if lon.size > 1 else 0.04
    hazards = []
    for label, region in enumerate(ndimage.find_objects(labels), start=1):
        rows, cols = np.nonzero(labels[region] == label)
        rows, cols = rows + region[0].start, cols + region[1].start
        hazards.append(
            Hazard(
                lat=float(lat[rows].mean()),
                lon=float(lon[cols].mean()),
                severity=float(severity[rows, cols].max()),
                max_speed_mps=float(speed[rows, cols].max()),
                cell_count=int(rows.size),
                wkt=_hull_wkt(lat[rows], lon[cols], dlat / 2, dlon / 2),
            )
        )
    return hazards


def _hull_wkt(lats: np.ndarray, lons: np.ndarray, half_lat: float, half_lon: float) -> str:
    """The convex hull of the cells' corners as a WKT polygon (lon lat order)."""
    corners = np.unique(
        np.concatenate(
            [
                np.column_stack([lons + sx * half_lon, lats + sy * half_lat])
                for sx in (-1, 1)
                for sy in (-1, 1)
            ]
        ).round(6),
        axis=0,
    )
    try:
        ring = corners[ConvexHull(corners).vertices]
    except QhullError:
        ring = corners
    ring = np.vstack([ring, ring[:1]])
    return "POLYGON((" + ", ".join(f"{x:.4f} {y:.4f}" for x, y in ring) + "))"
