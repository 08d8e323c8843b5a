"""app.planning.problem on values made here: the window of frames, others' holds as blocked
cells and claims, agents placed on nodes, and the Problem a request poses (no store, no
database)."""

from datetime import datetime, timedelta

import networkx as nx
import numpy as np
import pytest

from app.config import Settings
from app.errors import InvalidRequestError, ReservationConflictError
from app.geo import KM_PER_DEG_LAT
from app.holds.model import Hold
from app.planner.models import Agent, Frame, Node
from app.planning.models import PlanRequest
from app.planning.problem import (
    assemble_problem,
    blocked_by_others,
    nearest_node,
    place_agents,
    plan_window,
)
from app.water import LAND as LAND_CELL
from app.water import OCEAN, OUTSIDE, WaterMask
from tests.planning.values import HOUR, T0, infos, lon_at

SPACING_DEG = 0.25
MAX_KM = 1.5 * SPACING_DEG * KM_PER_DEG_LAT  # 41.7 km: what place_agents accepts
# The tests' data set: a 0.25 degree grid over 1 S to 1 N and 1 W to 4 E, all ocean but its
# northern row.
GRID_LAT, GRID_LON = np.arange(-1.0, 1.01, 0.25), np.arange(-1.0, 4.01, 0.25)
WATER = WaterMask(
    lat=GRID_LAT,
    lon=GRID_LON,
    ocean=np.broadcast_to((GRID_LAT < 1.0)[:, None], (GRID_LAT.size, GRID_LON.size)).copy(),
)
LAND = (1.0, 0.0)  # the grid's land row
OUTSIDE_GRID = (0.0, 4.5)  # east of the grid's last cell (4.125 E)


def equator_nodes(xs_km: list[float]) -> list[Node]:
    """Waypoints n0, n1, ... at the given km east of (0, 0)."""
    return [Node(f"n{i}", 0.0, lon_at(x)) for i, x in enumerate(xs_km)]


def hold(waypoint: str, start: datetime, end: datetime, agent_id: str = "other", **kw) -> Hold:
    """A held reservation of another plan."""
    fields = {
        "id": f"h-{waypoint}-{start:%H%M}",
        "plan_id": "p-other",
        "agent_id": agent_id,
        "waypoint": waypoint,
        "start": start,
        "end": end,
        "status": "held",
        "expires_at": T0 + timedelta(days=1),
    }
    return Hold(**{**fields, **kw})


def agent_json(agent_id: str, x_km: float | None = None, *, at=None, **extra) -> dict:
    """An agent of a plan request at x_km east of (0, 0) (or at a (lat, lon))."""
    lat, lon = at if at is not None else (0.0, lon_at(x_km))
    return {"id": agent_id, "position": {"lat": lat, "lon": lon}, "speed_mps": 1.0, **extra}


def request(*agents: dict, **fields) -> PlanRequest:
    """A plan request of the given agents."""
    return PlanRequest.model_validate({"agents": list(agents), **fields})


def place(
    req: PlanRequest, nodes, blocked=(), holds=(), radius=None, first_end=T0 + HOUR, water=WATER
):
    """place_agents with the lattice spacing of the tests and a radius of 55.6 km each."""
    radius = radius or {a.id: 55.6 for a in req.agents}
    return place_agents(
        req, nodes, set(blocked), radius, SPACING_DEG, list(holds), first_end, water
    )


def test_the_test_positions_are_where_the_tests_say():
    assert WATER.where(*LAND) == LAND_CELL
    assert WATER.where(0.0, 0.0) == OCEAN
    assert WATER.where(0.0, lon_at(300.0)) == OCEAN
    assert WATER.where(*OUTSIDE_GRID) == OUTSIDE
    assert MAX_KM == pytest.approx(41.698, abs=1e-3)


# plan_window


def test_a_start_before_the_first_frame_is_refused():
    frames = infos(5)
    with pytest.raises(InvalidRequestError, match="before the first frame") as caught:
        plan_window(frames, T0 - timedelta(minutes=1), None, 3, T0)
    assert "(2024-01-01T00:00:00+00:00)" in caught.value.message


