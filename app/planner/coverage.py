"""Which events each node covers in each frame, and what each event is still worth."""

import hashlib

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from app.planner.geo import chord, coverage_matrix, unit_vectors
from app.planner.models import Problem
from app.planner.predictors import predict

# Coverage matrices one shared dict keeps at most (a few per frame, predictor and radius).
SHARED_MATRICES = 256


class Coverage:
    """Events of frames k = 0..T with a value each; claiming an event sets its value to 0.

    fork() copies the values but shares the (immutable) coverage matrices, so planners can try
    claims per agent without recomputing the geometry.
    """

    def __init__(
        self,
        node_xyz: np.ndarray,
        events: list[np.ndarray],
        values: list[np.ndarray],
        shared: dict | None = None,
    ):
        """shared: a dict that keeps matrices for later Coverages of the same geometry."""
        self.node_xyz = node_xyz
        self.event_xyz = [unit_vectors(e) for e in events]
        self.value = [np.asarray(v, dtype=float).copy() for v in values]
        self._matrices: dict[tuple[int, float], sp.csr_matrix] = {}
        self._trees: dict[int, cKDTree] = {}
        self._shared = shared
        self._geometry: list[tuple] | None = None

    def fork(self) -> "Coverage":
        """A copy with its own values and the same shared geometry."""
        other = Coverage.__new__(Coverage)
        other.node_xyz = self.node_xyz
        other.event_xyz = self.event_xyz
        other.value = [v.copy() for v in self.value]
        other._matrices = self._matrices
        other._trees = self._trees
        other._shared = self._shared
        other._geometry = self._geometry
        return other

    def matrix(self, k: int, radius_km: float) -> sp.csr_matrix:
        """(n_nodes, n_events) 0/1 matrix of the events of frame k within radius_km of each node."""
        key = (k, float(radius_km))
        if key not in self._matrices:
            self._matrices[key] = self._shared_matrix(k, float(radius_km))
        return self._matrices[key]

    def _shared_matrix(self, k: int, radius_km: float) -> sp.csr_matrix:
        """The matrix from the shared dict, keyed by the geometry itself, or computed."""
        if self._shared is None:
            return coverage_matrix(self.node_xyz, self.event_xyz[k], radius_km)
        if self._geometry is None:
            # Digests of the coordinates: a plan over other nodes or other believed events
            # can never pick up a wrong matrix.
            nodes = _digest(self.node_xyz)
            self._geometry = [(nodes, _digest(e)) for e in self.event_xyz]
        key = ("coverage", *self._geometry[k], radius_km)
        matrix = self._shared.get(key)
        if matrix is None:
            matrix = coverage_matrix(self.node_xyz, self.event_xyz[k], radius_km)
            # Bounded: radii come from requests, and beliefs change with each planning step.
            if sum(1 for key in self._shared if key[0] == "coverage") < SHARED_MATRICES:
                self._shared[key] = matrix
        return matrix

    def covered(self, k: int, node: int, radius_km: float) -> np.ndarray:
        """Indices of the events of frame k within radius_km of node."""
        m = self.matrix(k, radius_km)
        return m.indices[m.indptr[node] : m.indptr[node + 1]]

    def node_values(self, k: int, radius_km: float) -> np.ndarray:
        """Per node, the summed value of the events of frame k within radius_km."""
        return self.matrix(k, radius_km) @ self.value[k]

    def value_at(self, k: int, node: int, radius_km: float) -> float:
        """Summed value of the events of frame k within radius_km of node."""
        return float(self.value[k][self.covered(k, node, radius_km)].sum())

    def claim_node(self, k: int, node: int, radius_km: float) -> None:
        """Make the events of frame k within radius_km of node worth nothing."""
        self.value[k][self.covered(k, node, radius_km)] = 0.0

    def claim_point(self, k: int, latlon: tuple[float, float], radius_km: float) -> None:
        """Make the events of frame k within radius_km of a (lat, lon) point worth nothing."""
        self.claim_points(k, np.array([latlon], dtype=float), radius_km)

    def claim_points(self, k: int, latlon: np.ndarray, radius_km: float) -> None:
        """Make the events of frame k within radius_km of any (lat, lon) row worth nothing."""
        if not len(self.event_xyz[k]) or not len(latlon):
            return
        if k not in self._trees:
            self._trees[k] = cKDTree(self.event_xyz[k])
        # One query for all points: others' holds can number hundreds per frame.
        hits = self._trees[k].query_ball_point(unit_vectors(latlon), chord(radius_km))
        claimed = [i for near in hits for i in near]
        self.value[k][np.asarray(claimed, dtype=np.int64)] = 0.0


def node_xyz(problem: Problem) -> np.ndarray:
    """Unit vectors of the problem's nodes, in index order."""
    return unit_vectors(np.array([(n.lat, n.lon) for n in problem.nodes], dtype=float))


def belief_coverage(problem: Problem) -> Coverage:
    """The predictor's believed events, worth their confidence unless another plan claims them."""
    beliefs = predict(problem)
    cov = Coverage(
        node_xyz(problem),
        [b.events for b in beliefs],
        [b.confidence for b in beliefs],
        shared=problem.reach_cache,
    )
    horizon = len(problem.frames)
    by_frame_radius: dict[tuple[int, float], list[tuple[float, float]]] = {}
    for k, lat, lon, radius_km in problem.claims:
        if 0 <= k < horizon:
            by_frame_radius.setdefault((k, radius_km), []).append((lat, lon))
    for (k, radius_km), points in by_frame_radius.items():
        cov.claim_points(k, np.array(points, dtype=float), radius_km)
    for k, indices in problem.claimed.items():
        # Indices name frame k's true events, so they only apply to a belief that is exactly those.
        if 0 <= k < horizon and beliefs[k].is_truth and indices:
            cov.value[k][np.fromiter(indices, dtype=np.int64)] = 0.0
    return cov


def truth_coverage(problem: Problem) -> Coverage:
    """The true events of every frame, each worth 1, ignoring other plans' claims."""
    events = [np.asarray(f.events, dtype=float).reshape(-1, 2) for f in problem.frames]
    return Coverage(
        node_xyz(problem), events, [np.ones(len(e)) for e in events], shared=problem.reach_cache
    )


def _digest(array: np.ndarray) -> tuple:
    """A key that identifies an array's shape and contents."""
    data = np.ascontiguousarray(array)
    return (data.shape, hashlib.blake2b(data.tobytes(), digest_size=16).digest())
