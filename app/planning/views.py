"""What a reader sees of plans and reservations: a planner result as the API's plan, stored
holds as reservations, and which steps an ingest since has made stale.

Pure: the functions map what they are given and read neither the store nor the database.
"""

from datetime import datetime

from app.db import new_id
from app.geo import haversine_km
from app.holds.model import Hold
from app.ingest.state import DatasetState
from app.kg.terms import stamp as frame_stamp
from app.planning.models import AgentPlanOut, PlanOut, ReservationOut, StaleStep, StepOut


def plan_out(request, dataset, window, version, problem, result, significant, now) -> PlanOut:
    """The API's view of a planner result (reservations are added once they are held)."""
    asked = {a.id: a for a in request.agents}
    radius = {a.id: a.observation_radius_km for a in problem.agents}
    agents = []
    for agent_plan in result.agents:
        steps = []
        for k, node_index in enumerate(agent_plan.nodes):
            node = problem.nodes[node_index]
            steps.append(
                StepOut(
                    frame=window[k].index,
                    time=window[k].start,
                    waypoint=node.id,
                    kind=node.kind,
                    lat=node.lat,
                    lon=node.lon,
                    expected_events=round(agent_plan.expected_events[k], 4),
                    hazard_exposure=round(agent_plan.hazard_exposure[k], 4),
                    distance_km=round(agent_plan.distance_km[k], 3),
                    significant=node.id in significant.get(window[k].graph, ()),
                )
            )
        position = asked[agent_plan.agent_id].position
        offset = haversine_km(position.lat, position.lon, steps[0].lat, steps[0].lon)
        agents.append(
            AgentPlanOut(
                agent_id=agent_plan.agent_id,
                speed_mps=asked[agent_plan.agent_id].speed_mps,
                observation_radius_km=radius[agent_plan.agent_id],
                start_offset_km=round(float(offset), 3),
                steps=steps,
                expected_events=round(sum(agent_plan.expected_events), 4),
                score=round(agent_plan.score, 6),
            )
        )
    return PlanOut(
        id=new_id(),
        planner=result.planner,
        predictor=request.predictor,
        target=request.target,
        dataset=dataset,
        status="active",
        kg_version=str(version),
        created_at=now,
        start=window[0].start,
        horizon=len(window) - 1,
        agents=agents,
        reservations=[],
        solver={
            key: result.stats.get(key) for key in ("status", "objective", "bound", "gap", "seconds")
        }
        if result.stats
        else None,
    )


def node_events(state: DatasetState | None, time: datetime, node: str) -> int | None:
    """Events near a node (by IRI) in the frame starting at time, from a data set's state."""
    if state is None:
        return None
    kind, _, cell = node.rsplit("/", 3)[1:]  # .../id/{kind}/{dataset}/{cell}
    return state.node_density(frame_stamp(time), f"{kind}/{cell}")


def reservation_out(hold: Hold) -> ReservationOut:
    """A stored hold as the API shows it (its status as the repository read it)."""
    return ReservationOut.model_validate(hold, from_attributes=True)


def first_response(response: dict) -> PlanOut:
    """The response first given for a stored plan, marked as a replay."""
    plan = PlanOut.model_validate(response)
    plan.mark_replayed()
    return plan


def stale_steps(plan: PlanOut, state: DatasetState | None) -> list[StaleStep]:
    """The plan's steps whose node gained or lost events since it was made (state: the data
    set's as the graph has it now; None when the data set is gone)."""
    stale = []
    for agent in plan.agents:
        for step in agent.steps:
            if step.node_events is None:
                continue
            now = node_events(state, step.time, step.waypoint)
            if now != step.node_events:
                stale.append(
                    StaleStep(
                        agent_id=agent.agent_id,
                        frame=step.frame,
                        time=step.time,
                        waypoint=step.waypoint,
                        events_then=step.node_events,
                        events_now=now,
                    )
                )
    return stale