@pytest.mark.parametrize("after", [timedelta(0), timedelta(minutes=1), timedelta(days=3)])
def test_a_start_after_the_last_frame_is_refused(after):
    frames = infos(5)  # the last frame ends at T0 + 5 h
    with pytest.raises(InvalidRequestError, match="is after the last frame") as caught:
        plan_window(frames, T0 + 5 * HOUR + after, None, 3, T0)
    assert caught.value.message.endswith("(2024-01-01T04:00:00+00:00)")


@pytest.mark.parametrize("offset", [timedelta(hours=4), timedelta(hours=4, minutes=59)])
def test_a_start_in_the_last_frame_has_no_later_frame(offset):
    frames = infos(5)
    with pytest.raises(InvalidRequestError, match="no later frame") as caught:
        plan_window(frames, T0 + offset, None, 3, T0)
    assert "last frame (2024-01-01T04:00:00+00:00)" in caught.value.message


def test_now_in_the_last_frame_has_no_later_frame_either():
    with pytest.raises(InvalidRequestError, match="no later frame"):
        plan_window(infos(5), None, None, 3, T0 + 4 * HOUR + timedelta(minutes=5))


def test_a_requested_horizon_longer_than_the_data_is_refused():
    frames = infos(5)
    with pytest.raises(InvalidRequestError, match="goes beyond the data") as caught:
        plan_window(frames, T0 + HOUR, 4, 3, T0)
    message = caught.value.message
    assert message.startswith("horizon 4 goes beyond the data: 3 frame(s) follow")
    assert "start frame (2024-01-01T01:00:00+00:00)" in message


def test_a_requested_horizon_that_just_fits_is_served_whole():
    window = plan_window(infos(5), T0 + HOUR, 3, 1, T0)
    assert [f.index for f in window] == [1, 2, 3, 4]


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_the_window_holds_horizon_plus_one_frames_from_the_start_frame(horizon):
    window = plan_window(infos(8), T0 + 2 * HOUR, horizon, 6, T0)
    assert len(window) == horizon + 1
    assert [f.index for f in window] == list(range(2, 3 + horizon))


def test_the_default_horizon_is_used_without_a_requested_one():
    window = plan_window(infos(10), T0, None, 3, T0)
    assert [f.index for f in window] == [0, 1, 2, 3]


def test_the_default_horizon_is_cut_where_the_frames_end():
    window = plan_window(infos(5), T0 + 2 * HOUR, None, 10, T0)
    assert [f.index for f in window] == [2, 3, 4]


def test_a_start_inside_a_frame_starts_with_that_frame():
    window = plan_window(infos(5), T0 + HOUR + timedelta(minutes=30), 2, 6, T0)
    assert [f.index for f in window] == [1, 2, 3]


def test_a_start_at_a_frames_end_starts_with_the_next_frame():
    window = plan_window(infos(5), T0 + 2 * HOUR, 1, 6, T0)
    assert [f.index for f in window] == [2, 3]


def test_a_start_at_the_first_frames_start_is_accepted():
    assert plan_window(infos(3), T0, 1, 6, T0)[0].index == 0


@pytest.mark.parametrize(
    ("now", "first"),
    [
        (T0 + 2 * HOUR + timedelta(minutes=30), 2),  # inside frame 2
        (T0 + 2 * HOUR, 2),  # frame 1 is over at its end
        (T0 - timedelta(days=1), 0),  # before the data: its first frame
        (T0 + timedelta(days=2), 0),  # an archive wholly in the past plans from its start
    ],
)
def test_without_a_start_the_window_starts_at_the_current_frame(now, first):
    window = plan_window(infos(6), None, 2, 6, now)
    assert [f.index for f in window] == [first, first + 1, first + 2]


def test_without_a_start_a_requested_horizon_must_fit_after_the_current_frame():
    with pytest.raises(InvalidRequestError, match="horizon 3 goes beyond the data: 2 frame"):
        plan_window(infos(5), None, 3, 6, T0 + 2 * HOUR + timedelta(minutes=1))


# blocked_by_others


def test_only_frames_overlapping_a_hold_are_blocked():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    window = infos(4)
    # [1 h, 2 h) touches frames 0 and 2 at their ends: only frame 1 overlaps it.
    holds = [hold("n1", T0 + HOUR, T0 + 2 * HOUR)]
    blocked, claims = blocked_by_others(holds, {}, nodes, window, 55.6)
    assert blocked == {(1, 1)}
    assert claims == [(1, 0.0, nodes[1].lon, 55.6)]


