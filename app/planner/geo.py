"""Great-circle geometry on 3-D unit vectors, and which nodes cover which events."""

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

EARTH_RADIUS_KM = 6371.0088


def unit_vectors(latlon: np.ndarray) -> np.ndarray:
    """Unit vectors (m, 3) of (lat, lon) rows given in degrees."""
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
