"""A plan request turned into the planner's Problem: the window of frames, each agent on its
start node, and others' holds as blocked cells and claims.

Pure: the functions take what the store and the database gave (frames, nodes, holds) and read
neither, so they are tested on values made in the test.
"""

import math
from datetime import datetime

import numpy as np

from app.config import Settings
from app.errors import InvalidRequestError, ReservationConflictError
from app.geo import KM_PER_DEG_LAT, haversine_km
from app.holds.model import Hold
from app.kg.pathlets import FrameInfo, current_index, first_open
from app.planner.models import Agent, Frame, Node, Problem
from app.planning.models import PlanRequest
from app.water import LAND, OUTSIDE, WaterMask


def plan_window(
    frames: list[FrameInfo], start: datetime | None, horizon: int | None, default: int, now
) -> list[FrameInfo]:
    """Frames k = 0..horizon from the start frame.

    A horizon the request asks for must fit the data; the default one is cut where they end.
    """
    ends = [f.end for f in frames]
    if start is not None:
        first = first_open(ends, start)
        if start < frames[0].start:
            begins = frames[0].start.isoformat()
            raise InvalidRequestError(
                f"start {start.isoformat()} is before the first frame ({begins})"
            )
        if first is None:
            last = frames[-1].start.isoformat()
            raise InvalidRequestError(f"start {start.isoformat()} is after the last frame ({last})")
    else:
        first = current_index(ends, now)
    if first == len(frames) - 1:
        raise InvalidRequestError(
            f"the plan would start at the data set's last frame ({frames[first].start.isoformat()})"
            ": there is no later frame to move into"
        )
    remaining = len(frames) - 1 - first
    if horizon is not None and horizon > remaining:
        raise InvalidRequestError(
            f"horizon {horizon} goes beyond the data: {remaining} frame(s) follow the start "
            f"frame ({frames[first].start.isoformat()})"
        )
    return frames[first : first + (horizon or default) + 1]


def assemble_problem(
    request: PlanRequest,
    settings: Settings,
    window: list[FrameInfo],
    nodes: list[Node],
    frames: list[Frame],
    holds: list[Hold],
    other_radius: dict[str, float | None],
    *,
    reach_cache: dict,
    previous: np.ndarray | None,
    targets: np.ndarray,
    water: WaterMask | None,
) -> Problem:
    """The Problem a request poses on a pathlet around others' holds (other_radius: their
    agents' observation radii; water: the data set's, None for one ingested without it)."""
    s = settings
    radius = {a.id: a.observation_radius_km or s.observation_radius_km for a in request.agents}
    blocked, claims = blocked_by_others(holds, other_radius, nodes, window, s.observation_radius_km)
    agents = place_agents(
        request, nodes, blocked, radius, s.bridge_spacing_deg, holds, window[0].end, water
    )
    return Problem(
        nodes=nodes,
        frames=frames,
        agents=agents,
        blocked=blocked,
        claims=claims,
        gamma=request.gamma if request.gamma is not None else s.gamma,
        lam=request.lambda_ if request.lambda_ is not None else s.lambda_,
        alpha=request.alpha if request.alpha is not None else s.alpha,
        beta=request.beta if request.beta is not None else s.beta,
        mu=s.mu,
        predictor=request.predictor,
        confidence_decay=s.confidence_decay,
        reach_cache=reach_cache,
        previous_events=previous,
        # The service reads one frame before the window: blend's climatology is that frame
        # and the present.
        history=[] if previous is None else [previous],
        targets=targets if request.target == "waypoints" else None,
        target_radius_km=s.observation_radius_km,
    )