def test_a_hold_across_frames_blocks_each_frame_it_overlaps():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    holds = [hold("n2", T0 + timedelta(minutes=30), T0 + 2 * HOUR + timedelta(minutes=1))]
    blocked, claims = blocked_by_others(holds, {}, nodes, infos(5), 30.0)
    assert blocked == {(0, 2), (1, 2), (2, 2)}
    assert [c[0] for c in claims] == [0, 1, 2]
    assert all(c[1:] == (0.0, nodes[2].lon, 30.0) for c in claims)


def test_blocked_frames_count_from_the_windows_first_frame():
    nodes = equator_nodes([0.0, 20.0])
    window = infos(6)[3:]  # frames 3, 4, 5 as k = 0, 1, 2
    holds = [hold("n0", T0 + 4 * HOUR, T0 + 5 * HOUR)]
    blocked, claims = blocked_by_others(holds, {}, nodes, window, 55.6)
    assert blocked == {(1, 0)}
    assert claims == [(1, 0.0, 0.0, 55.6)]


def test_holds_outside_the_window_block_nothing():
    nodes = equator_nodes([0.0, 20.0])
    holds = [hold("n0", T0 - 2 * HOUR, T0), hold("n1", T0 + 3 * HOUR, T0 + 9 * HOUR)]
    assert blocked_by_others(holds, {}, nodes, infos(3), 55.6) == (set(), [])


def test_holds_of_waypoints_outside_the_nodes_are_ignored():
    nodes = equator_nodes([0.0, 20.0])
    holds = [hold("elsewhere", T0, T0 + 3 * HOUR), hold("n1", T0, T0 + HOUR)]
    blocked, claims = blocked_by_others(holds, {"other": 10.0}, nodes, infos(3), 55.6)
    assert blocked == {(0, 1)}
    assert claims == [(0, 0.0, nodes[1].lon, 10.0)]


def test_a_claims_radius_is_the_other_agents_or_the_default():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    holds = [
        hold("n0", T0, T0 + HOUR, agent_id="known"),
        hold("n1", T0, T0 + HOUR, agent_id="unset"),
        hold("n2", T0, T0 + HOUR, agent_id="unlisted"),
    ]
    radii = {"known": 12.5, "unset": None}
    blocked, claims = blocked_by_others(holds, radii, nodes, infos(2), 55.6)
    assert blocked == {(0, 0), (0, 1), (0, 2)}
    assert [(c[0], c[3]) for c in claims] == [(0, 12.5), (0, 55.6), (0, 55.6)]


# place_agents and nearest_node


def test_an_agent_starts_on_the_nearest_free_node():
    nodes = equator_nodes([0.0, 20.0, 40.0, 100.0])
    agents = place(request(agent_json("a", 27.0)), nodes, radius={"a": 33.0})
    assert agents == [Agent("a", 1, 1.0, 33.0, recovery=None, endurance_s=None)]


def test_a_node_held_at_the_start_is_passed_over_for_the_next_nearest():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    holds = [hold("n1", T0, T0 + HOUR)]
    agents = place(request(agent_json("a", 22.0)), nodes, blocked={(0, 1)}, holds=holds)
    # n1 is 2 km away but held; n2 (18 km) is nearer than n0 (22 km).
    assert agents[0].start == 2


def test_a_node_blocked_only_later_is_still_a_start():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    agents = place(request(agent_json("a", 21.0)), nodes, blocked={(1, 1), (2, 1)})
    assert agents[0].start == 1


def test_a_position_on_land_is_refused():
    nodes = equator_nodes([0.0, 20.0])
    with pytest.raises(InvalidRequestError, match="on land") as caught:
        place(request(agent_json("ok", 0.0), agent_json("shore", at=LAND)), nodes)
    assert caught.value.message == "agents[1].position (1.0, 0.0) of agent shore is on land"


def test_a_position_outside_the_data_sets_grid_is_refused_with_its_bounds():
    nodes = equator_nodes([0.0, 20.0, 500.0])  # a node near it, but the grid ends first
    with pytest.raises(InvalidRequestError, match="outside the data set") as caught:
        place(request(agent_json("east", at=OUTSIDE_GRID)), nodes)
    assert caught.value.message == (
        "agents[0].position (0.0, 4.5) of agent east is outside the data set: its grid covers "
        "latitudes -1.12 to 1.12 and longitudes -1.12 to 4.12"
    )


