"""The reservations service: the no-overlap rule, release, expiry, listings, ingest jobs."""

from __future__ import annotations

import threading
import time
from datetime import datetime, timedelta

import pytest
from sqlalchemy import func, select

import app.holds.repository as reservations
from app.db import Agent, IngestJob, Plan, PlanStep, Reservation
from app.errors import InvalidRequestError, NotFoundError, ReservationConflictError
from app.holds.model import AgentSpec, HoldRequest, PlanSpec
from app.holds.repository import (
    active_holds,
    delete_reservation,
    expire_reservations,
    get_agents,
    get_plan,
    hold_plan,
    list_reservations,
    lock_holds,
    release_plan,
)
from app.ingest.job_store import create_job, get_job, mark_interrupted_jobs_failed, update_job

pytest.register_assert_rewrite("tests.db_helpers")
from tests.db_helpers import T0, WP, agent, hold, hours, make_plan  # noqa: E402

pytest_plugins = ["tests.db_helpers"]


def _statuses(sessions) -> dict[str, str]:
    with sessions() as s:
        return {r.id: r.status for r in s.scalars(select(Reservation))}


# --- storing a plan -----------------------------------------------------------------------


def test_hold_plan_stores_plan_steps_reservations_and_agents(sessions):
    holds = [hold("auv-1", "w1", 0, 1), hold("auv-1", "w2", 1, 2), hold("auv-2", "w3", 0, 2)]
    with sessions() as s:
        plan = make_plan(s, holds, ttl_s=600)
        plan_id = plan.id
        # Usable after commit, as the API serialises it.
        assert plan.status == "active"
        assert [(r.agent_id, r.waypoint) for r in plan.reservations] == [
            ("auv-1", WP + "w1"),
            ("auv-1", WP + "w2"),
            ("auv-2", WP + "w3"),
        ]
        assert {r.id for r in plan.reservations} == {h.id for h in holds}
    with sessions() as s:
        plan = get_plan(session=s, plan_id=plan_id)
        assert (plan.planner, plan.dataset, plan.kg_version) == ("waitr", "gulf", "v1")
        assert plan.request == {"n": 1}
        assert plan.created_at == T0
        assert [(st.agent_id, st.step_index) for st in plan.steps] == [
            ("auv-1", 0),
            ("auv-1", 1),
            ("auv-2", 0),
        ]
        assert plan.steps[1].frame_time == hours(1)
        for r in plan.reservations:
            assert r.status == "held"
            assert r.expires_at == T0 + timedelta(seconds=600)
            assert r.start.tzinfo is not None
        assert {a.id for a in s.scalars(select(Agent))} == {"auv-1", "auv-2"}


def test_hold_plan_stores_the_response_body_with_reservation_ids(sessions):
    holds = [HoldRequest("auv-1", WP + "w1", hours(0), hours(1))]
    spec = PlanSpec(planner="greedy")
    response = {"id": spec.id, "reservations": [{"id": holds[0].id}]}
    spec = PlanSpec(id=spec.id, planner="greedy", response=response)
    with sessions() as s:
        plan = hold_plan(session=s, plan=spec, agents=[agent()], holds=holds, ttl_s=60, now=T0)
        assert plan.id == spec.id
    with sessions() as s:
        stored = get_plan(session=s, plan_id=spec.id)
        assert stored.response == response
        assert stored.reservations[0].id == holds[0].id


def test_agents_are_upserted(sessions):
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 1)])
    with sessions() as s:
        first_seen = s.get(Agent, "auv-1").created_at
        hold_plan(
            session=s,
            plan=PlanSpec(planner="waitr"),
            agents=[AgentSpec(id="auv-1", speed_mps=2.5, observation_radius_km=10.0)],
            ttl_s=60,
            now=hours(5),
        )
    with sessions() as s:
        row = s.get(Agent, "auv-1")
        assert (row.speed_mps, row.observation_radius_km) == (2.5, 10.0)
        assert row.created_at == first_seen
        assert set(get_agents(session=s, agent_ids=["auv-1", "ghost"])) == {"auv-1"}
        assert s.scalar(select(func.count()).select_from(Plan)) == 2


