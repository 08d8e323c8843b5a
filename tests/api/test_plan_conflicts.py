"""A plan that loses a waypoint between planning and holding is planned again, or refused."""

from datetime import UTC, datetime

import pytest

from app.errors import BusyError, ReservationConflictError
from app.holds import repository as rsv
from app.holds.model import AgentSpec, Hold, HoldRequest, PlanSpec
from app.planner.models import Node
from app.planning.models import PlanRequest
from app.planning.problem import place_agents
from app.planning.service import PlanningService
from tests.api.test_plans import agents, top_waypoints


class RivalBetween(PlanningService):
    """The service, with another client's plan committed after each of its first `rivals`
    plans is made and before it is held: what a concurrent request does at worst.

    Only while the request plans optimistically: its last attempt locks others out (a rival
    there would wait for it, here in the same thread for ever).
    """

    def __init__(self, service: PlanningService, rivals: int) -> None:
        super().__init__(store=service.store, sessions=service.sessions, settings=service.settings)
        self.rivals = rivals
        self.attempts = 0
        self.taken: list[tuple[str, datetime]] = []

    def _make_plan(self, ask, unit):
        plan, window = super()._make_plan(ask, unit)
        self.attempts += 1
        if self.attempts <= self.rivals and not unit.exclusive:
            step = plan.agents[0].steps[1]
            with self.sessions() as session:
                rsv.hold_plan(
                    session=session,
                    plan=PlanSpec(planner="rival"),
                    agents=[AgentSpec(id=f"rival-{self.attempts}", speed_mps=1.0)],
                    holds=[
                        HoldRequest(
                            agent_id=f"rival-{self.attempts}",
                            waypoint=step.waypoint,
                            start=window[1].start,
                            end=window[1].end,
                        )
                    ],
                    ttl_s=3600,
                    now=ask.now,
                )
            self.taken.append((step.waypoint, window[1].start))
        return plan, window


def request_for(url: str) -> PlanRequest:
    return PlanRequest.model_validate({"agents": agents(top_waypoints(url)[:2]), "horizon": 3})


def test_a_plan_that_loses_a_waypoint_is_planned_again(served):
    service = RivalBetween(served.app.state.planning, rivals=1)
    plan = service.create_plan(request_for(served.url))
    assert service.attempts == 2
    held = {(r.waypoint, r.start) for r in plan.reservations}
    assert service.taken[0] not in held
    assert len(held) == 8


def test_the_last_attempt_locks_others_out_and_cannot_lose(served):
    base = served.app.state.planning
    service = RivalBetween(base, rivals=5)
    plan = service.create_plan(request_for(served.url))
    # Two optimistic plans lost their waypoint; the third, locked, could not.
    assert service.attempts == base.settings.plan_attempts == 3
    assert len(service.taken) == 2
    held = {(r.waypoint, r.start) for r in plan.reservations}
    assert not held & set(service.taken)
    with base.sessions() as session:
        stored = {
            r.id for r in rsv.list_reservations(session=session, plan_id=plan.id, active=True)
        }
    assert stored == {r.id for r in plan.reservations}


def test_with_one_attempt_every_plan_is_locked(served):
    base = served.app.state.planning
    base.settings = base.settings.model_copy(update={"plan_attempts": 1})
    service = RivalBetween(base, rivals=5)
    service.create_plan(request_for(served.url))
    assert service.attempts == 1 and service.taken == []


def test_a_start_where_every_node_near_is_held_is_a_conflict():
    t0, t1 = datetime(2025, 1, 1, tzinfo=UTC), datetime(2025, 1, 2, tzinfo=UTC)
    nodes = [Node("n0", 25.0, -90.0), Node("n1", 25.1, -90.0), Node("far", 28.0, -90.0)]
    holds = [
        Hold(
            id=f"r{i}",
            plan_id="p",
            agent_id="other",
            waypoint=f"n{i}",
            start=t0,
            end=t1,
            status="held",
            expires_at=t1,
        )  # fmt: skip
        for i in (0, 1)
    ]
    request = PlanRequest.model_validate({"agents": agents([{"lat": 25.0, "lon": -90.0}])})
    with pytest.raises(ReservationConflictError) as caught:
        place_agents(request, nodes, {(0, 0), (0, 1)}, {"auv-0": 10.0}, 0.25, holds, t1)
    assert {d["reservation_id"] for d in caught.value.details} == {"r0", "r1"}
    # One free node near: the agent starts on it.
    placed = place_agents(request, nodes, {(0, 0)}, {"auv-0": 10.0}, 0.25, [], t1)
    assert placed[0].start == 1


def test_a_request_that_waits_too_long_for_its_turn_is_a_503(served):
    base = served.app.state.planning
    base.settings = base.settings.model_copy(update={"plan_queue_timeout_s": 0.2})
    service = PlanningService(store=base.store, sessions=base.sessions, settings=base.settings)
    assert service._lane.acquire(timeout=1)  # another plan of this process, still planning
    try:
        with pytest.raises(BusyError, match="busy"):
            service.create_plan(request_for(served.url))
    finally:
        service._lane.release()
    assert service.create_plan(request_for(served.url)).reservations
