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
        # node_values by (k, radius) until a claim in frame k changes them; the arrays are
        # never changed in place, so forks may share them.
        self._node_values: dict[tuple[int, float], np.ndarray] = {}

    def fork(self) -> "Coverage":
        """A copy with its own values and the same shared geometry."""
        other = self.with_values([v.copy() for v in self.value])
        other._node_values = dict(self._node_values)
        return other

    def with_values(self, values: list[np.ndarray]) -> "Coverage":
        """A Coverage of the same geometry whose events have the given values, one per frame.

        The arrays are taken as they are, not copied: claims on it change them.
        """
        other = Coverage.__new__(Coverage)
        other.node_xyz = self.node_xyz
        other.event_xyz = self.event_xyz
        other.value = [np.asarray(v, dtype=float) for v in values]
        other._matrices = self._matrices
        other._trees = self._trees
        other._shared = self._shared
        other._geometry = self._geometry
        other._node_values = {}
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
        """Per node, the summed value of the events of frame k within radius_km (read-only)."""
        key = (k, float(radius_km))
        values = self._node_values.get(key)
        if values is None:
            values = self.matrix(k, radius_km) @ self.value[k]
            values.flags.writeable = False  # shared by forks
            self._node_values[key] = values
        return values

    def _changed(self, k: int) -> None:
        """Forget the node values of frame k: its event values changed."""
        for key in [key for key in self._node_values if key[0] == k]:
            del self._node_values[key]

    def value_at(self, k: int, node: int, radius_km: float) -> float:
        """Summed value of the events of frame k within radius_km of node."""
        return float(self.value[k][self.covered(k, node, radius_km)].sum())

    def zero(self, k: int, indices: np.ndarray) -> None:
        """Make the events of frame k at the given indices worth nothing."""
        self.value[k][np.asarray(indices, dtype=np.int64)] = 0.0
        self._changed(k)

    def claim_node(self, k: int, node: int, radius_km: float) -> None:
        """Make the events of frame k within radius_km of node worth nothing."""
        self.value[k][self.covered(k, node, radius_km)] = 0.0
        self._changed(k)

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
        self._changed(k)


def node_xyz(problem: Problem) -> np.ndarray:
    """Unit vectors of the problem's nodes, in index order."""
    return unit_vectors(np.array([(n.lat, n.lon) for n in problem.nodes], dtype=float))


def target_mask(problem: Problem, events: np.ndarray) -> np.ndarray:
    """Which (lat, lon) events belong to the problem's target set (see Problem.targets)."""
    events = np.asarray(events, dtype=float).reshape(-1, 2)
    if problem.targets is None:
        return np.ones(len(events), dtype=bool)
    targets = np.asarray(problem.targets, dtype=float).reshape(-1, 2)
    if not len(events) or not len(targets):
        return np.zeros(len(events), dtype=bool)
    # The same inclusive chord test as coverage_matrix, so a target waypoint's node sees
    # exactly the target events near it.
    near = cKDTree(unit_vectors(events)).query_ball_point(
        unit_vectors(targets), chord(problem.target_radius_km)
    )
    mask = np.zeros(len(events), dtype=bool)
    mask[[i for hits in near for i in hits]] = True
    return mask


def belief_coverage(problem: Problem) -> Coverage:
    """The predictor's believed target events, worth their confidence unless claimed."""
    beliefs = predict(problem)
    cov = Coverage(
        node_xyz(problem),
        [b.events for b in beliefs],
        [b.confidence * target_mask(problem, b.events) for b in beliefs],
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
            cov.zero(k, np.fromiter(indices, dtype=np.int64))
    return cov


def truth_coverage(problem: Problem, *, targeted: bool = False) -> Coverage:
    """The true events of every frame, each worth 1, ignoring other plans' claims.

    targeted: only the target set's events are worth 1, the others 0.
    """
    events = [np.asarray(f.events, dtype=float).reshape(-1, 2) for f in problem.frames]
    values = [
        target_mask(problem, e).astype(float) if targeted else np.ones(len(e)) for e in events
    ]
    return Coverage(node_xyz(problem), events, values, shared=problem.reach_cache)


def _digest(array: np.ndarray) -> tuple:
    """A key that identifies an array's shape and contents."""
    data = np.ascontiguousarray(array)
    return (data.shape, hashlib.blake2b(data.tobytes(), digest_size=16).digest())
