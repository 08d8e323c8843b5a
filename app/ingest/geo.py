"""Great-circle geometry on the HYCOM grid: distances, unit vectors, disc sums."""

import numpy as np

EARTH_RADIUS_KM = 6371.0088


def haversine_km(lat1, lon1, lat2, lon2):
    """Great-circle distance in km between points given in degrees (broadcasts)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def unit_vectors(lat, lon) -> np.ndarray:
    """Points in degrees as 3-D unit vectors, shape (n, 3), for k-d tree radius queries."""
    la, lo = np.radians(np.asarray(lat, float)), np.radians(np.asarray(lon, float))
    return np.column_stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])


def chord(radius_km: float) -> float:
    """The straight-line (chord) length on the unit sphere of a great-circle radius."""
    return 2.0 * np.sin(radius_km / EARTH_RADIUS_KM / 2.0)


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
    max_rows = int(np.ceil(radius_km / (111.0 * dlat))) + 1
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
