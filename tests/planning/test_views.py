"""app.planning.views on values made here: a planner result as the API's plan, holds as
reservations, replayed first responses and stale steps (no store, no database)."""

import uuid
from datetime import UTC, datetime

import networkx as nx
import numpy as np
import pytest

from app.config import Settings
from app.holds.model import Hold
from app.ingest.state import DatasetState
from app.kg.namespace import iri
from app.planner import run_planner
from app.planner.models import Agent, AgentPlan, Frame, Node, PlanResult, Problem
from app.planning.models import PlanOut, PlanRequest, ReservationOut
from app.planning.problem import assemble_problem
from app.planning.views import (
    first_response,
    node_events,
    plan_out,
    reservation_out,
    stale_steps,
)
from tests.planning.values import HOUR, T0, infos, lon_at

NOW = datetime(2024, 1, 1, 1, 30, tzinfo=UTC)


# Nodes by IRI, as pathlets name them: .../id/{kind}/{dataset}/{cell}.
NODES = [
    Node(iri("waypoint", "ds", "r1c1"), 0.0, lon_at(0.0)),
    Node(iri("bridge", "ds", "r1c2"), 0.0, lon_at(10.0), kind="bridge"),
    Node(iri("waypoint", "ds", "r1c3"), 0.0, lon_at(20.0)),
]
WINDOW = infos(6)[2:5]  # frames 2, 3, 4 as k = 0, 1, 2


def stamp_of(k: int) -> str:
    """The frame stamp of window frame k."""
    return WINDOW[k].start.strftime("%Y%m%dT%H%MZ")


def state(densities: dict[str, list[int]]) -> DatasetState:
    """A data set's state with the three nodes and the given densities by stamp."""
    return DatasetState(
        dataset="ds",
        options={},
        event_variable="speed",
        theta=0.5,
        ted_delta=None,
        grid="g",
        picks=[],
        node_ids=["waypoint/r1c1", "bridge/r1c2", "waypoint/r1c3"],
        stamps=sorted(densities),
        digests={},
        densities=densities,
        last_time="2024-01-01T04:00:00Z",
    )


def request(**fields) -> PlanRequest:
    """A request for agent a, 5 km west of node 0, and agent b on node 2."""
    agents = [
        {"id": "a", "position": {"lat": 0.0, "lon": lon_at(-5.0)}, "speed_mps": 1.5},
        {"id": "b", "position": {"lat": 0.0, "lon": lon_at(20.0)}, "speed_mps": 0.5},
    ]
    return PlanRequest.model_validate({"agents": agents, **fields})


PROBLEM = Problem(
    nodes=NODES,
    frames=[],
    agents=[Agent("a", 0, 1.5, 30.0), Agent("b", 2, 0.5, 55.6)],
)
RESULT = PlanResult(
    planner="greedy",
    agents=[
        AgentPlan(
            agent_id="a",
            nodes=[0, 1, 2],
            expected_events=[0.12344, 1.00004, 2.5],
            hazard_exposure=[0.0, 0.333333, 0.00006],
            distance_km=[0.0, 10.00049, 9.9996],
            score=1.23456789,
        ),
        AgentPlan(
            agent_id="b",
            nodes=[2, 2, 2],
            expected_events=[1.0, 1.0, 1.0],
            hazard_exposure=[0.0, 0.0, 0.0],
            distance_km=[0.0, 0.0, 0.0],
            score=2.0000004,
        ),
    ],
)


def make_plan(result=RESULT, significant=None, **fields) -> PlanOut:
    """plan_out of the hand-made result over the window."""
    significant = significant or {}
    return plan_out(request(**fields), "ds", WINDOW, 7, PROBLEM, result, significant, NOW)


# plan_out


def test_plan_out_maps_each_node_to_a_step_of_the_windows_frames():
    plan = make_plan()
    steps = plan.agents[0].steps
    assert [s.frame for s in steps] == [2, 3, 4]
    assert [s.time for s in steps] == [T0 + 2 * HOUR, T0 + 3 * HOUR, T0 + 4 * HOUR]
    assert [s.waypoint for s in steps] == [n.id for n in NODES]
    assert [s.kind for s in steps] == ["waypoint", "bridge", "waypoint"]
    assert [(s.lat, s.lon) for s in steps] == [(n.lat, n.lon) for n in NODES]
    assert [s.waypoint for s in plan.agents[1].steps] == [NODES[2].id] * 3
    assert all(s.node_events is None for a in plan.agents for s in a.steps)