def test_without_a_water_mask_only_the_distance_to_the_nodes_counts():
    # A data set ingested before its mask was kept: what a mask would call land is accepted.
    nodes = equator_nodes([0.0])
    req = request(agent_json("a", at=(0.3, 0.0)))
    with pytest.raises(InvalidRequestError, match="on land"):
        place(req, nodes, water=WaterMask(GRID_LAT, GRID_LON, np.zeros_like(WATER.ocean)))
    assert place(req, nodes, water=None)[0].start == 0


def test_a_position_far_from_every_node_is_refused():
    nodes = equator_nodes([0.0, 20.0])
    with pytest.raises(InvalidRequestError, match="from the nearest free node") as caught:
        place(request(agent_json("far", 120.0)), nodes)
    assert "of agent far is 100 km from the nearest free node" in caught.value.message
    assert "(at most 42 km)" in caught.value.message


def test_a_position_just_within_the_margin_is_accepted():
    nodes = equator_nodes([0.0])
    assert place(request(agent_json("a", MAX_KM - 0.01)), nodes)[0].start == 0
    with pytest.raises(InvalidRequestError, match="42 km from the nearest free node"):
        place(request(agent_json("a", MAX_KM + 0.01)), nodes)


def test_no_nodes_at_all_is_refused_as_infinitely_far():
    with pytest.raises(InvalidRequestError, match="is inf km from the nearest free node"):
        place(request(agent_json("a", 0.0)), [])


def test_every_near_node_held_at_the_start_is_a_conflict_with_those_holds():
    nodes = equator_nodes([0.0, 30.0, 200.0])
    holds = [
        hold("n0", T0, T0 + 2 * HOUR),
        hold("n1", T0 + timedelta(minutes=30), T0 + HOUR),
        hold("n2", T0, T0 + HOUR),  # held too, but 190 km away
        hold("n0", T0 + HOUR, T0 + 2 * HOUR, id="later"),  # starts after the first frame
    ]
    blocked = {(0, 0), (0, 1), (0, 2), (1, 0)}
    with pytest.raises(ReservationConflictError, match="is held by another plan") as caught:
        place(request(agent_json("a", 10.0)), nodes, blocked=blocked, holds=holds)
    error = caught.value
    assert "every node within 42 km is held by another plan at the start" in error.message
    assert error.message.startswith("agents[0].position (0.0, ")
    assert error.details == [holds[0].as_dict(), holds[1].as_dict()]
    assert error.details[0]["reservation_id"] == "h-n0-0000"


def test_near_nodes_blocked_without_a_hold_at_the_start_are_refused_as_reserved():
    nodes = equator_nodes([0.0, 200.0])
    holds = [hold("n0", T0 + HOUR, T0 + 2 * HOUR)]  # starts at the first frame's end
    with pytest.raises(InvalidRequestError, match="every node near it is reserved") as caught:
        place(request(agent_json("a", 0.0)), nodes, blocked={(0, 0)}, holds=holds)
    assert not isinstance(caught.value, ReservationConflictError)
    assert "is 0 km from the nearest free node" in caught.value.message


def test_two_agents_near_one_node_get_different_nodes():
    nodes = equator_nodes([0.0, 30.0, 300.0])
    agents = place(request(agent_json("a", 1.0), agent_json("b", 2.0)), nodes)
    assert [(a.id, a.start) for a in agents] == [("a", 0), ("b", 1)]


def test_a_second_agent_with_no_free_node_left_is_refused():
    nodes = equator_nodes([0.0, 300.0])
    with pytest.raises(InvalidRequestError, match=r"agents\[1\].*of agent b is 0 km from"):
        place(request(agent_json("a", 0.0), agent_json("b", 0.0)), nodes)


def test_the_recovery_position_maps_to_its_nearest_node():
    nodes = equator_nodes([0.0, 20.0, 100.0])
    recovery = {"lat": 0.0, "lon": lon_at(95.0)}
    agents = place(request(agent_json("a", 0.0, recovery=recovery)), nodes)
    assert agents[0].recovery == 2
    assert agents[0].start == 0


