"""Checks of a Problem's values, and the per-frame masks of nodes no agent may occupy."""

import math

import numpy as np

from app.errors import InvalidRequestError
from app.planner.models import Agent, Problem


def _finite(value: float) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _latlon_rows(rows: object) -> bool:
    """Whether rows are finite (lat, lon) pairs (none at all counts)."""
    try:
        array = np.asarray(rows)
    except ValueError:
        return False  # ragged
    if not array.size:
        return True
    return (
        array.ndim == 2
        and array.shape[1] == 2
        and np.issubdtype(array.dtype, np.number)
        and bool(np.all(np.isfinite(array)))
    )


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
        if a.recovery is not None and not (
            isinstance(a.recovery, int | np.integer)
            and not isinstance(a.recovery, bool)
            and 0 <= a.recovery < n
        ):
            raise InvalidRequestError(f"agent {a.id}: recovery must be a node index in 0..{n - 1}")
        if a.endurance_s is not None and not (_finite(a.endurance_s) and a.endurance_s >= 0.0):
            raise InvalidRequestError(f"agent {a.id}: endurance_s must be a finite number >= 0")
    recovering = [a for a in problem.agents if a.recovery is not None]
    for i, a in enumerate(recovering):
        for b in recovering[i + 1 :]:
            # Each stays on its recovery node to the end, and a node holds one agent per frame.
            if a.recovery == b.recovery:
                raise InvalidRequestError(
                    f"agents {a.id} and {b.id} share the recovery node {a.recovery}; "
                    "a node holds one agent per frame, so each needs its own"
                )
    if problem.previous_events is not None:
        previous = np.asarray(problem.previous_events)
        if previous.size and (
            previous.ndim != 2
            or previous.shape[1] != 2
            or not np.issubdtype(previous.dtype, np.number)
            or not np.all(np.isfinite(previous))
        ):
            raise InvalidRequestError("previous_events must be finite (lat, lon) rows")
    for _k, node in problem.blocked:
        if not 0 <= node < n:
            raise InvalidRequestError(f"blocked node {node} is outside 0..{n - 1}")
    for k, indices in problem.claimed.items():
        if 0 <= k < len(problem.frames):
            m = len(problem.frames[k].events)
            if any(not 0 <= e < m for e in indices):
                raise InvalidRequestError(f"claimed[{k}] holds an event index outside 0..{m - 1}")
    if problem.targets is not None and not _latlon_rows(problem.targets):
        raise InvalidRequestError("targets must be finite (lat, lon) rows")
    if not all(_latlon_rows(past) for past in problem.history):
        raise InvalidRequestError("history must hold finite (lat, lon) rows per frame")
    if not (_finite(problem.forecast_error_km) and problem.forecast_error_km >= 0.0):
        raise InvalidRequestError(
            f"forecast_error_km must be a finite number >= 0, got {problem.forecast_error_km!r}"
        )
    if not (_finite(problem.target_radius_km) and problem.target_radius_km >= 0.0):
        raise InvalidRequestError(
            f"target_radius_km must be a finite number >= 0, got {problem.target_radius_km!r}"
        )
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


def last_step(problem: Problem, agent: Agent) -> int:
    """K: the last frame the agent may move into within its endurance (T without one)."""
    horizon = len(problem.frames) - 1
    if agent.endurance_s is None:
        return horizon
    elapsed = np.cumsum([0.0] + [float(f.duration_s) for f in problem.frames[:-1]])
    # A microsecond of slack: durations summed in floating point must not lose a frame that fits.
    fits = np.flatnonzero(elapsed <= float(agent.endurance_s) + 1e-6)
    return int(fits[-1])


def recovery_masks(problem: Problem, base: list[np.ndarray], agent_index: int) -> list[np.ndarray]:
    """base plus the recovery nodes of the other agents from their K on (they stay there)."""
    masks = [m.copy() for m in base]
    for b, other in enumerate(problem.agents):
        if b != agent_index and other.recovery is not None:
            for k in range(max(1, last_step(problem, other)), len(problem.frames)):
                masks[k][other.recovery] = True
    return masks


def recovery_message(problem: Problem, agent: Agent) -> str:
    """Why an agent's recovery point cannot be made, for InvalidRequestError."""
    if agent.endurance_s is not None:
        return (
            f"agent {agent.id} cannot reach its recovery point within its endurance of "
            f"{agent.endurance_s / 3600.0:g} h"
        )
    hours = sum(float(f.duration_s) for f in problem.frames[:-1]) / 3600.0
    return (
        f"agent {agent.id} cannot reach its recovery point by the end of the horizon ({hours:g} h)"
    )