def test_plan_out_rounds_the_steps_and_the_agents_totals():
    agent = make_plan().agents[0]
    assert [s.expected_events for s in agent.steps] == [0.1234, 1.0, 2.5]
    assert [s.hazard_exposure for s in agent.steps] == [0.0, 0.3333, 0.0001]
    assert [s.distance_km for s in agent.steps] == [0.0, 10.0, 10.0]
    # The total is the rounded sum of the unrounded steps (3.62348), not the sum of the rounded
    # ones (3.6234).
    assert agent.expected_events == 3.6235
    assert agent.score == 1.234568
    assert make_plan().agents[1].score == 2.0


def test_plan_out_takes_speed_from_the_request_and_radius_from_the_problem():
    plan = make_plan()
    assert [(a.agent_id, a.speed_mps, a.observation_radius_km) for a in plan.agents] == [
        ("a", 1.5, 30.0),
        ("b", 0.5, 55.6),
    ]


def test_plan_out_computes_the_start_offset_from_the_requested_position():
    plan = make_plan()
    assert plan.agents[0].start_offset_km == 5.0
    assert plan.agents[1].start_offset_km == 0.0


def test_plan_out_marks_steps_significant_in_their_frames_graph():
    significant = {WINDOW[1].graph: {NODES[1].id}, WINDOW[0].graph: {NODES[2].id}}
    plan = make_plan(significant=significant)
    assert [s.significant for s in plan.agents[0].steps] == [False, True, False]
    assert [s.significant for s in plan.agents[1].steps] == [True, False, False]


def test_plan_out_fills_the_plans_fields():
    plan = make_plan(predictor="ted", target="all")
    uuid.UUID(plan.id)  # a fresh UUID
    assert plan.id != make_plan().id
    assert (plan.planner, plan.predictor, plan.target) == ("greedy", "ted", "all")
    assert (plan.dataset, plan.status, plan.kg_version) == ("ds", "active", "7")
    assert (plan.created_at, plan.start, plan.horizon) == (NOW, T0 + 2 * HOUR, 2)
    assert plan.reservations == []
    assert plan.solver is None
    assert (plan.stale, plan.stale_steps, plan.replaces, plan.replayed) == (False, [], None, False)


def test_plan_out_reports_the_solvers_stats_it_knows():
    stats = {"status": "optimal", "objective": 3.5, "gap": 0.0, "nodes": 12}
    result = PlanResult(planner="oracle", agents=RESULT.agents, stats=stats)
    assert make_plan(result=result).solver == {
        "status": "optimal",
        "objective": 3.5,
        "bound": None,
        "gap": 0.0,
        "seconds": None,
    }


def test_plan_out_of_a_real_planner_result():
    # A tiny problem as the service poses it, planned by the greedy baseline.
    nodes = NODES
    graph = nx.DiGraph()
    graph.add_nodes_from(range(3))
    for a, b in ((0, 1), (1, 0), (1, 2), (2, 1)):
        graph.add_edge(a, b, distance_km=10.0, hazard_exposure=0.0, current_along_mps=0.0)
    events = np.array([[0.0, lon_at(20.0)]])
    frames = [
        Frame(k, f"2024-01-01T0{k + 2}:00:00Z", 3600.0, graph, np.zeros(3), events)
        for k in range(3)
    ]
    req = PlanRequest.model_validate(
        {
            "agents": [{"id": "a", "position": {"lat": 0.0, "lon": 0.0}, "speed_mps": 1.0}],
            "planner": "greedy",
            "target": "all",
        }
    )
    problem = assemble_problem(
        req,
        Settings().model_copy(update={"observation_radius_km": 5.0, "bridge_spacing_deg": 0.25}),
        WINDOW,
        nodes,
        frames,
        [],
        {},
        reach_cache={},
        previous=None,
        targets=np.empty((0, 2)),
        water=None,
    )
    result = run_planner(problem, "greedy")
    plan = plan_out(req, "ds", WINDOW, 1, problem, result, {}, NOW)
    (agent,) = plan.agents
    (planned,) = result.agents
    assert plan.planner == "greedy"
    assert [s.waypoint for s in agent.steps] == [nodes[n].id for n in planned.nodes]
    assert agent.steps[0].waypoint == nodes[0].id
    assert [s.frame for s in agent.steps] == [2, 3, 4]
    assert [s.distance_km for s in agent.steps] == [round(d, 3) for d in planned.distance_km]
    assert agent.expected_events == round(sum(planned.expected_events), 4)
    assert agent.score == round(planned.score, 6)
    assert agent.observation_radius_km == 5.0
    assert agent.start_offset_km == 0.0


# node_events


def test_node_events_reads_the_density_of_the_node_in_the_frame():
    s = state({stamp_of(0): [4, 5, 6], stamp_of(1): [7, 8, 9]})
    assert stamp_of(0) == "20240101T0200Z"
    assert node_events(s, WINDOW[0].start, NODES[0].id) == 4
    assert node_events(s, WINDOW[0].start, NODES[1].id) == 5
    assert node_events(s, WINDOW[1].start, NODES[2].id) == 9


