"""Which events each node covers in each frame, and what each event is still worth."""

import hashlib

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from app.geo import chord, coverage_matrix, unit_vectors
from app.planner.models import Problem
from app.planner.predictors import predict

# Coverage matrices one shared dict keeps at most (a few per frame, predictor and radius).
SHARED_MATRICES = 256
# Stacked matrices (every frame of a window in one) it keeps, the newest; a large window's
# transpose (Coverage.by_event) counts as one too.
SHARED_STACKS = 4
# Changed values recompute only the node values near them when the matrix has more than
# INCREMENTAL_FLOOR entries beyond INCREMENTAL_SHARE times those the changed events touch.
# Measured: at bench_planner's large scale (2.3 M entries) a path's events touch 2 % and the
# update takes 0.4 of the full product's time; below about 100 k entries its fixed cost of
# some 0.1 ms is more than the product's.
INCREMENTAL_SHARE = 8
INCREMENTAL_FLOOR = 100_000


class Coverage:
    """Events of frames k = 0..T with a value each; claiming an event sets its value to 0.

    The values of all frames live in one array, flat (frame k's are value[k], a view of it), so
    that a whole path's events are claimed, counted or summed in one step. fork() copies the
    values but shares the (immutable) coverage matrices, so planners can try claims per agent
    without recomputing the geometry.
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
        self._shared = shared
        self._geometry: list[tuple] = []
        if shared is None:
            self.event_xyz = [unit_vectors(e) for e in events]
        else:
            # Digests of the coordinates key what the shared dict keeps: a plan over other
            # nodes or other believed events can never pick up a wrong matrix.
            latlon = [np.ascontiguousarray(e, dtype=float).reshape(-1, 2) for e in events]
            nodes = _digest(node_xyz)
            self._geometry = [(nodes, _digest(e)) for e in latlon]
            self.event_xyz = [
                self._shared_xyz(e, key[1]) for e, key in zip(latlon, self._geometry, strict=True)
            ]
        counts = [len(e) for e in self.event_xyz]
        self._offsets = np.concatenate(([0], np.cumsum(counts, dtype=np.int64)))
        self.event_frames = np.repeat(np.arange(len(counts)), counts)  # the frame of flat[j]
        self._matrices: dict[tuple, sp.csr_matrix] = {}
        self._paths: dict[tuple, np.ndarray] = {}  # path_events by (radius, path)
        self._trees: dict[int, cKDTree] = {}
        flat = [np.asarray(v, dtype=float).ravel() for v in values]
        self._set_flat(np.concatenate(flat) if flat else np.zeros(0))
        # node_values of every frame by radius, as they were before the value changes listed
        # in _changes (flat indices), which all_node_values applies when it is next asked: a
        # claim nobody reads after costs nothing. The arrays are never changed in place, so
        # forks may share them.
        self._node_values: dict[float, np.ndarray] = {}
        self._changes: list[np.ndarray] = []

    def _set_flat(self, flat: np.ndarray) -> None:
        self.flat = flat
        bounds = self._offsets.tolist()
        self.value = [flat[lo:hi] for lo, hi in zip(bounds, bounds[1:], strict=False)]

    def fork(self) -> "Coverage":
        """A copy with its own values and the same shared geometry."""
        other = self._bare(self.flat.copy())
        other._node_values = dict(self._node_values)
        other._changes = list(self._changes)
        return other

    def with_flat(self, flat: np.ndarray) -> "Coverage":
        """A Coverage of the same geometry whose events have the given values (as flat is).

        The array is taken as it is, not copied: claims on it change it. Node values already
        known here carry over, recomputed only where an event's value differs.
        """
        other = self._bare(flat)
        if self._node_values:
            other._node_values = dict(self._node_values)
            other._changes = [*self._changes, np.flatnonzero(other.flat != self.flat)]
        return other

    def _bare(self, flat: np.ndarray) -> "Coverage":
        """A Coverage of the same geometry with the given values and no node values yet."""
        other = Coverage.__new__(Coverage)
        other.node_xyz = self.node_xyz
        other.event_xyz = self.event_xyz
        other._offsets = self._offsets
        other.event_frames = self.event_frames
        other._matrices = self._matrices
        other._paths = self._paths
        other._trees = self._trees
        other._shared = self._shared
        other._geometry = self._geometry
        other._set_flat(np.asarray(flat, dtype=float))
        other._node_values = {}
        other._changes = []
        return other

    def _values_after(self, changed: np.ndarray) -> dict[float, np.ndarray]:
        """The known node values by radius, brought up to date with the values now in flat.

        changed: the flat indices whose value may differ from what the known values were
        computed on. Only the rows of nodes near them are recomputed, each by the same row sum
        as all_node_values, so the values are exactly those a full product would give.
        """
        flat = self.flat
        after = {}
        for radius, values in self._node_values.items():
            if not len(changed):
                after[radius] = values
                continue
            stacked = self.stacked(radius)
            if stacked.nnz < INCREMENTAL_FLOOR:
                continue  # a small matrix: all_node_values' one product is cheaper
            by_event = self.by_event(radius)  # only now: it is as big as the stacked matrix
            pairs = int((by_event.indptr[changed + 1] - by_event.indptr[changed]).sum())
            if pairs * INCREMENTAL_SHARE + INCREMENTAL_FLOOR > stacked.nnz:
                continue  # many rows change: the one product is cheaper
            touched = np.zeros(values.size, dtype=bool)
            touched[by_event.indices[row_entries(by_event.indptr, changed)[0]]] = True
            rows = np.flatnonzero(touched)
            entries, lengths = row_entries(stacked.indptr, rows)
            indptr = np.concatenate(([0], np.cumsum(lengths)))
            part = sp.csr_matrix(
                (stacked.data[entries], stacked.indices[entries], indptr),
                shape=(len(rows), stacked.shape[1]),
            )
            new = values.copy()
            new.reshape(-1)[rows] = part @ flat
            new.flags.writeable = False  # shared by forks
            after[radius] = new
        return after

    def matrix(self, k: int, radius_km: float) -> sp.csr_matrix:
        """(n_nodes, n_events) 0/1 matrix of the events of frame k within radius_km of each node."""
        key = (k, float(radius_km))
        if key not in self._matrices:
            self._matrices[key] = self._shared_matrix(k, float(radius_km))
        return self._matrices[key]

    def stacked(self, radius_km: float) -> sp.csr_matrix:
        """Every frame's matrix in one: row k * n_nodes + i holds frame k's row i, over flat."""
        key = ("stacked", float(radius_km))
        if key not in self._matrices:
            self._matrices[key] = self._shared_stack(float(radius_km))
        return self._matrices[key]

    def by_event(self, radius_km: float) -> sp.csr_matrix:
        """The stacked matrix transposed: row j holds the (frame, node) rows flat[j] is near."""
        key = ("by event", float(radius_km))
        if key not in self._matrices:
            self._matrices[key] = self._shared_stack(float(radius_km), transposed=True)
        return self._matrices[key]

    def _shared_stack(self, radius_km: float, transposed: bool = False) -> sp.csr_matrix:
        """The stacked matrix (or its transpose) from the shared dict, keyed by every frame's
        geometry, or built."""
        if self._shared is None:
            return self._stack(radius_km, transposed)
        key = ("stacked", tuple(self._geometry), radius_km, transposed)
        matrix = self._shared.get(key)
        if matrix is None:
            matrix = self._stack(radius_km, transposed)
            # A stack repeats its frames' matrices, so only the newest few are kept (a planning
            # step's window moves on with every frame).
            # list(): a copy taken at once, as concurrent plans may share the dict.
            stacks = [other for other in list(self._shared) if other[0] == "stacked"]
            for old in stacks[: max(0, len(stacks) + 1 - SHARED_STACKS)]:
                self._shared.pop(old, None)
            self._shared[key] = matrix
        return matrix

    def _stack(self, radius_km: float, transposed: bool = False) -> sp.csr_matrix:
        """The frames' matrices as one: frame k's rows after frame k - 1's, columns over flat."""
        if transposed:
            return self.stacked(radius_km).T.tocsr()
        mats = [self.matrix(k, radius_km) for k in range(len(self.event_xyz))]
        n = len(self.node_xyz)
        shape = (len(mats) * n, int(self._offsets[-1]))
        if not mats:
            return sp.csr_matrix(shape)
        starts = np.concatenate(([0], np.cumsum([m.nnz for m in mats], dtype=np.int64)))
        indptr = np.concatenate(
            [m.indptr[:-1] + s for m, s in zip(mats, starts, strict=False)] + [starts[-1:]]
        )
        indices = np.concatenate([m.indices + o for m, o in zip(mats, self._offsets, strict=False)])
        data = np.concatenate([m.data for m in mats])
        return sp.csr_matrix((data, indices, indptr), shape=shape)

    def _shared_xyz(self, latlon: np.ndarray, digest: tuple) -> np.ndarray:
        """Unit vectors of (lat, lon) rows from the shared dict, or computed and kept."""
        key = ("xyz", digest)
        xyz = self._shared.get(key)
        if xyz is None:
            xyz = unit_vectors(latlon)
            xyz.flags.writeable = False  # shared by every Coverage of these events
            if sum(1 for key in list(self._shared) if key[0] == "xyz") < SHARED_MATRICES:
                self._shared[key] = xyz
        return xyz

    def _shared_matrix(self, k: int, radius_km: float) -> sp.csr_matrix:
        """The matrix from the shared dict, keyed by the geometry itself, or computed."""
        if self._shared is None:
            return coverage_matrix(self.node_xyz, self.event_xyz[k], radius_km)
        key = ("coverage", *self._geometry[k], radius_km)
        matrix = self._shared.get(key)
        if matrix is None:
            matrix = coverage_matrix(self.node_xyz, self.event_xyz[k], radius_km)
            # Bounded: radii come from requests, and beliefs change with each planning step.
            if sum(1 for key in list(self._shared) if key[0] == "coverage") < SHARED_MATRICES:
                self._shared[key] = matrix
        return matrix

    def covered(self, k: int, node: int, radius_km: float) -> np.ndarray:
        """Indices of the events of frame k within radius_km of node."""
        m = self.matrix(k, radius_km)
        return m.indices[m.indptr[node] : m.indptr[node + 1]]

    def path_events(self, path: list[int], radius_km: float) -> tuple[np.ndarray, np.ndarray]:
        """The flat indices of the events a path covers (path[k] in frame k), frame by frame,
        and how many there are in each frame."""
        key = (float(radius_km), *map(int, path))
        found = self._paths.get(key)
        if found is None:
            m = self.stacked(radius_km)
            rows = np.arange(len(path)) * len(self.node_xyz) + np.asarray(path, dtype=np.int64)
            entries, lengths = row_entries(m.indptr, rows)
            found = (m.indices[entries], lengths)
            self._paths[key] = found
        return found

    def paths_events(self, paths: list[list[int]], radius_km: float) -> np.ndarray:
        """The flat indices of the events any of the paths covers (once per path), in one step."""
        if not paths:
            return np.zeros(0, dtype=np.int64)
        m = self.stacked(radius_km)
        steps = np.arange(len(paths[0])) * len(self.node_xyz)
        rows = (steps + np.asarray(paths, dtype=np.int64)).ravel()
        return m.indices[row_entries(m.indptr, rows)[0]]

    def path_values(self, path: list[int], radius_km: float) -> np.ndarray:
        """Per frame k, the summed value of the events path[k] covers."""
        events, lengths = self.path_events(path, radius_km)
        frames = np.repeat(np.arange(len(path)), lengths)
        return np.bincount(frames, weights=self.flat[events], minlength=len(path))

    def claim_path(self, path: list[int], radius_km: float) -> None:
        """Make the events a path covers (frame k at path[k]) worth nothing."""
        events = self.path_events(path, radius_km)[0]
        self.flat[events] = 0.0
        self._changes.append(events)

    def node_values(self, k: int, radius_km: float) -> np.ndarray:
        """Per node, the summed value of the events of frame k within radius_km (read-only)."""
        return self.all_node_values(radius_km)[k]

    def all_node_values(self, radius_km: float) -> np.ndarray:
        """(frames, nodes): node_values of every frame, in one product (read-only)."""
        key = float(radius_km)
        if self._changes:
            self._node_values = self._values_after(np.concatenate(self._changes))
            self._changes = []
        values = self._node_values.get(key)
        if values is None:
            n = len(self.node_xyz)
            values = (self.stacked(key) @ self.flat).reshape(len(self.event_xyz), n)
            values.flags.writeable = False  # shared by forks
            self._node_values[key] = values
        return values

    def zero(self, k: int, indices: np.ndarray) -> None:
        """Make the events of frame k at the given indices worth nothing."""
        self.value[k][np.asarray(indices, dtype=np.int64)] = 0.0
        self._node_values, self._changes = {}, []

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
        self._node_values, self._changes = {}, []


def row_entries(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the given rows' entries in a CSR layout with this indptr, row after row,
    and how many each row has."""
    lo = indptr[rows]
    lengths = indptr[rows + 1] - lo
    # Row r's entries lo[r]:lo[r] + lengths[r], all rows in one step.
    shift = np.repeat(lo - (np.cumsum(lengths) - lengths), lengths)
    return np.arange(len(shift)) + shift, lengths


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