def test_a_recovery_node_may_be_held_at_the_start():
    # The recovery is where the plan ends: a hold at frame 0 does not move it.
    nodes = equator_nodes([0.0, 20.0])
    recovery = {"lat": 0.0, "lon": lon_at(20.0)}
    agents = place(request(agent_json("a", 0.0, recovery=recovery)), nodes, blocked={(0, 1)})
    assert agents[0].recovery == 1


def test_a_recovery_on_land_is_refused():
    nodes = equator_nodes([0.0])
    req = request(agent_json("a", 0.0, recovery={"lat": LAND[0], "lon": LAND[1]}))
    with pytest.raises(InvalidRequestError, match="on land") as caught:
        place(req, nodes)
    assert caught.value.message == "agents[0].recovery (1.0, 0.0) of agent a is on land"


def test_a_recovery_outside_the_grid_is_refused():
    req = request(agent_json("a", 0.0, recovery={"lat": 0.0, "lon": 4.5}))
    with pytest.raises(InvalidRequestError, match="recovery .* is outside the data set"):
        place(req, equator_nodes([0.0, 500.0]))


def test_a_recovery_far_from_every_node_is_refused():
    nodes = equator_nodes([0.0])
    req = request(agent_json("a", 0.0, recovery={"lat": 0.0, "lon": lon_at(80.0)}))
    with pytest.raises(InvalidRequestError, match="from the nearest node of the data") as caught:
        place(req, nodes)
    assert caught.value.message.startswith("agents[0].recovery (0.0, ")
    assert "of agent a is 80 km from the nearest node" in caught.value.message


def test_nearest_node_picks_the_nearest_of_all():
    nodes = equator_nodes([0.0, 20.0, 40.0])
    lat = np.array([n.lat for n in nodes])
    lon = np.array([n.lon for n in nodes])
    req = request(agent_json("a", 0.0, recovery={"lat": 0.0, "lon": lon_at(33.0)}))
    assert nearest_node(req.agents[0].recovery, "here", "a", lat, lon, MAX_KM) == 2
    with pytest.raises(InvalidRequestError, match="of agent a is 13 km from the nearest node"):
        nearest_node(req.agents[0].recovery, "here", "a", lat[:2], lon[:2], 10.0)


@pytest.mark.parametrize(("hours", "seconds"), [(2.5, 9000.0), (1.0, 3600.0), (None, None)])
def test_the_endurance_is_converted_to_seconds(hours, seconds):
    extra = {} if hours is None else {"endurance_h": hours}
    agents = place(request(agent_json("a", 0.0, **extra)), equator_nodes([0.0]))
    assert agents[0].endurance_s == seconds


def test_each_agent_gets_its_own_radius_and_speed():
    nodes = equator_nodes([0.0, 30.0])
    a, b = agent_json("a", 0.0), {**agent_json("b", 30.0), "speed_mps": 2.5}
    agents = place(request(a, b), nodes, radius={"a": 10.0, "b": 70.0})
    assert [(x.speed_mps, x.observation_radius_km) for x in agents] == [(1.0, 10.0), (2.5, 70.0)]


# assemble_problem


def tiny_frames(n_frames: int, nodes: list[Node]) -> list[Frame]:
    """Frames over a line graph of the nodes (10 km edges), one event at node 0 each."""
    graph = nx.DiGraph()
    graph.add_nodes_from(range(len(nodes)))
    for i in range(len(nodes) - 1):
        for a, b in ((i, i + 1), (i + 1, i)):
            graph.add_edge(a, b, distance_km=10.0, hazard_exposure=0.0, current_along_mps=0.0)
    return [
        Frame(
            k,
            f"2024-01-01T0{k}:00:00Z",
            3600.0,
            graph,
            np.zeros(len(nodes)),
            np.array([[nodes[0].lat, nodes[0].lon]]),
        )
        for k in range(n_frames)
    ]


SETTINGS = Settings().model_copy(
    update={
        "gamma": 0.7,
        "lambda_": 0.02,
        "alpha": 2.0,
        "beta": 3.0,
        "mu": 4.0,
        "confidence_decay": 0.8,
        "observation_radius_km": 25.0,
        "bridge_spacing_deg": SPACING_DEG,
    }
)


