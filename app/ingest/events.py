"""Events (POIs) from changes of the event variable, and strong-current hazards."""

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from app.errors import InvalidRequestError, InvalidSourceError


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
    values: Sequence[np.ndarray],
    ocean: np.ndarray,
    *,
    percentile: float = 95.0,
    theta: float | None = None,
    previous: np.ndarray | None = None,
) -> EventSet:
    """Events of ALGORITHMS.md: D_t = |X_{t+1} - X_t| >= theta over ocean cells.

    values: X as a (time, lat, lon) array or any sequence of its 2-D steps, read one step at
    a time (memory holds two steps, not the series). theta None: the percentile of every
    difference, found exactly in two more passes. previous, when given, is X at the step
    before values[0] (a data set being continued), so step 0 gets events too; otherwise step
    0 has none (nothing came before it).
    """
    empty = StepEvents(np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    if len(values) + (previous is not None) < 2:
        return EventSet(theta=theta, steps=[empty])
    if theta is None:
        found = exact_percentile(lambda: _differences(values, ocean, previous), percentile)
        if found is None:
            raise InvalidSourceError("the event variable has no finite values over the ocean")
        # A constant field would make every cell an event at theta = 0.
        theta = max(found, float(np.finfo(np.float32).eps))
    steps = [] if previous is not None else [empty]
    for d in _differences(values, ocean, previous):
        rows, cols = np.nonzero(np.nan_to_num(d, nan=-1.0) >= theta)
        steps.append(StepEvents(rows, cols, d[rows, cols].astype(float)))
    return EventSet(theta=theta, steps=steps)


def _differences(
    values: Sequence[np.ndarray], ocean: np.ndarray, previous: np.ndarray | None
) -> Iterator[np.ndarray]:
    """|X_s - X_{s-1}| for each step that has one before it, NaN off the ocean."""
    before = None
    for s in range(len(values)):
        current = values[s]
        if s == 0 and previous is not None:
            # In the source's own precision: a float32 field must give float32 differences,
            # as one ingest of all the steps would.
            before = previous.astype(current.dtype)
        if before is not None:
            d = np.abs(current - before)
            d[~ocean] = np.nan
            yield d
        before = current


# Leading bits of a float's IEEE 754 pattern that name its bin in exact_percentile: bins of
# 2**-11 (float32) or 2**-8 (float64) of a value, so the second pass keeps few values.
_BIN_BITS = 20


def exact_percentile(chunks: Callable[[], Iterable[np.ndarray]], q: float) -> float | None:
    """np.percentile(all, q) (linear method) of the finite values that chunks() yields.

    The values must be >= 0 and of one float dtype; chunks is called twice (two passes), so
    memory holds a chunk, a histogram and the values of two bins, not every value. Pass one
    counts the values by the leading bits of their bit patterns, which order non-negative
    floats as their values do; pass two keeps the values of the bins that hold the two order
    statistics the percentile lies between. None when there is no finite value.
    """
    if not 0.0 <= q <= 100.0:
        raise InvalidRequestError(f"percentile must be within 0..100, got {q!r}")
    counts, dtype = None, None
    for chunk in chunks():
        x = _finite(chunk)
        if dtype is None:
            dtype = x.dtype
        bins = np.bincount(_bins(x), minlength=1 << _BIN_BITS)
        counts = bins if counts is None else counts + bins
    n = 0 if counts is None else int(counts.sum())
    if n == 0:
        return None
    # numpy's linear method: the value at (n - 1) q / 100, between its two neighbours.
    position = (n - 1) * (q / 100.0)
    low = min(int(np.floor(position)), n - 1)
    high = min(low + 1, n - 1)
    cumulative = np.cumsum(counts)
    first_bin, last_bin = np.searchsorted(cumulative, [low, high], side="right")
    before = int(cumulative[first_bin - 1]) if first_bin else 0
    kept = []
    for chunk in chunks():
        x = _finite(chunk)
        bins = _bins(x)
        kept.append(x[(bins >= first_bin) & (bins <= last_bin)])
    ordered = np.sort(np.concatenate(kept).astype(dtype, copy=False))
    a, b = ordered[low - before], ordered[high - before]
    if position >= n - 1:
        return float(b)
    t = position - low
    # numpy's _lerp, in the values' own precision (a NumPy scalar times a Python float).
    return float(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)


def _finite(chunk: np.ndarray) -> np.ndarray:
    """The finite values of a chunk, flat."""
    return chunk[np.isfinite(chunk)].ravel()


def _bins(x: np.ndarray) -> np.ndarray:
    """The histogram bin of each non-negative float: the leading _BIN_BITS of its pattern."""
    bits = np.dtype(f"u{x.dtype.itemsize}")
    return (x.view(bits) >> (8 * x.dtype.itemsize - _BIN_BITS)).astype(np.intp)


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