def test_a_plan_without_holds_is_stored(sessions):
    with sessions() as s:
        plan = make_plan(s, [])
        assert plan.reservations == []
        assert get_plan(session=s, plan_id=plan.id).status == "active"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"holds": [HoldRequest("auv-1", "w", hours(1), hours(1))]}, "empty hold interval"),
        ({"holds": [HoldRequest("auv-1", "w", hours(2), hours(1))]}, "empty hold interval"),
        (
            {"holds": [HoldRequest("auv-1", "w", datetime(2025, 6, 1), datetime(2025, 6, 2))]},
            "timezone-aware",
        ),
        ({"holds": [HoldRequest("ghost", "w", hours(0), hours(1))]}, "ghost"),
        ({"ttl_s": 0}, "ttl"),
    ],
)
def test_bad_hold_requests_are_refused(sessions, kwargs, message):
    args = {"plan": PlanSpec(planner="waitr"), "agents": [agent()], "ttl_s": 60, "now": T0}
    with sessions() as s, pytest.raises(InvalidRequestError, match=message):
        hold_plan(session=s, **{**args, **kwargs})
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(Plan)) == 0


# --- the rule -----------------------------------------------------------------------------


def test_overlapping_hold_of_another_plan_is_refused_with_details(sessions):
    with sessions() as s:
        first = make_plan(s, [hold("auv-1", "w1", 0, 2), hold("auv-1", "w2", 2, 4)])
        held = {r.waypoint: r for r in first.reservations}
    with sessions() as s, pytest.raises(ReservationConflictError) as caught:
        make_plan(s, [hold("auv-2", "w5", 0, 1), hold("auv-2", "w1", 1, 3)])
    error = caught.value
    assert error.code == "reservation_conflict"
    assert WP + "w1" in error.message
    assert error.details == [
        {
            "reservation_id": held[WP + "w1"].id,
            "plan_id": first.id,
            "agent_id": "auv-1",
            "waypoint": WP + "w1",
            "start": "2025-06-01T00:00:00Z",
            "end": "2025-06-01T02:00:00Z",
        }
    ]
    with sessions() as s:
        # Nothing of the refused plan was stored, not even its free hold on w5.
        assert s.scalar(select(func.count()).select_from(Plan)) == 1
        assert s.scalar(select(func.count()).select_from(Reservation)) == 2
        assert s.scalar(select(func.count()).select_from(PlanStep)) == 2


def test_every_conflict_is_reported(sessions):
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 2), hold("auv-1", "w2", 2, 4)])
    with sessions() as s, pytest.raises(ReservationConflictError) as caught:
        make_plan(s, [hold("auv-2", "w2", 3, 5), hold("auv-2", "w1", 1, 3)])
    assert [d["waypoint"] for d in caught.value.details] == [WP + "w1", WP + "w2"]
    assert "1 more" in caught.value.message


@pytest.mark.parametrize(
    ("waypoint", "start", "end"),
    [("w2", 0, 2), ("w1", 2, 3), ("w1", -1, 0), ("w1", 5, 6)],
    ids=["other-waypoint", "touching-after", "touching-before", "later"],
)
def test_other_waypoint_or_disjoint_interval_is_fine(sessions, waypoint, start, end):
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 2)])
    with sessions() as s:
        make_plan(s, [hold("auv-2", waypoint, start, end)])
    assert list(_statuses(sessions).values()) == ["held", "held"]


@pytest.mark.parametrize(("start", "end"), [(0, 2), (1, 3), (-1, 1), (0.5, 1), (-1, 5)])
def test_any_overlap_is_refused(sessions, start, end):
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 2)])
    with sessions() as s, pytest.raises(ReservationConflictError):
        make_plan(s, [hold("auv-2", "w1", start, end)])


def test_expired_holds_do_not_block(sessions):
    with sessions() as s:
        old = make_plan(s, [hold("auv-1", "w1", 0, 2)], ttl_s=60, now=T0)
    later = T0 + timedelta(seconds=61)
    with sessions() as s:
        # Not swept yet: expiry alone frees the waypoint.
        assert active_holds(session=s, start=hours(0), end=hours(2), now=later) == []
        new = make_plan(s, [hold("auv-2", "w1", 1, 3)], now=later)
    statuses = _statuses(sessions)
    assert statuses[old.reservations[0].id] == "expired"
    assert statuses[new.reservations[0].id] == "held"


def test_a_hold_blocks_until_it_expires(sessions):
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 2)], ttl_s=60, now=T0)
    with sessions() as s, pytest.raises(ReservationConflictError):
        make_plan(s, [hold("auv-2", "w1", 1, 3)], now=T0 + timedelta(seconds=59))