def assemble(req, *, holds=(), other_radius=None, previous=None, targets=None, settings=None):
    """assemble_problem on three nodes 10 km apart over three frames."""
    nodes = equator_nodes([0.0, 10.0, 20.0])
    window = infos(3)
    targets = np.array([[0.0, nodes[2].lon]]) if targets is None else targets
    return assemble_problem(
        req,
        settings or SETTINGS,
        window,
        nodes,
        tiny_frames(3, nodes),
        list(holds),
        other_radius or {},
        reach_cache={"kept": True},
        previous=previous,
        targets=targets,
        water=WATER,
    )


def test_weights_default_to_the_settings():
    problem = assemble(request(agent_json("a", 0.0)))
    assert (problem.gamma, problem.lam, problem.alpha, problem.beta) == (0.7, 0.02, 2.0, 3.0)
    assert problem.mu == 4.0
    assert problem.confidence_decay == 0.8
    assert problem.target_radius_km == 25.0
    assert problem.predictor == "forecast"


def test_the_requests_weights_win_over_the_settings():
    req = request(
        agent_json("a", 0.0), gamma=0.5, alpha=0.25, beta=0.0, predictor="ted", **{"lambda": 0.0}
    )
    problem = assemble(req)
    # Zeros are values asked for, not "unset".
    assert (problem.gamma, problem.lam, problem.alpha, problem.beta) == (0.5, 0.0, 0.25, 0.0)
    assert problem.predictor == "ted"
    assert problem.mu == 4.0


def test_one_weight_asked_for_leaves_the_others_to_the_settings():
    problem = assemble(request(agent_json("a", 0.0), beta=9.0))
    assert (problem.gamma, problem.lam, problem.alpha, problem.beta) == (0.7, 0.02, 2.0, 9.0)


def test_targets_are_passed_only_for_the_waypoints_target():
    targets = np.array([[0.0, 0.1], [0.0, 0.2]])
    waypoints = assemble(request(agent_json("a", 0.0)), targets=targets)
    assert waypoints.targets is targets
    every = assemble(request(agent_json("a", 0.0), target="all"), targets=targets)
    assert every.targets is None


def test_history_is_the_previous_frames_events_or_empty():
    previous = np.array([[0.0, 0.05]])
    with_previous = assemble(request(agent_json("a", 0.0)), previous=previous)
    assert with_previous.previous_events is previous
    assert len(with_previous.history) == 1 and with_previous.history[0] is previous
    without = assemble(request(agent_json("a", 0.0)))
    assert without.previous_events is None
    assert without.history == []


def test_the_problem_carries_the_nodes_frames_and_reach_cache_given():
    problem = assemble(request(agent_json("a", 0.0)))
    assert [n.id for n in problem.nodes] == ["n0", "n1", "n2"]
    assert [f.index for f in problem.frames] == [0, 1, 2]
    assert problem.reach_cache == {"kept": True}


def test_an_agents_radius_is_its_own_or_the_settings():
    req = request(agent_json("a", 0.0, observation_radius_km=12.0), agent_json("b", 10.0))
    problem = assemble(req)
    assert [(a.id, a.start, a.observation_radius_km) for a in problem.agents] == [
        ("a", 0, 12.0),
        ("b", 1, 25.0),
    ]


def test_others_holds_become_blocked_cells_and_claims_with_their_radius():
    holds = [hold("n0", T0 + HOUR, T0 + 3 * HOUR, agent_id="x"), hold("n2", T0, T0 + HOUR)]
    problem = assemble(request(agent_json("a", 0.0)), holds=holds, other_radius={"x": 7.0})
    assert problem.blocked == {(1, 0), (2, 0), (0, 2)}
    assert problem.claims == [
        (1, 0.0, 0.0, 7.0),
        (2, 0.0, 0.0, 7.0),
        (0, 0.0, problem.nodes[2].lon, 25.0),  # an agent without a radius: the settings'
    ]
    # n0 is free at the start: the agent starts there though it is held later.
    assert problem.agents[0].start == 0


def test_a_start_node_held_by_another_plan_at_the_first_frame_is_a_conflict():
    holds = [hold("n0", T0, T0 + HOUR), hold("n1", T0, T0 + HOUR), hold("n2", T0, T0 + HOUR)]
    with pytest.raises(ReservationConflictError) as caught:
        assemble(request(agent_json("a", 0.0)), holds=holds)
    assert caught.value.details == [h.as_dict() for h in holds]
