"""What WAITR believes about each frame's events: one Belief per frame k = 0..T.

A predictor is a function Problem -> list[Belief], registered in PREDICTORS under the name that
Problem.predictor selects. Predictors that need more history (e.g. "ted", which needs the frame
before k = 0) take it from the Problem like the others, so adding one is one function and one entry.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from app.errors import InvalidRequestError
from app.geo import KM_PER_DEG_LAT, chord, unit_vectors
from app.planner.models import Problem


@dataclass(frozen=True)
class Belief:
    """The events believed to happen in one frame, each with what it is believed to be worth.

    confidence is an event's confidence c0^k, times the trend factor for "ted" (so ted's may
    exceed 1: an event of a rising cluster stands for more than one). is_truth says the events
    are exactly that frame's true events in order, so that the indices of Problem.claimed[k]
    refer to them.
    """

    events: np.ndarray  # (m, 2) lat, lon
    confidence: np.ndarray  # (m,) >= 0
    is_truth: bool


def _events(problem: Problem, k: int) -> np.ndarray:
    return np.asarray(problem.frames[k].events, dtype=float).reshape(-1, 2)


# The blend predictor: the weight of the present at one frame of lead; the rest goes to the
# climatology (see blend).
BLEND_PRESENT = 0.6
# Of the forecast error at lead k, the share that is one drift common to every event; the
# rest is each event's own scatter.
DRIFT_SHARE = 0.8


def forecast(problem: Problem) -> list[Belief]:
    """Frame k's own events (the data set's forecast), with confidence c0^k.

    With Problem.forecast_error_km = e > 0 the forecast is wrong the way a model's is: at lead
    k >= 1 every event is displaced by one drift of DRIFT_SHARE * e * k km toward a bearing
    drawn per window, plus its own scatter, normal with a standard deviation of
    (1 - DRIFT_SHARE) * e * k km on each axis. Frame 0 is the present, observed exactly. The
    draws are seeded by the window's first frame index, so a run repeats.
    """
    c0 = problem.confidence_decay
    error = float(problem.forecast_error_km)
    rng = np.random.default_rng(abs(int(problem.frames[0].index)) if problem.frames else 0)
    bearing = rng.uniform(0.0, 2.0 * np.pi)
    beliefs = []
    for k in range(len(problem.frames)):
        events = _events(problem, k)
        if error > 0 and k > 0 and len(events):
            north = DRIFT_SHARE * error * k * np.cos(bearing)
            east = DRIFT_SHARE * error * k * np.sin(bearing)
            scatter = rng.normal(0.0, (1 - DRIFT_SHARE) * error * k, size=events.shape)
            cos_lat = np.maximum(np.cos(np.radians(events[:, 0])), 0.05)
            events = np.column_stack(
                (
                    events[:, 0] + (north + scatter[:, 0]) / KM_PER_DEG_LAT,
                    events[:, 1] + (east + scatter[:, 1]) / (KM_PER_DEG_LAT * cos_lat),
                )
            )
            beliefs.append(Belief(events, np.full(len(events), c0**k), is_truth=False))
        else:
            beliefs.append(Belief(events, np.full(len(events), c0**k), is_truth=True))
    return beliefs


def blend(problem: Problem) -> list[Belief]:
    """The present relaxed toward the climatology of the past: no future frame is looked at.

    At lead k the belief is frame 0's events worth c0^k * p^k (p = BLEND_PRESENT) and the
    events of every known frame (Problem.history and frame 0) worth c0^k * (1 - p^k) / n each
    (n frames). Events are changes that recur where fronts and eddies recur (PR's waypoints
    rest on that), so the further ahead, the more the long-run places are worth and the less
    today's exact cells. Without history it is persistence.
    """
    c0 = problem.confidence_decay
    present = _events(problem, 0)
    known = [np.asarray(h, dtype=float).reshape(-1, 2) for h in problem.history] + [present]
    climate = np.concatenate(known)
    beliefs = []
    for k in range(len(problem.frames)):
        keep = BLEND_PRESENT**k if problem.history else 1.0
        events = np.concatenate((present, climate)) if k > 0 and problem.history else present
        worth = np.full(len(present), c0**k * keep)
        if len(events) > len(present):
            worth = np.concatenate((worth, np.full(len(climate), c0**k * (1 - keep) / len(known))))
        beliefs.append(Belief(events, worth, is_truth=(k == 0)))
    return beliefs


# The station predictor (see station): an agent's own waypoint is believed worth at least this
# share of the best waypoint's present count, plus STATION_FLOOR events, which outweighs any
# node hazard penalty (severity is at most 1, and beta 1 by default).
STATION_SHARE = 0.75
STATION_FLOOR = 2.0
# The skill (share of a waypoint's count still there one frame later) believed before the past
# frames can measure it.
PRIOR_SKILL = 0.8
# A waypoint's believed count is spread over RING points at RING_SHARE of the observation
# radius around it: its own node sees all of them, its neighbours only some.
RING = 12
RING_SHARE = 0.97


def _waypoint_rows(problem: Problem) -> tuple[list[int], np.ndarray]:
    """The waypoint nodes' indices and their (lat, lon) rows."""
    index = [i for i, n in enumerate(problem.nodes) if n.kind == "waypoint"]
    rows = np.array([(problem.nodes[i].lat, problem.nodes[i].lon) for i in index], dtype=float)
    return index, rows.reshape(-1, 2)