def test_released_holds_do_not_block(sessions):
    with sessions() as s:
        old = make_plan(s, [hold("auv-1", "w1", 0, 2)])
        release_plan(session=s, plan_id=old.id)
        make_plan(s, [hold("auv-2", "w1", 0, 2)])


def test_holds_of_one_request_that_overlap_are_refused(sessions):
    a = hold("auv-1", "w1", 0, 2)
    b = hold("auv-2", "w1", 1, 3)
    with sessions() as s, pytest.raises(ReservationConflictError) as caught:
        make_plan(s, [a, hold("auv-1", "w2", 2, 3), b])
    assert {d["reservation_id"] for d in caught.value.details} == {a.id, b.id}
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(Plan)) == 0


def test_holds_of_one_request_may_touch(sessions):
    with sessions() as s:
        plan = make_plan(s, [hold("auv-1", "w1", 0, 1), hold("auv-2", "w1", 1, 2)])
        assert len(plan.reservations) == 2


def test_replan_keeps_its_own_waypoints_and_releases_the_old_plan(sessions):
    with sessions() as s:
        old = make_plan(s, [hold("auv-1", "w1", 0, 2), hold("auv-1", "w2", 2, 4)])
    with sessions() as s:
        new = make_plan(s, [hold("auv-1", "w1", 0, 3)], replaces_plan_id=old.id)
    with sessions() as s:
        assert get_plan(session=s, plan_id=old.id).status == "released"
        assert {r.status for r in get_plan(session=s, plan_id=old.id).reservations} == {"released"}
        assert [r.status for r in get_plan(session=s, plan_id=new.id).reservations] == ["held"]


def test_refused_replan_leaves_the_old_plan_holding(sessions):
    with sessions() as s:
        other = make_plan(s, [hold("auv-9", "w9", 0, 2)])
        old = make_plan(s, [hold("auv-1", "w1", 0, 2)])
    with sessions() as s, pytest.raises(ReservationConflictError) as caught:
        make_plan(s, [hold("auv-1", "w9", 1, 2)], replaces_plan_id=old.id)
    assert caught.value.details[0]["plan_id"] == other.id
    with sessions() as s:
        plan = get_plan(session=s, plan_id=old.id)
        assert plan.status == "active"
        assert [r.status for r in plan.reservations] == ["held"]


def test_a_plan_released_or_replaced_cannot_be_replanned(sessions):
    with sessions() as s:
        old = make_plan(s, [hold("auv-1", "w1", 0, 2)])
        newer = make_plan(s, [hold("auv-1", "w2", 0, 2)], replaces_plan_id=old.id)
    # A retried re-plan of the same plan must not give its agents a second active plan.
    with sessions() as s, pytest.raises(InvalidRequestError, match="only an active plan"):
        make_plan(s, [hold("auv-1", "w3", 0, 2)], replaces_plan_id=old.id)
    with sessions() as s:
        release_plan(session=s, plan_id=newer.id)
    with sessions() as s, pytest.raises(InvalidRequestError, match="is released"):
        make_plan(s, [hold("auv-1", "w3", 0, 2)], replaces_plan_id=newer.id)
    with sessions() as s:
        assert list_reservations(session=s, active=True, now=T0) == []


def test_replan_of_unknown_plan_is_not_found(sessions):
    with sessions() as s, pytest.raises(NotFoundError):
        make_plan(s, [hold("auv-1", "w1", 0, 1)], replaces_plan_id="nope")


def test_active_holds_then_hold_plan_in_one_session(sessions):
    """The API's sequence: read what others hold, plan around it, hold in the same session."""
    with sessions() as s:
        make_plan(s, [hold("auv-1", "w1", 0, 2)])
    with sessions() as s:
        taken = active_holds(session=s, start=hours(0), end=hours(6), now=T0)
        assert [r.waypoint for r in taken] == [WP + "w1"]
        free = "w2" if taken[0].waypoint == WP + "w1" else "w1"
        plan = make_plan(s, [hold("auv-2", free, 0, 2)])
        assert plan.reservations[0].waypoint == WP + "w2"