def test_node_events_is_none_for_a_frame_or_node_the_state_does_not_have():
    s = state({stamp_of(0): [4, 5, 6]})
    assert node_events(s, WINDOW[2].start, NODES[0].id) is None
    assert node_events(s, WINDOW[0].start, iri("waypoint", "ds", "r9c9")) is None


def test_node_events_is_none_without_a_state():
    assert node_events(None, WINDOW[0].start, NODES[0].id) is None


# reservation_out


def test_reservation_out_copies_every_field():
    hold = Hold(
        id="r-1",
        plan_id="p-1",
        agent_id="a",
        waypoint=NODES[1].id,
        start=T0,
        end=T0 + HOUR,
        status="expired",
        expires_at=T0 + 2 * HOUR,
    )
    out = reservation_out(hold)
    assert isinstance(out, ReservationOut)
    assert out.model_dump() == {
        "id": "r-1",
        "plan_id": "p-1",
        "agent_id": "a",
        "waypoint": NODES[1].id,
        "start": T0,
        "end": T0 + HOUR,
        "status": "expired",
        "expires_at": T0 + 2 * HOUR,
    }
    assert set(out.model_dump()) == set(Hold.model_fields)


# first_response


def test_first_response_is_the_stored_plan_marked_replayed():
    plan = make_plan()
    stored = plan.model_dump(mode="json")
    again = first_response(stored)
    assert isinstance(again, PlanOut)
    assert again.replayed is True
    assert plan.replayed is False
    assert again.model_dump() == plan.model_dump()
    # The replay mark is no field: it is not written back into a stored body.
    assert "replayed" not in again.model_dump(mode="json")
    assert "_replayed" not in again.model_dump(mode="json")


def test_first_response_refuses_a_body_that_is_no_plan():
    with pytest.raises(ValueError, match="validation error"):
        first_response({"id": "x"})


# stale_steps


def recorded_plan(densities: dict[str, list[int]]) -> PlanOut:
    """A plan with node events recorded from a state, as the service records them."""
    plan = make_plan()
    then = state(densities)
    for agent in plan.agents:
        for step in agent.steps:
            step.node_events = node_events(then, step.time, step.waypoint)
    return plan


THEN = {stamp_of(0): [1, 0, 2], stamp_of(1): [0, 3, 2], stamp_of(2): [0, 0, 2]}


def test_a_plan_whose_nodes_kept_their_events_has_no_stale_steps():
    plan = recorded_plan(THEN)
    assert [s.node_events for s in plan.agents[0].steps] == [1, 3, 2]
    assert stale_steps(plan, state(THEN)) == []


def test_stale_steps_lists_the_steps_whose_events_changed():
    plan = recorded_plan(THEN)
    now = {stamp_of(0): [1, 0, 5], stamp_of(1): [0, 0, 2], stamp_of(2): [0, 0, 2]}
    stale = stale_steps(plan, state(now))
    assert [s.model_dump() for s in stale] == [
        {
            "agent_id": "a",
            "frame": 3,
            "time": T0 + 3 * HOUR,
            "waypoint": NODES[1].id,
            "events_then": 3,
            "events_now": 0,
        },
        {
            "agent_id": "b",
            "frame": 2,
            "time": T0 + 2 * HOUR,
            "waypoint": NODES[2].id,
            "events_then": 2,
            "events_now": 5,
        },
    ]


def test_a_frame_gone_from_the_state_makes_its_steps_stale_with_none():
    plan = recorded_plan(THEN)
    now = {stamp_of(0): [1, 0, 2], stamp_of(1): [0, 3, 2]}
    stale = stale_steps(plan, state(now))
    assert [(s.agent_id, s.frame, s.events_then, s.events_now) for s in stale] == [
        ("a", 4, 2, None),
        ("b", 4, 2, None),
    ]


def test_steps_without_recorded_events_are_never_stale():
    plan = recorded_plan({stamp_of(0): [1, 0, 2]})  # only frame k = 0 was known
    assert [s.node_events for s in plan.agents[0].steps] == [1, None, None]
    now = {stamp_of(0): [1, 0, 2], stamp_of(1): [9, 9, 9], stamp_of(2): [9, 9, 9]}
    assert stale_steps(plan, state(now)) == []
    assert stale_steps(make_plan(), state(now)) == []  # nothing recorded at all
    assert stale_steps(make_plan(), None) == []


def test_without_a_state_every_recorded_step_is_stale():
    plan = recorded_plan(THEN)
    stale = stale_steps(plan, None)
    assert len(stale) == 6
    assert {s.events_now for s in stale} == {None}
    assert [(s.agent_id, s.frame) for s in stale] == [
        ("a", 2),
        ("a", 3),
        ("a", 4),
        ("b", 2),
        ("b", 3),
        ("b", 4),
    ]
