"""Checks of a Problem's values, and the per-frame masks of nodes no agent may occupy."""

import math

import numpy as np

from app.errors import InvalidRequestError
from app.planner.models import Problem


def _finite(value: float) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def validate_problem(problem: Problem) -> None:
    """Raise InvalidRequestError when the problem's values cannot be planned on."""
    n = len(problem.nodes)
    if n == 0:
        raise InvalidRequestError("the problem has no nodes")
    if not problem.frames:
        raise InvalidRequestError("the problem has no frames")
    if not problem.agents:
        raise InvalidRequestError("the problem has no agents")
    if not (_finite(problem.gamma) and 0.0 < problem.gamma <= 1.0):
        raise InvalidRequestError(f"gamma must be in (0, 1], got {problem.gamma!r}")
    if not (_finite(problem.confidence_decay) and 0.0 <= problem.confidence_decay <= 1.0):
        raise InvalidRequestError(
            f"confidence_decay must be in [0, 1], got {problem.confidence_decay!r}"
        )
    for name in ("lam", "alpha", "beta", "mu"):
        value = getattr(problem, name)
        if not (_finite(value) and value >= 0.0):
            raise InvalidRequestError(f"{name} must be a finite number >= 0, got {value!r}")
    for k, frame in enumerate(problem.frames):
        if not (_finite(frame.duration_s) and frame.duration_s >= 0.0):
            raise InvalidRequestError(f"frame {k}: duration_s must be >= 0")
        hazard = np.asarray(frame.node_hazard)
        if hazard.shape != (n,) or not np.all(np.isfinite(hazard)):
            raise InvalidRequestError(f"frame {k}: node_hazard must be {n} finite values")
        events = np.asarray(frame.events)
        if events.size and (events.ndim != 2 or events.shape[1] != 2):
            raise InvalidRequestError(f"frame {k}: events must be (lat, lon) rows")
    ids = [a.id for a in problem.agents]
    if len(set(ids)) != len(ids):
        raise InvalidRequestError("agent ids must be unique")
    starts = [a.start for a in problem.agents]
    if len(set(starts)) != len(starts):
        raise InvalidRequestError("two agents start on the same node")
    for a in problem.agents:
        if not (isinstance(a.start, int | np.integer) and 0 <= a.start < n):
            raise InvalidRequestError(f"agent {a.id}: start must be a node index in 0..{n - 1}")
        if not (_finite(a.speed_mps) and a.speed_mps > 0.0):
            raise InvalidRequestError(f"agent {a.id}: speed_mps must be > 0")
        if not (_finite(a.observation_radius_km) and a.observation_radius_km >= 0.0):
            raise InvalidRequestError(f"agent {a.id}: observation_radius_km must be >= 0")
    for _k, node in problem.blocked:
        if not 0 <= node < n:
            raise InvalidRequestError(f"blocked node {node} is outside 0..{n - 1}")
    for k, indices in problem.claimed.items():
        if 0 <= k < len(problem.frames):
            m = len(problem.frames[k].events)
            if any(not 0 <= e < m for e in indices):
                raise InvalidRequestError(f"claimed[{k}] holds an event index outside 0..{m - 1}")
    for claim in problem.claims:
        if len(claim) != 4 or not all(_finite(x) for x in claim[1:]) or claim[3] < 0:
            raise InvalidRequestError(f"a claim must be (k, lat, lon, radius_km >= 0): {claim!r}")


def blocked_masks(problem: Problem) -> list[np.ndarray]:
    """Per frame k, a boolean mask of the nodes that Problem.blocked forbids."""
    n = len(problem.nodes)
    masks = [np.zeros(n, dtype=bool) for _ in problem.frames]
    for k, node in problem.blocked:
        # Agents start where the caller put them, so frame 0 is never blocked; pairs outside the
        # horizon belong to other plans' frames and do not constrain this one.
        if 1 <= k < len(problem.frames):
            masks[k][node] = True
    return masks
