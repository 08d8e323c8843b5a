"""Great-circle geometry, the one home of the Earth's radius: distances, unit vectors, chords,
which points lie within a radius of which, and sums over discs of a regular grid.

Pure numpy and scipy, imported by every layer (the planner included), importing nothing of app.
"""

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

EARTH_RADIUS_KM = 6371.0088
# Kilometres per degree of latitude (and of longitude at the equator) on that sphere.
KM_PER_DEG_LAT = EARTH_RADIUS_KM * math.pi / 180.0


def haversine_km(lat1, lon1, lat2, lon2):
    """Great-circle distance in km between points given in degrees (broadcasts)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def unit_vectors(latlon: np.ndarray) -> np.ndarray:
    """Unit vectors (m, 3) of (lat, lon) rows given in degrees, for k-d tree radius queries."""
    latlon = np.asarray(latlon, dtype=float).reshape(-1, 2)
    lat = np.radians(latlon[:, 0])
    lon = np.radians(latlon[:, 1])
    return np.column_stack((np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)))


def chord(radius_km: float) -> float:
    """Chord length on the unit sphere of a great-circle distance in km."""
    # Beyond half the circumference every point is within range: cap at the diameter.
    angle = min(float(radius_km) / EARTH_RADIUS_KM, np.pi)
    return 2.0 * np.sin(angle / 2.0)


def great_circle_km(xyz: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Great-circle km from each unit vector row of xyz to one unit vector point."""
    d = np.asarray(xyz, dtype=float) - np.asarray(point, dtype=float)
    # The chord's length summed x, y, z in turn, as np.linalg.norm does, in place and by
    # component (a reduction over an axis of 3 is slow); chords are >= 0, so only the top
    # needs a clip.
    km = d[..., 0] * d[..., 0]
    km += d[..., 1] * d[..., 1]
    km += d[..., 2] * d[..., 2]
    np.sqrt(km, out=km)
    km /= 2.0
    np.minimum(km, 1.0, out=km)
    np.arcsin(km, out=km)
    km *= 2.0 * EARTH_RADIUS_KM
    return km


def coverage_matrix(node_xyz: np.ndarray, event_xyz: np.ndarray, radius_km: float) -> sp.csr_matrix:
    """Sparse (n_nodes, n_events) 0/1 matrix: 1 where the event is within radius_km of the node."""
    n, m = len(node_xyz), len(event_xyz)
    if n == 0 or m == 0:
        return sp.csr_matrix((n, m))
    pairs = cKDTree(node_xyz).sparse_distance_matrix(
        cKDTree(event_xyz), chord(radius_km), output_type="ndarray"
    )
    # Ones, not the distances: an event exactly on a node has distance 0 and must still count.
    ones = np.ones(len(pairs))
    return sp.csr_matrix((ones, (pairs["i"], pairs["j"])), shape=(n, m))


def disc_sum(grid: np.ndarray, lat: np.ndarray, lon: np.ndarray, radius_km: float) -> np.ndarray:
    """For each cell, the sum of grid over cells whose centres lie within radius_km of it.

    For each row offset, the cells within the radius form one contiguous run of columns, so
    each offset is a windowed sum along rows (cumulative sums). The runs come from the
    longitudes themselves, not a mean spacing: float32 grids are not evenly spaced, and a sum
    over a window of the grid must count the same cells as one over the whole grid. lon must
    ascend (HycomData's always does).
    """
    nlat, nlon = grid.shape
    dlat = float(np.min(np.abs(np.diff(lat)))) if nlat > 1 else 1.0
    # One row more than the radius spans: rows beyond it are skipped (no longitude within).
    max_rows = int(np.ceil(radius_km / (KM_PER_DEG_LAT * dlat))) + 1
    padded = np.concatenate([np.zeros((nlat, 1)), np.cumsum(grid, axis=1, dtype=float)], axis=1)
    out = np.zeros((nlat, nlon))
    phi = np.radians(lat)
    for di in range(-max_rows, max_rows + 1):
        rows = np.arange(max(0, -di), min(nlat, nlat - di))
        if rows.size == 0:
            continue
        reach = lon_reach(phi[rows], phi[rows + di], radius_km)
        for row, src, r in zip(rows, rows + di, reach, strict=True):
            if r < 0:
                continue
            lo, hi = _run(lon, lon, r)
            out[row] += padded[src, hi] - padded[src, lo]
    return out


def disc_mask(lat: np.ndarray, lon: np.ndarray, row: int, col: int, radius_km: float) -> np.ndarray:
    """The cells within radius_km of cell (row, col), as disc_sum counts them (bool grid)."""
    reach = lon_reach(np.radians(lat[row]), np.radians(lat), radius_km)
    mask = np.zeros((lat.size, lon.size), dtype=bool)
    for r in np.flatnonzero(reach >= 0):
        lo, hi = _run(lon, lon[col : col + 1], reach[r])
        mask[r, lo[0] : hi[0]] = True
    return mask


def lon_reach(phi1: np.ndarray, phi2: np.ndarray, radius_km: float) -> np.ndarray:
    """Largest longitude difference (degrees) within radius_km between latitudes phi1 and
    phi2 (radians), from the haversine formula; -1 where no longitude is within it."""
    half_angle = radius_km / EARTH_RADIUS_KM
    a = np.sin(half_angle / 2) ** 2 - np.sin((phi2 - phi1) / 2) ** 2
    ok = a >= 0
    ratio = np.where(ok, a / np.maximum(np.cos(phi1) * np.cos(phi2), 1e-12), 0.0)
    reach = 2 * np.degrees(np.arcsin(np.sqrt(np.clip(ratio, 0.0, 1.0))))
    return np.where(ok, reach, -1.0)


def _run(lon: np.ndarray, centres: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi) of the columns of lon within reach degrees of each centre longitude."""
    # The 1e-9 keeps a cell exactly at the edge, whatever the rounding of the subtraction.
    lo = np.searchsorted(lon, centres - reach - 1e-9, side="left")
    hi = np.searchsorted(lon, centres + reach + 1e-9, side="right")
    return lo, hi
