"""Events (POIs) from changes of the event variable, and strong-current hazards."""

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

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
    lat_edges, lon_edges = cell_edges(lat), cell_edges(lon)
    hazards = []
    for label, region in enumerate(ndimage.find_objects(labels), start=1):
        cells = labels[region] == label
        rows, cols = np.nonzero(cells)
        rows, cols = rows + region[0].start, cols + region[1].start
        hazards.append(
            Hazard(
                lat=float(lat[rows].mean()),
                lon=float(lon[cols].mean()),
                severity=float(severity[rows, cols].max()),
                max_speed_mps=float(speed[rows, cols].max()),
                cell_count=int(rows.size),
                wkt=footprint_wkt(
                    cells,
                    lat_edges[region[0].start : region[0].stop + 1],
                    lon_edges[region[1].start : region[1].stop + 1],
                ),
            )
        )
    return hazards


# The four sides of a cell (row r, column c) as directed edges between grid corners (x = column
# boundary, y = row boundary), each with the cell on its left, and the neighbour across it.
_SIDES = (
    ((0, 0), (1, 0), (-1, 0)),  # along row boundary r, neighbour below
    ((1, 0), (1, 1), (0, 1)),  # along column boundary c + 1, neighbour right
    ((1, 1), (0, 1), (1, 0)),  # along row boundary r + 1, neighbour above
    ((0, 1), (0, 0), (0, -1)),  # along column boundary c, neighbour left
)


def footprint_wkt(cells: np.ndarray, lat_edges: np.ndarray, lon_edges: np.ndarray) -> str:
    """The outline of a set of grid cells (a boolean mask, with its cells' boundaries) as WKT.

    The exact union of the cells: one polygon per 4-connected part, with its holes; parts that
    touch only at a corner are separate polygons of a MULTIPOLYGON.
    """
    parts, count = ndimage.label(cells)
    polygons = []
    for label in range(1, count + 1):
        rings = [_ring_wkt(ring, lat_edges, lon_edges) for ring in _rings(parts == label)]
        polygons.append("(" + ", ".join(rings) + ")")
    if len(polygons) == 1:
        return "POLYGON" + polygons[0]
    return "MULTIPOLYGON(" + ", ".join(polygons) + ")"


def cell_edges(centres: np.ndarray) -> np.ndarray:
    """The n + 1 boundaries of n cells: halfway between centres (so uneven Mercator latitudes
    are followed), half a step beyond the ends."""
    centres = np.asarray(centres, dtype=float)
    if centres.size == 1:  # one row or column: HYCOM's 0.04 degree spacing
        return np.array([centres[0] - 0.02, centres[0] + 0.02])
    middle = (centres[:-1] + centres[1:]) / 2
    return np.concatenate([[2 * centres[0] - middle[0]], middle, [2 * centres[-1] - middle[-1]]])


def _rings(part: np.ndarray) -> list[list[tuple[int, int]]]:
    """The boundary rings of one 4-connected part, outer ring first, as corner (x, y) lists."""
    padded = np.pad(part, 1)
    outgoing: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for (x0, y0), (x1, y1), (dr, dc) in _SIDES:
        # The part's cells whose neighbour across this side is outside it (only the boundary
        # is walked in Python: a region's perimeter, not its area).
        across = padded[1 + dr : padded.shape[0] - 1 + dr, 1 + dc : padded.shape[1] - 1 + dc]
        for r, c in zip(*np.nonzero(part & ~across), strict=True):
            outgoing.setdefault((c + x0, r + y0), []).append((c + x1, r + y1))
    rings = []
    while outgoing:
        start = next(iter(outgoing))
        ring, here, heading = [start], start, None
        while True:
            ahead = outgoing[here]
            # Where two cells meet only at this corner, turn left: each keeps a ring of its own.
            step = min(ahead, key=lambda to: _turn(heading, here, to))
            ahead.remove(step)
            if not ahead:
                del outgoing[here]
            heading = (step[0] - here[0], step[1] - here[1])
            here = step
            if here == start:
                break
            ring.append(here)
        rings.append(_corners_only(ring))
    # The outer ring runs counter-clockwise (the part on its left), holes clockwise.
    rings.sort(key=lambda ring: -_area(ring))
    return rings


def _turn(heading, here, to) -> int:
    """0 for a left turn, 1 straight on, 2 right (what a step from here to `to` is)."""
    step = (to[0] - here[0], to[1] - here[1])
    if heading is None or step == heading:
        return 1
    return 0 if (heading[0] * step[1] - heading[1] * step[0]) > 0 else 2


def _corners_only(ring: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The ring without the points where it goes straight on."""
    kept = []
    for i, point in enumerate(ring):
        before, after = ring[i - 1], ring[(i + 1) % len(ring)]
        straight = (point[0] - before[0]) * (after[1] - point[1]) == (point[1] - before[1]) * (
            after[0] - point[0]
        )
        if not straight:
            kept.append(point)
    return kept


def _area(ring: list[tuple[int, int]]) -> float:
    """The signed area of a ring of corners (positive counter-clockwise)."""
    return 0.5 * sum(
        x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1], strict=True)
    )


def _ring_wkt(ring, lat_edges: np.ndarray, lon_edges: np.ndarray) -> str:
    """A ring of corners as a closed WKT ring of lon lat positions."""
    points = [*ring, ring[0]]
    return "(" + ", ".join(f"{lon_edges[x]:.4f} {lat_edges[y]:.4f}" for x, y in points) + ")"