def _rings(centres: np.ndarray, radius_km: float) -> np.ndarray:
    """RING points radius_km from each (lat, lon) centre, centre after centre."""
    angle = 2.0 * np.pi * np.arange(RING) / RING
    lat, lon = centres[:, :1], centres[:, 1:]
    cos_lat = np.maximum(np.cos(np.radians(lat)), 0.05)
    ring_lat = lat + radius_km * np.cos(angle) / KM_PER_DEG_LAT
    ring_lon = lon + radius_km * np.sin(angle) / (KM_PER_DEG_LAT * cos_lat)
    return np.column_stack((ring_lat.ravel(), ring_lon.ravel()))


def waypoint_skill(problem: Problem, waypoints: np.ndarray, radius_km: float) -> float | None:
    """Of the events near the waypoints in one known frame, the share still there a frame later.

    Measured over Problem.history and frame 0 as sum_w min(c_t(w), c_t+1(w)) / sum_w c_t(w),
    c_t(w) counting frame t's events within radius_km of waypoint w; None when no known frame
    but the last has events near a waypoint.
    """
    known = [np.asarray(h, dtype=float).reshape(-1, 2) for h in problem.history]
    counts = [_counts_around(waypoints, f, radius_km) for f in [*known, _events(problem, 0)]]
    kept = sum(float(np.minimum(a, b).sum()) for a, b in zip(counts, counts[1:], strict=False))
    seen = sum(float(a.sum()) for a in counts[:-1])
    return kept / seen if seen > 0 else None


def station(problem: Problem) -> list[Belief]:
    """Each waypoint's present count, fading by its measured skill; an agent's own waypoint kept.

    No future frame is looked at. Events recur at the waypoints (PR placed them where events
    recurred) rather than in the cells between, and today's clusters fade: at lead k >= 1 a
    waypoint is believed worth s^k times the events within the observation radius of it now (s:
    waypoint_skill, PRIOR_SKILL without history), spread over a ring only its own node sees
    whole. The waypoint an agent stands on is believed worth at least STATION_SHARE of the best
    waypoint's count now, plus STATION_FLOOR: moving costs frames in transit, so an agent leaves
    its station only for a clearly richer one. Frame 0 is the present, observed exactly.
    """
    index, waypoints = _waypoint_rows(problem)
    if not index:
        return persistence(problem)
    present = _events(problem, 0)
    beliefs = [Belief(present, np.ones(len(present)), is_truth=True)]
    radius = _density_radius_km(problem)
    now = _counts_around(waypoints, present, radius)
    skill = waypoint_skill(problem, waypoints, radius)
    skill = PRIOR_SKILL if skill is None else min(skill, 1.0)
    position = {node: w for w, node in enumerate(index)}
    stations = [position[a.start] for a in problem.agents if a.start in position]
    rings = _rings(waypoints, RING_SHARE * radius)
    for k in range(1, len(problem.frames)):
        worth = skill**k * now
        for w in stations:
            worth[w] = max(worth[w], STATION_SHARE * now.max()) + STATION_FLOOR
        beliefs.append(Belief(rings, np.repeat(worth, RING) / RING, is_truth=False))
    return beliefs


