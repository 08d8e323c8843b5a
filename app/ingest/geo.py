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

    Exact on a regular lat/lon grid: for each row offset, the cells within the radius form one
    contiguous run of columns, so each offset is a windowed sum along rows (cumulative sums).
    """
    nlat, nlon = grid.shape
    dlon = float(np.mean(np.diff(lon))) if nlon > 1 else 1.0
    dlat = float(np.mean(np.diff(lat))) if nlat > 1 else 1.0
    max_rows = int(np.ceil(radius_km / (111.0 * abs(dlat)))) + 1
    padded = np.concatenate([np.zeros((nlat, 1)), np.cumsum(grid, axis=1, dtype=float)], axis=1)
    out = np.zeros((nlat, nlon))
    cols = np.arange(nlon)
    phi = np.radians(lat)
    half_angle = radius_km / EARTH_RADIUS_KM
    for di in range(-max_rows, max_rows + 1):
        rows = np.arange(max(0, -di), min(nlat, nlat - di))
        if rows.size == 0:
            continue
        p1, p2 = phi[rows], phi[rows + di]
        # Largest longitude difference within the radius, from the haversine formula.
        a = np.sin(half_angle / 2) ** 2 - np.sin((p2 - p1) / 2) ** 2
        ok = a >= 0
        ratio = np.where(ok, a / np.maximum(np.cos(p1) * np.cos(p2), 1e-12), 0.0)
        max_dl = 2 * np.degrees(np.arcsin(np.sqrt(np.clip(ratio, 0.0, 1.0))))
        width = np.where(ok, np.floor(max_dl / abs(dlon) + 1e-9), -1).astype(int)
        for row, src, w in zip(rows, rows + di, width, strict=True):
            if w < 0:
                continue
            lo = np.clip(cols - w, 0, nlon)
            hi = np.clip(cols + w + 1, 0, nlon)
            out[row] += padded[src, hi] - padded[src, lo]
    return out