def test_active_holds_filters(sessions):
    with sessions() as s:
        p1 = make_plan(s, [hold("auv-1", "w1", 0, 2), hold("auv-1", "w2", 2, 4)], ttl_s=7200)
        make_plan(s, [hold("auv-2", "w3", 3, 5)], ttl_s=60)
    with sessions() as s:

        def found(**kw):
            rows = active_holds(session=s, **{"start": hours(0), "end": hours(10), "now": T0, **kw})
            return [r.waypoint.removeprefix(WP) for r in rows]

        assert found() == ["w1", "w2", "w3"]
        assert found(start=hours(2), end=hours(3)) == ["w2"]
        assert found(start=hours(4), end=hours(5)) == ["w3"]
        assert found(waypoints=[WP + "w1", WP + "w3"]) == ["w1", "w3"]
        assert found(exclude_plan_id=p1.id) == ["w3"]
        assert found(now=T0 + timedelta(seconds=61)) == ["w1", "w2"]


# --- the rule under concurrency ------------------------------------------------------------


def _race(sessions, make_holds, *, threads: int = 8, read_first: bool = False):
    barrier = threading.Barrier(threads)
    won, refused, failed = [], [], []

    def attempt(i: int) -> None:
        with sessions() as s:
            if read_first:
                active_holds(session=s, start=hours(0), end=hours(6), now=T0)
            barrier.wait()
            try:
                won.append(make_plan(s, make_holds(i)).id)
            except ReservationConflictError as exc:
                refused.append(exc)
            except Exception as exc:  # noqa: BLE001 - reported by the test
                failed.append(exc)

    workers = [threading.Thread(target=attempt, args=(i,)) for i in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(120)
    assert failed == []
    return won, refused


@pytest.mark.parametrize("read_first", [False, True], ids=["hold", "read-then-hold"])
def test_eight_concurrent_plans_for_one_slot_exactly_one_wins(sessions, read_first):
    won, refused = _race(sessions, lambda i: [hold(f"auv-{i}", "w1", 0, 2)], read_first=read_first)
    assert len(won) == 1
    assert len(refused) == 7
    with sessions() as s:
        held = list_reservations(session=s, active=True, now=T0)
        assert [r.plan_id for r in held] == won


def test_concurrent_plans_with_crossing_waypoints_exactly_one_wins(sessions):
    # Opposite insert orders are the classic deadlock; the service must still pick one.
    def holds(i: int):
        both = [hold(f"auv-{i}", "w1", 0, 2), hold(f"auv-{i}", "w2", 0, 2)]
        return both if i % 2 else both[::-1]

    won, refused = _race(sessions, holds)
    assert (len(won), len(refused)) == (1, 7)


def test_concurrent_plans_for_different_waypoints_all_win(sessions):
    won, refused = _race(sessions, lambda i: [hold(f"auv-{i}", f"w{i}", 0, 2)])
    assert (len(won), len(refused)) == (8, 0)


def test_nobody_takes_a_hold_while_a_locked_plan_reads_plans_and_holds(sessions):
    events: list[str] = []
    locked_in = threading.Event()

    def locked_planner() -> None:
        with sessions() as s:
            lock_holds(session=s)
            assert active_holds(session=s, start=hours(0), end=hours(2), now=T0) == []
            locked_in.set()
            time.sleep(0.5)  # planning on what it read: it must still be true when it holds
            events.append("locked plan holds")
            hold_plan(
                session=s,
                plan=PlanSpec(planner="waitr"),
                agents=[agent("auv-1")],
                holds=[hold("auv-1", "w1", 0, 2)],
                ttl_s=3600,
                now=T0,
            )

    def rival() -> None:
        assert locked_in.wait(30)
        with sessions() as s:
            try:
                make_plan(s, [hold("auv-2", "w1", 0, 2)])
                events.append("rival holds")
            except ReservationConflictError:
                events.append("rival refused")

    threads = [threading.Thread(target=locked_planner), threading.Thread(target=rival)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert events == ["locked plan holds", "rival refused"]
    with sessions() as s:
        assert [r.agent_id for r in list_reservations(session=s, active=True, now=T0)] == ["auv-1"]


@pytest.mark.parametrize("empty_db_url", ["postgresql"], indirect=True)
def test_the_database_constraint_catches_what_the_check_missed(sessions, monkeypatch):
    """On PostgreSQL a racing plan can commit between our check and our insert."""
    with sessions() as s:
        first = make_plan(s, [hold("auv-1", "w1", 0, 2)])
    real = reservations._conflicting
    calls = []

    def blind_first_time(**kwargs):
        calls.append(1)
        return [] if len(calls) == 1 else real(**kwargs)

    monkeypatch.setattr(reservations, "_conflicting", blind_first_time)
    with sessions() as s, pytest.raises(ReservationConflictError) as caught:
        make_plan(s, [hold("auv-2", "w1", 1, 3)])
    assert [d["plan_id"] for d in caught.value.details] == [first.id]
    assert caught.value.__cause__ is not None


# --- release, listings, expiry ---------------------------------------------------------------


def test_release_plan(sessions):
    with sessions() as s:
        plan = make_plan(s, [hold("auv-1", "w1", 0, 1), hold("auv-1", "w2", 1, 2)])
        released = release_plan(session=s, plan_id=plan.id)
        assert released.status == "released"
        assert {r.status for r in released.reservations} == {"released"}
        # Idempotent.
        release_plan(session=s, plan_id=plan.id)
    assert set(_statuses(sessions).values()) == {"released"}


def test_release_plan_leaves_expired_holds_expired(sessions):
    with sessions() as s:
        plan = make_plan(s, [hold("auv-1", "w1", 0, 1)], ttl_s=60)
        expire_reservations(session=s, now=T0 + timedelta(minutes=5))
        release_plan(session=s, plan_id=plan.id)
    assert list(_statuses(sessions).values()) == ["expired"]


def test_unknown_plans_are_not_found(sessions):
    with sessions() as s:
        with pytest.raises(NotFoundError):
            get_plan(session=s, plan_id="nope")
        with pytest.raises(NotFoundError):
            release_plan(session=s, plan_id="nope")


def test_list_reservations_filters(sessions):
    with sessions() as s:
        p1 = make_plan(s, [hold("auv-1", "w1", 0, 1), hold("auv-1", "w2", 1, 2)], ttl_s=7200)
        p2 = make_plan(s, [hold("auv-2", "w3", 0, 1)], ttl_s=60)
        p3 = make_plan(s, [hold("auv-3", "w1", 1, 2)], ttl_s=7200)
        release_plan(session=s, plan_id=p3.id)
    later = T0 + timedelta(minutes=10)
    with sessions() as s:

        def wps(**kw):
            rows = list_reservations(session=s, **kw)
            return [(r.agent_id, r.waypoint.removeprefix(WP)) for r in rows]

        # Ordered by start, then waypoint.
        assert wps() == [("auv-1", "w1"), ("auv-2", "w3"), ("auv-3", "w1"), ("auv-1", "w2")]
        assert wps(agent_id="auv-1") == [("auv-1", "w1"), ("auv-1", "w2")]
        assert wps(waypoint=WP + "w1") == [("auv-1", "w1"), ("auv-3", "w1")]
        assert wps(plan_id=p2.id) == [("auv-2", "w3")]
        assert wps(active=True, now=later) == [("auv-1", "w1"), ("auv-1", "w2")]
        # Expired-by-time (not yet swept) and released ones are the inactive rest.
        assert wps(active=False, now=later) == [("auv-2", "w3"), ("auv-3", "w1")]
        assert wps(active=True, now=later, waypoint=WP + "w1") == [("auv-1", "w1")]
        assert wps(limit=1) == [("auv-1", "w1")]
        assert wps(plan_id=p1.id) == [("auv-1", "w1"), ("auv-1", "w2")]


def test_delete_reservation_releases_one(sessions):
    with sessions() as s:
        plan = make_plan(s, [hold("auv-1", "w1", 0, 1), hold("auv-1", "w2", 1, 2)])
        r1, r2 = (r.id for r in plan.reservations)
        assert delete_reservation(session=s, reservation_id=r1).status == "released"
        assert delete_reservation(session=s, reservation_id=r1).status == "released"
        with pytest.raises(NotFoundError):
            delete_reservation(session=s, reservation_id="nope")
        # The freed slot can be taken, the other not.
        make_plan(s, [hold("auv-2", "w1", 0, 1)])
        with pytest.raises(ReservationConflictError):
            make_plan(s, [hold("auv-2", "w2", 1, 2)])
    statuses = _statuses(sessions)
    assert (statuses[r1], statuses[r2]) == ("released", "held")


def test_expire_sweep(sessions):
    with sessions() as s:
        short = make_plan(s, [hold("auv-1", "w1", 0, 1), hold("auv-1", "w2", 1, 2)], ttl_s=60)
        long = make_plan(s, [hold("auv-2", "w3", 0, 1)], ttl_s=3600)
        released = make_plan(s, [hold("auv-3", "w4", 0, 1)], ttl_s=60)
        release_plan(session=s, plan_id=released.id)
        assert expire_reservations(session=s, now=T0 + timedelta(seconds=59)) == 0
        assert expire_reservations(session=s, now=T0 + timedelta(seconds=60)) == 2
        assert expire_reservations(session=s, now=T0 + timedelta(seconds=60)) == 0
    statuses = _statuses(sessions)
    assert {statuses[r.id] for r in short.reservations} == {"expired"}
    assert statuses[long.reservations[0].id] == "held"
    assert statuses[released.reservations[0].id] == "released"


# --- ingest jobs --------------------------------------------------------------------------


def test_job_lifecycle(sessions):
    with sessions() as s:
        job = create_job(session=s, source="/data/gulf.nc", now=T0)
        assert (job.status, job.progress, job.finished_at) == ("queued", 0.0, None)
        job_id = job.id
    with sessions() as s:
        update_job(session=s, job_id=job_id, status="running", progress=0.25, now=hours(1))
        job = update_job(
            session=s,
            job_id=job_id,
            status="succeeded",
            dataset="gulf",
            counts={"frames": 6, "triples": 1234},
            now=hours(2),
        )
    with sessions() as s:
        job = get_job(session=s, job_id=job_id)
        assert (job.status, job.progress, job.dataset) == ("succeeded", 1.0, "gulf")
        assert job.counts == {"frames": 6, "triples": 1234}
        assert (job.created_at, job.updated_at, job.finished_at) == (T0, hours(2), hours(2))


def test_job_failure_and_bad_updates(sessions):
    with sessions() as s:
        job = create_job(session=s, source="http://example.org/x.nc", dataset="x")
        failed = update_job(session=s, job_id=job.id, status="failed", error="no such file")
        assert (failed.status, failed.error) == ("failed", "no such file")
        assert failed.finished_at is not None
        with pytest.raises(ValueError, match="progress"):
            update_job(session=s, job_id=job.id, progress=1.5)
        with pytest.raises(ValueError, match="status"):
            update_job(session=s, job_id=job.id, status="paused")
        with pytest.raises(NotFoundError):
            update_job(session=s, job_id="nope", progress=0.5)
        with pytest.raises(NotFoundError):
            get_job(session=s, job_id="nope")


def test_mark_interrupted_jobs_failed(sessions):
    with sessions() as s:
        queued = create_job(session=s, source="a", now=T0)
        running = create_job(session=s, source="b", now=T0)
        update_job(session=s, job_id=running.id, status="running", progress=0.5, now=hours(1))
        fresh = create_job(session=s, source="c", now=T0)
        update_job(session=s, job_id=fresh.id, status="running", now=hours(2))
        done = create_job(session=s, source="d", now=T0)
        update_job(session=s, job_id=done.id, status="succeeded", now=hours(1))
        # Only jobs silent for 30 minutes at 02:10: the fresh one has a live worker.
        stale = mark_interrupted_jobs_failed(session=s, stale_after_s=1800, now=hours(2.2))
        assert stale == 2
        assert mark_interrupted_jobs_failed(session=s, now=hours(3)) == 1
    with sessions() as s:
        status = {j.source: (j.status, j.finished_at) for j in s.scalars(select(IngestJob))}
    assert status == {
        "a": ("failed", hours(2.2)),
        "b": ("failed", hours(2.2)),
        "c": ("failed", hours(3)),
        "d": ("succeeded", hours(1)),
    }
    with sessions() as s:
        assert "interrupted" in get_job(session=s, job_id=queued.id).error


def test_a_job_swept_as_interrupted_that_then_succeeds_has_no_error(sessions):
    with sessions() as s:
        job = create_job(session=s, source="slow.nc", now=T0)
        update_job(session=s, job_id=job.id, status="running", now=T0)
        assert mark_interrupted_jobs_failed(session=s, stale_after_s=60, now=hours(1)) == 1
        update_job(session=s, job_id=job.id, status="succeeded", now=hours(1.5))
        done = get_job(session=s, job_id=job.id)
        assert (done.status, done.error, done.progress) == ("succeeded", None, 1.0)