def persistence(problem: Problem) -> list[Belief]:
    """Frame 0's events believed to persist in every frame, with confidence c0^k."""
    c0 = problem.confidence_decay
    events = _events(problem, 0)
    return [
        Belief(events, np.full(len(events), c0**k), is_truth=(k == 0))
        for k in range(len(problem.frames))
    ]


def _density_radius_km(problem: Problem) -> float:
    """The r of the densities rho: the agents' observation radius (the largest, if they differ)."""
    return max(a.observation_radius_km for a in problem.agents)


def _counts_around(points: np.ndarray, events: np.ndarray, radius_km: float) -> np.ndarray:
    """For each point, how many of the events lie within radius_km of it."""
    if not len(points) or not len(events):
        return np.zeros(len(points))
    tree = cKDTree(unit_vectors(events))
    hits = tree.query_ball_point(unit_vectors(points), chord(radius_km), return_length=True)
    return np.asarray(hits, dtype=float)


def trend_factors(problem: Problem, lead: int) -> np.ndarray:
    """Per event of frame 0, ted's factor max(0, 1 + lead * g(e)) (see ted)."""
    events = _events(problem, 0)
    if problem.previous_events is None or not len(events):
        return np.ones(len(events))
    previous = np.asarray(problem.previous_events, dtype=float).reshape(-1, 2)
    r = _density_radius_km(problem)
    rho_now = _counts_around(events, events, r)  # >= 1: every event counts itself
    rho_before = _counts_around(events, previous, r)
    growth = (rho_now - rho_before) / rho_now
    return np.maximum(0.0, 1.0 + lead * growth)


def ted(problem: Problem) -> list[Belief]:
    """Frame 0's events, each worth c0^k * max(0, 1 + k * g(e)): persistence plus the trend.

    ALGORITHMS.md's ted believes rho_0(i) + k * (rho_0(i) - rho_prev(i)), clipped at 0, at node i
    and lead k. Rewards are summed over believed events (so that claims work on them), so the
    trend is put on the events: g(e) = (rho_0(e) - rho_prev(e)) / rho_0(e), the relative change of
    the event density around e, where rho_t(e) counts frame t's events within r of e (r: the
    agents' observation radius, the largest if they differ; Problem.previous_events is frame
    "-1"). A node then believes sum over its events e of c0^k * max(0, rho_0(e) + k * (rho_0(e) -
    rho_prev(e))) / rho_0(e), which is exactly c0^k * max(0, rho_0(i) + k * (rho_0(i) -
    rho_prev(i))) whenever the events within r of node i, in both frames, are the events within r
    of each of its frame-0 events (clusters that the node sees whole); elsewhere it is the
    average of the nearby clusters' trends. A node with no frame-0 event believes 0, as the
    clipped formula does. Without previous_events, g = 0: ted is persistence.
    """
    c0 = problem.confidence_decay
    events = _events(problem, 0)
    return [
        Belief(events, c0**k * trend_factors(problem, k), is_truth=(k == 0))
        for k in range(len(problem.frames))
    ]


def oracle(problem: Problem) -> list[Belief]:
    """The true events of every frame with confidence 1 (for upper bounds only)."""
    return [
        Belief(events, np.ones(len(events)), is_truth=True)
        for events in (_events(problem, k) for k in range(len(problem.frames)))
    ]


PREDICTORS: dict[str, Callable[[Problem], list[Belief]]] = {
    "forecast": forecast,
    "persistence": persistence,
    "oracle": oracle,
    "ted": ted,
    "blend": blend,
    "station": station,
}


def predict(problem: Problem) -> list[Belief]:
    """The beliefs of the predictor that Problem.predictor names."""
    try:
        predictor = PREDICTORS[problem.predictor]
    except (KeyError, TypeError):
        known = ", ".join(sorted(PREDICTORS))
        raise InvalidRequestError(
            f"unknown predictor {problem.predictor!r}; known: {known}"
        ) from None
    return predictor(problem)