def blocked_by_others(holds, other_radius, nodes, window, default_radius):
    """Others' holds as blocked (k, node) pairs and claims (k, lat, lon, radius)."""
    index = {n.id: i for i, n in enumerate(nodes)}
    blocked, claims = set(), []
    for hold in holds:
        for k, frame in enumerate(window):
            if hold.start < frame.end and hold.end > frame.start:
                if hold.waypoint in index:
                    node = nodes[index[hold.waypoint]]
                    blocked.add((k, index[hold.waypoint]))
                    radius = other_radius.get(hold.agent_id) or default_radius
                    claims.append((k, node.lat, node.lon, radius))
    return blocked, claims


def place_agents(
    request, nodes, blocked, radius, spacing_deg, holds, first_end, water=None
) -> list[Agent]:
    """Each agent on the nearest free node; positions on the data set's land, outside its grid
    or far from every node refused.

    When the nodes near a position are all held by others at the start (first_end: the end
    of the first frame), that is a conflict with those holds. Without water (a data set
    ingested before its mask was kept) only the distance to the nodes is checked.
    """
    lat = np.array([n.lat for n in nodes])
    lon = np.array([n.lon for n in nodes])
    # 1.5 lattice spacings: open water always has a node nearer; coasts may need the margin.
    max_km = 1.5 * spacing_deg * KM_PER_DEG_LAT
    taken = {node for k, node in blocked if k == 0}
    agents = []
    for i, a in enumerate(request.agents):
        where = f"agents[{i}].position ({a.position.lat}, {a.position.lon})"
        check_water(a.position, f"{where} of agent {a.id}", water)
        dist = haversine_km(a.position.lat, a.position.lon, lat, lon)
        free = [int(n) for n in np.argsort(dist, kind="stable") if int(n) not in taken]
        if (not free or dist[free[0]] > max_km) and dist.size and dist.min() <= max_km:
            near = {nodes[n].id for n in np.flatnonzero(dist <= max_km)}
            held = [h for h in holds if h.waypoint in near and h.start < first_end]
            if held:
                raise ReservationConflictError(
                    f"{where} of agent {a.id}: every node within {max_km:.0f} km is held by "
                    "another plan at the start",
                    details=[h.as_dict() for h in held],
                )
        if not free or dist[free[0]] > max_km:
            nearest = float(dist.min()) if dist.size else math.inf
            raise InvalidRequestError(
                f"{where} of agent {a.id} is {nearest:.0f} km from the nearest free node of the "
                f"data set (at most {max_km:.0f} km): outside the data set, or every node near "
                "it is reserved"
            )
        taken.add(free[0])
        recovery = None
        if a.recovery is not None:
            recovery = nearest_node(
                a.recovery, f"agents[{i}].recovery", a.id, lat, lon, max_km, water
            )
        endurance_s = a.endurance_h * 3600.0 if a.endurance_h is not None else None
        agents.append(
            Agent(
                a.id, free[0], a.speed_mps, radius[a.id], recovery=recovery, endurance_s=endurance_s
            )
        )
    return agents


def nearest_node(position, where: str, agent_id: str, lat, lon, max_km: float, water=None) -> int:
    """The node nearest a position, refusing land, places outside the grid and places far
    from every node."""
    label = f"{where} ({position.lat}, {position.lon}) of agent {agent_id}"
    check_water(position, label, water)
    dist = haversine_km(position.lat, position.lon, lat, lon)
    node = int(np.argmin(dist))
    if dist[node] > max_km:
        raise InvalidRequestError(
            f"{label} is {dist[node]:.0f} km from the nearest node of the data set "
            f"(at most {max_km:.0f} km) or outside this agent's reach"
        )
    return node


def check_water(position, label: str, water: WaterMask | None) -> None:
    """InvalidRequestError when a position is on the data set's land or outside its grid."""
    if water is None:
        return
    found = water.where(position.lat, position.lon)
    if found == LAND:
        raise InvalidRequestError(f"{label} is on land")
    if found == OUTSIDE:
        south, north, west, east = water.bounds()
        raise InvalidRequestError(
            f"{label} is outside the data set: its grid covers latitudes {south:.2f} to "
            f"{north:.2f} and longitudes {west:.2f} to {east:.2f}"
        )
