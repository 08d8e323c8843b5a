"""The holds repository: store a plan and hold its waypoints, release, expire, detect conflicts.

The rule: no two *held, unexpired* reservations of one waypoint have overlapping intervals
(half-open, [start, end), so [a, b) and [b, c) do not overlap). Every write here runs in one
transaction that starts by taking the write lock on SQLite (BEGIN IMMEDIATE), which makes the
check-then-insert of hold_plan atomic across threads and processes. On PostgreSQL, where
transactions run concurrently, the exclusion constraint of migration 0001 is the guarantee
and a violation of it is reported as the same ReservationConflictError; writes of reservations
take one advisory lock (lock_holds), so they run one after the other there too.

Write functions commit. A write needs a transaction of its own (on SQLite it must start with
BEGIN IMMEDIATE), so one that finds the session inside a transaction, normally the read of
active_holds, commits that transaction first, unless that transaction holds lock_holds.
Reads of reservations give Hold projections (app.holds.model), their status as a reader sees
it now: a held row past its expiry shows as expired before the sweep marks it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, and_, case, func, or_, select, text, update
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from app.db import (
    HOLDS_LOCK_KEY,
    RESERVATION_STATUSES,
    Agent,
    Plan,
    PlanStep,
    Reservation,
    begin_write,
    require_aware,
    utcnow,
)
from app.errors import InvalidRequestError, NotFoundError, ReservationConflictError
from app.holds.model import AgentSpec, Hold, HoldRequest, PlanSpec, StepSpec, is_live, iso

# PostgreSQL SQLSTATEs: exclusion_violation (our constraint) and deadlock_detected (two plans
# inserting overlapping holds in opposite orders; the loser is retried and then sees a conflict).
_EXCLUSION_VIOLATION = "23P01"
_DEADLOCK_DETECTED = "40P01"
_HOLD_ATTEMPTS = 3

# The session.info key of the transaction that took lock_holds (the lock ends with it).
_LOCKING_TRANSACTION = "waitr_holds_lock"

# Keeps IN lists well under every driver's bound-parameter limit.
_IN_CHUNK = 500


def active_holds(
    *,
    session: Session,
    start: datetime,
    end: datetime,
    now: datetime | None = None,
    waypoints: Iterable[str] | None = None,
    exclude_plan_id: str | None = None,
) -> list[Hold]:
    """Held, unexpired reservations overlapping [start, end), optionally of some waypoints."""
    now = require_aware(now or utcnow(), "now")
    query = select(Reservation).where(
        _live(now),
        Reservation.start < require_aware(end, "end"),
        Reservation.end > require_aware(start, "start"),
    )
    if exclude_plan_id is not None:
        query = query.where(Reservation.plan_id != exclude_plan_id)
    query = query.order_by(Reservation.start, Reservation.waypoint, Reservation.id)
    if waypoints is None:
        return [_hold(r, now) for r in session.scalars(query)]
    found: list[Hold] = []
    for chunk in _chunks(sorted(set(waypoints))):
        rows = session.scalars(query.where(Reservation.waypoint.in_(chunk)))
        found.extend(_hold(r, now) for r in rows)
    return sorted(found, key=lambda r: (r.start, r.waypoint, r.id))


def count_active_holds(*, session: Session, now: datetime | None = None) -> int:
    """How many reservations are held and unexpired now (one indexed COUNT)."""
    now = require_aware(now or utcnow(), "now")
    query = select(func.count()).select_from(Reservation).where(_live(now))
    return session.scalar(query) or 0


def hold_plan(
    *,
    session: Session,
    plan: PlanSpec,
    agents: Sequence[AgentSpec],
    steps: Sequence[StepSpec] = (),
    holds: Sequence[HoldRequest] = (),
    ttl_s: int,
    replaces_plan_id: str | None = None,
    now: datetime | None = None,
) -> Plan:
    """Store a plan with its steps and take its holds in one transaction, or refuse them all.

    When plan.idempotency_key names a plan stored before, nothing is written and that plan is
    returned (its id differs from plan.id); InvalidRequestError if it was another request.
    A session whose transaction holds lock_holds (the holds were read in it) goes on in that
    transaction.
    """
    now = require_aware(now or utcnow(), "now")
    locked = holds_locked(session)
    if ttl_s <= 0:
        raise InvalidRequestError(f"reservation ttl must be positive, got {ttl_s} s")
    _check_agents(agents, steps, holds)
    for hold in holds:
        require_aware(hold.start, "hold start")
        require_aware(hold.end, "hold end")
        if not hold.start < hold.end:
            raise InvalidRequestError(
                f"empty hold interval on {hold.waypoint}: start {iso(hold.start)} "
                f"is not before end {iso(hold.end)}"
            )
    clashes = _clashes_within(holds)
    if clashes:
        a, b = clashes[0]
        raise ReservationConflictError(
            f"two holds of this plan overlap on waypoint {a.waypoint}",
            details=[h.as_dict(plan.id) for h in _unique_holds(clashes)],
        )
    # A fixed order of inserts keeps two concurrent plans from locking the same
    # waypoints in opposite orders on PostgreSQL.
    ordered = sorted(holds, key=lambda h: (h.waypoint, h.start, h.end, h.id))
    for attempt in range(1, _HOLD_ATTEMPTS + 1):
        try:
            return _hold_once(
                session=session,
                plan=plan,
                agents=agents,
                steps=steps,
                holds=ordered,
                ttl_s=ttl_s,
                replaces_plan_id=replaces_plan_id,
                now=now,
            )
        except IntegrityError as exc:
            session.rollback()
            # A concurrent request with the same key may have won (the unique index on the
            # key, or the constraint on the waypoints they both chose, stopped this one).
            first = _first_with_key(session, plan)
            session.rollback()
            if first is not None:
                return first
            if _sqlstate(exc) != _EXCLUSION_VIOLATION:
                raise
            # A concurrent plan committed an overlapping hold after our check: the
            # constraint caught it. Report what holds the waypoints now.
            conflicts = _conflicting(session=session, holds=ordered, now=now)
            session.rollback()
            raise _conflict_error(conflicts) from exc
        except DBAPIError as exc:
            session.rollback()
            if _sqlstate(exc) != _DEADLOCK_DETECTED:
                raise
            if attempt == _HOLD_ATTEMPTS or locked:
                # Still losing to concurrent plans: the caller plans again around them.
                raise _conflict_error([]) from exc
        except BaseException:
            session.rollback()
            raise
    raise AssertionError("unreachable")  # pragma: no cover


def release_plan(*, session: Session, plan_id: str, now: datetime | None = None) -> Plan:
    """Mark a plan released and free its held reservations (idempotent)."""
    lock_holds(session=session)
    try:
        row = session.get(Plan, plan_id)
        if row is None:
            raise NotFoundError(f"no plan {plan_id}")
        _release(row)
        _bump_revisions(session, [row.id])
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return row


def get_plan(*, session: Session, plan_id: str) -> Plan:
    """The plan with its steps and reservations."""
    row = session.get(Plan, plan_id)
    if row is None:
        raise NotFoundError(f"no plan {plan_id}")
    return row


def list_plan_responses(*, session: Session, limit: int) -> list[tuple[str, str, dict | None]]:
    """The newest plans' (id, status, stored response), newest first, without their rows."""
    query = (
        select(Plan.id, Plan.status, Plan.response)
        .order_by(Plan.created_at.desc(), Plan.id)
        .limit(limit)
    )
    return [tuple(row) for row in session.execute(query)]


def plans_state(*, session: Session) -> tuple:
    """(count, newest created_at, sum of revisions) of the plans: any plan change changes it."""
    # Revisions only grow, and every change of a plan or its holds bumps one.
    query = select(
        func.count(Plan.id), func.max(Plan.created_at), func.coalesce(func.sum(Plan.revision), 0)
    )
    count, newest, revisions = session.execute(query).one()
    return (count, newest, int(revisions))


def get_agents(*, session: Session, agent_ids: Iterable[str]) -> dict[str, Agent]:
    """The stored agents among agent_ids, by id (unknown ids are left out)."""
    found: dict[str, Agent] = {}
    for chunk in _chunks(sorted(set(agent_ids))):
        found.update((a.id, a) for a in session.scalars(select(Agent).where(Agent.id.in_(chunk))))
    return found


def list_reservations(
    *,
    session: Session,
    agent_id: str | None = None,
    waypoint: str | None = None,
    plan_id: str | None = None,
    active: bool | None = None,
    status: str | None = None,
    start: datetime | None = None,
    end: datetime | None = None,
    now: datetime | None = None,
    limit: int | None = None,
) -> list[Hold]:
    """Reservations by agent, waypoint, plan, status, and overlap with [start, end).

    active=True: held and unexpired, False: the rest. status is as a reader sees it now:
    "held" means unexpired, and "expired" includes held rows past expiry not yet swept.
    """
    now = require_aware(now or utcnow(), "now")
    query = select(Reservation)
    if agent_id is not None:
        query = query.where(Reservation.agent_id == agent_id)
    if waypoint is not None:
        query = query.where(Reservation.waypoint == waypoint)
    if plan_id is not None:
        query = query.where(Reservation.plan_id == plan_id)
    if active is not None:
        query = query.where(_live(now) if active else ~_live(now))
    if status is not None:
        query = query.where(_status_now(status, now))
    if start is not None:
        query = query.where(Reservation.end > require_aware(start, "start"))
    if end is not None:
        query = query.where(Reservation.start < require_aware(end, "end"))
    query = query.order_by(Reservation.start, Reservation.waypoint, Reservation.id)
    if limit is not None:
        query = query.limit(limit)
    return [_hold(r, now) for r in session.scalars(query)]


def get_reservation(*, session: Session, reservation_id: str, now: datetime | None = None) -> Hold:
    """One reservation, its status as a reader sees it now."""
    row = session.get(Reservation, reservation_id)
    if row is None:
        raise NotFoundError(f"no reservation {reservation_id}")
    return _hold(row, require_aware(now or utcnow(), "now"))


def delete_reservation(*, session: Session, reservation_id: str) -> Hold:
    """Release one reservation (idempotent: released or expired ones are left as they are)."""
    lock_holds(session=session)
    try:
        row = session.get(Reservation, reservation_id)
        if row is None:
            raise NotFoundError(f"no reservation {reservation_id}")
        if row.status == "held":
            row.status = "released"
            _bump_revisions(session, [row.plan_id])
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return _hold(row, utcnow())


def expire_reservations(*, session: Session, now: datetime | None = None) -> int:
    """Mark held reservations past their expiry as expired; return how many."""
    return sum(expire_reservations_by_plan(session=session, now=now).values())


def expire_reservations_by_plan(*, session: Session, now: datetime | None = None) -> dict[str, int]:
    """Mark held reservations past their expiry as expired; how many, by plan id."""
    now = require_aware(now or utcnow(), "now")
    lock_holds(session=session)
    try:
        rows = session.execute(
            select(Reservation.id, Reservation.plan_id).where(
                Reservation.status == "held", ~_live(now)
            )
        ).all()
        for chunk in _chunks([r.id for r in rows]):
            session.execute(
                update(Reservation)
                .where(Reservation.id.in_(chunk), Reservation.status == "held")
                .values(status="expired"),
                execution_options={"synchronize_session": "fetch"},
            )
        _bump_revisions(session, {r.plan_id for r in rows})
        session.commit()
    except BaseException:
        session.rollback()
        raise
    counts: dict[str, int] = {}
    for row in rows:
        counts[row.plan_id] = counts.get(row.plan_id, 0) + 1
    return counts


def _hold_once(
    *,
    session: Session,
    plan: PlanSpec,
    agents: Sequence[AgentSpec],
    steps: Sequence[StepSpec],
    holds: Sequence[HoldRequest],
    ttl_s: int,
    replaces_plan_id: str | None,
    now: datetime,
) -> Plan:
    """One attempt of hold_plan; the caller rolls back on any error."""
    lock_holds(session=session)
    first = _first_with_key(session, plan)
    if first is not None:
        session.commit()
        return first
    if replaces_plan_id is not None:
        old = session.get(Plan, replaces_plan_id, with_for_update=True)
        if old is None:
            raise NotFoundError(f"no plan {replaces_plan_id}")
        if old.status != "active":
            # Released (or re-planned) since the request read it: its agents are free now,
            # or already hold the plan that replaced it.
            raise InvalidRequestError(
                f"plan {replaces_plan_id} is {old.status}: only an active plan can be "
                "re-planned; POST /v1/plans to plan afresh"
            )
        # Released before the check, so a re-plan may keep what its old plan held; if
        # the new plan is refused the rollback restores the old holds.
        _release(old)
        _bump_revisions(session, [old.id])
        session.flush()
    # Held rows past expiry would still trip the PostgreSQL constraint (it cannot see
    # time passing); they count as free, so expire them before inserting.
    stale = [r for r in _candidates(session, holds) if not is_live(r.status, r.expires_at, now)]
    for row in stale:
        row.status = "expired"
    _bump_revisions(session, {r.plan_id for r in stale})
    session.flush()
    conflicts = _conflicting(session=session, holds=holds, now=now)
    if conflicts:
        session.rollback()
        raise _conflict_error(conflicts)
    _upsert_agents(session, agents, now)
    row = Plan(
        id=plan.id,
        planner=plan.planner,
        dataset=plan.dataset,
        kg_version=plan.kg_version,
        status="active",
        created_at=now,
        request=plan.request,
        response=plan.response,
        idempotency_key=plan.idempotency_key,
        request_hash=plan.request_hash,
        owner_key_id=plan.owner_key_id,
    )
    session.add(row)
    expires_at = now + timedelta(seconds=ttl_s)
    row.steps = [
        PlanStep(
            agent_id=s.agent_id,
            step_index=s.step_index,
            frame_index=s.frame_index,
            frame_time=require_aware(s.frame_time, "frame_time"),
            waypoint=s.waypoint,
            lat=s.lat,
            lon=s.lon,
            expected_events=s.expected_events,
            hazard_exposure=s.hazard_exposure,
        )
        for s in sorted(steps, key=lambda s: (s.agent_id, s.step_index))
    ]
    row.reservations = [
        Reservation(
            id=h.id,
            agent_id=h.agent_id,
            waypoint=h.waypoint,
            start=h.start,
            end=h.end,
            status="held",
            expires_at=require_aware(h.expires_at, "hold expires_at")
            if h.expires_at
            else expires_at,
            created_at=now,
        )
        for h in holds
    ]
    session.flush()
    session.commit()
    # Present the reservations as a reloaded plan would order them (inserts went by waypoint).
    set_committed_value(
        row, "reservations", sorted(row.reservations, key=lambda r: (r.agent_id, r.start))
    )
    return row


def plan_with_key(*, session: Session, key: str, owner_key_id: str = "") -> Plan | None:
    """The plan an owner stored with an Idempotency-Key, or None."""
    return session.scalar(
        select(Plan).where(Plan.owner_key_id == owner_key_id, Plan.idempotency_key == key)
    )


def _first_with_key(session: Session, plan: PlanSpec) -> Plan | None:
    """The plan stored before with plan's idempotency key; refuse a different request."""
    if plan.idempotency_key is None:
        return None
    first = plan_with_key(session=session, key=plan.idempotency_key, owner_key_id=plan.owner_key_id)
    if first is not None and first.request_hash != plan.request_hash:
        raise InvalidRequestError(
            f"Idempotency-Key {plan.idempotency_key!r} was used before with a different "
            "request: send a new key for a new request"
        )
    return first


def lock_holds(*, session: Session) -> None:
    """Begin a transaction in which nobody else changes reservations until it ends.

    Every write of reservations takes it, so they run one after the other on PostgreSQL as
    on SQLite: concurrent inserts under the exclusion constraint could deadlock, and so could
    a release (plan row, then its reservations) against an expiry (the other way round).
    They are short; a plan that must not lose a race reads the holds, plans and calls
    hold_plan in it (app.holds.unit). PostgreSQL: an advisory lock; SQLite: BEGIN IMMEDIATE.
    Taken again in the same transaction, it is already held: nothing happens.
    """
    if holds_locked(session):
        return
    begin_write(session)
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": HOLDS_LOCK_KEY})
    session.info[_LOCKING_TRANSACTION] = session.get_transaction()


def holds_locked(session: Session) -> bool:
    """Whether the session's open transaction holds lock_holds."""
    transaction = session.get_transaction()
    return transaction is not None and session.info.get(_LOCKING_TRANSACTION) is transaction


def mark_graph_written(*, session: Session, plan_id: str, revision: int) -> None:
    """Record, after its graph was written, the revision of the plan the graph shows.

    If the plan has moved on meanwhile, the mark says the graph is behind instead: a writer
    of an older revision may have written after a newer one, and the sweep writes it again.
    """
    begin_write(session)
    try:
        session.execute(
            update(Plan)
            .where(Plan.id == plan_id)
            .values(graph_revision=case((Plan.revision == revision, revision), else_=None)),
            execution_options={"synchronize_session": False},
        )
        session.commit()
    except BaseException:
        session.rollback()
        raise


def plans_behind_their_graphs(*, session: Session, limit: int = 100) -> list[str]:
    """Ids of plans whose graph may not show their latest revision, oldest first."""
    return list(
        session.scalars(
            select(Plan.id)
            .where(or_(Plan.graph_revision.is_(None), Plan.graph_revision != Plan.revision))
            .order_by(Plan.created_at, Plan.id)
            .limit(limit)
        )
    )


def _bump_revisions(session: Session, plan_ids: Iterable[str]) -> None:
    """Count a change for each of plan_ids (their graphs must be written again).

    In SQL, not in Python: concurrent changes of one plan must each count.
    """
    for chunk in _chunks(sorted(set(plan_ids))):
        session.execute(
            update(Plan).where(Plan.id.in_(chunk)).values(revision=Plan.revision + 1),
            execution_options={"synchronize_session": False},
        )


def _release(plan: Plan) -> None:
    plan.status = "released"
    for reservation in plan.reservations:
        if reservation.status == "held":
            reservation.status = "released"


def _upsert_agents(session: Session, agents: Sequence[AgentSpec], now: datetime) -> None:
    if not agents:
        return
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    elif dialect == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    else:  # pragma: no cover - only the two supported databases
        raise RuntimeError(f"unsupported database dialect {dialect}")
    latest = {a.id: a for a in agents}
    # Sorted ids: concurrent plans lock agent rows in the same order.
    stmt = insert(Agent).values(
        [
            {
                "id": a.id,
                "speed_mps": a.speed_mps,
                "observation_radius_km": a.observation_radius_km,
                "created_at": now,
            }
            for _, a in sorted(latest.items())
        ]
    )
    stmt = stmt.on_conflict_do_update(
        index_elements=[Agent.id],
        set_={
            "speed_mps": stmt.excluded.speed_mps,
            "observation_radius_km": stmt.excluded.observation_radius_km,
        },
    )
    session.execute(stmt)


def _candidates(session: Session, holds: Sequence[HoldRequest]) -> list[Reservation]:
    """Held rows (expired or not) that overlap any of holds."""
    if not holds:
        return []
    lo = min(h.start for h in holds)
    hi = max(h.end for h in holds)
    by_waypoint: dict[str, list[HoldRequest]] = {}
    for hold in holds:
        by_waypoint.setdefault(hold.waypoint, []).append(hold)
    # One coarse indexed query per chunk of waypoints, then the exact test here: an OR of
    # one term per hold would exceed SQLite's expression depth on big plans.
    found: list[Reservation] = []
    for chunk in _chunks(sorted(by_waypoint)):
        rows = session.scalars(
            select(Reservation)
            .where(
                Reservation.status == "held",
                Reservation.waypoint.in_(chunk),
                Reservation.start < hi,
                Reservation.end > lo,
            )
            .order_by(Reservation.waypoint, Reservation.start, Reservation.id)
        )
        found.extend(
            r
            for r in rows
            if any(h.start < r.end and r.start < h.end for h in by_waypoint[r.waypoint])
        )
    return found


def _conflicting(
    *, session: Session, holds: Sequence[HoldRequest], now: datetime
) -> list[Reservation]:
    return [r for r in _candidates(session, holds) if is_live(r.status, r.expires_at, now)]


def _conflict_error(conflicts: Sequence[Reservation]) -> ReservationConflictError:
    if not conflicts:
        return ReservationConflictError(
            "a concurrent plan took an overlapping hold; plan again", details=[]
        )
    first = conflicts[0]
    more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
    return ReservationConflictError(
        f"waypoint {first.waypoint} is held by agent {first.agent_id} of plan {first.plan_id} "
        f"for [{iso(first.start)}, {iso(first.end)}){more}",
        details=[_conflict_to_dict(r) for r in conflicts],
    )


def _conflict_to_dict(reservation: Reservation) -> dict[str, Any]:
    return {
        key: value
        for key, value in _hold(reservation, None).as_dict().items()
        if key in ("reservation_id", "plan_id", "agent_id", "waypoint", "start", "end")
    }


def _clashes_within(holds: Sequence[HoldRequest]) -> list[tuple[HoldRequest, HoldRequest]]:
    """Pairs of holds of one request that overlap on one waypoint."""
    clashes = []
    by_waypoint: dict[str, list[HoldRequest]] = {}
    for hold in holds:
        by_waypoint.setdefault(hold.waypoint, []).append(hold)
    for group in by_waypoint.values():
        group.sort(key=lambda h: (h.start, h.end))
        # Sweep in start order: each hold is compared with the open ones before it.
        open_: list[HoldRequest] = []
        for hold in group:
            open_ = [o for o in open_ if o.end > hold.start]
            clashes.extend((o, hold) for o in open_)
            open_.append(hold)
    return clashes


def _unique_holds(pairs: Sequence[tuple[HoldRequest, HoldRequest]]) -> list[HoldRequest]:
    seen: dict[str, HoldRequest] = {}
    for a, b in pairs:
        seen.setdefault(a.id, a)
        seen.setdefault(b.id, b)
    return list(seen.values())


def _check_agents(
    agents: Sequence[AgentSpec], steps: Sequence[StepSpec], holds: Sequence[HoldRequest]
) -> None:
    known = {a.id for a in agents}
    unknown = sorted({x.agent_id for x in (*steps, *holds)} - known)
    if unknown:
        raise InvalidRequestError(
            f"steps or holds name agents not given in agents: {', '.join(unknown)}"
        )


def _live(now: datetime) -> ColumnElement[bool]:
    """app.holds.model.is_live in SQL: held, and the expiry still ahead."""
    return and_(Reservation.status == "held", Reservation.expires_at > now)


def _hold(row: Reservation, now: datetime | None) -> Hold:
    """The projection of a row: with now, its status as a reader sees it then."""
    status = row.status
    if now is not None and status == "held" and not is_live(status, row.expires_at, now):
        status = "expired"
    return Hold(
        id=row.id,
        plan_id=row.plan_id,
        agent_id=row.agent_id,
        waypoint=row.waypoint,
        start=row.start,
        end=row.end,
        status=status,
        expires_at=row.expires_at,
    )


def _status_now(status: str, now: datetime) -> ColumnElement[bool]:
    """Rows whose status, with expiry applied at read, is status."""
    if status == "held":
        return _live(now)
    if status == "expired":
        return or_(
            Reservation.status == "expired",
            and_(Reservation.status == "held", ~_live(now)),
        )
    if status == "released":
        return Reservation.status == "released"
    raise InvalidRequestError(
        f"unknown reservation status {status!r}; expected one of {', '.join(RESERVATION_STATUSES)}"
    )


def _sqlstate(exc: DBAPIError) -> str | None:
    return getattr(exc.orig, "sqlstate", None)


def _chunks(items: Sequence[str]) -> Iterable[Sequence[str]]:
    for i in range(0, len(items), _IN_CHUNK):
        yield items[i : i + _IN_CHUNK]


__all__ = [
    "active_holds",
    "delete_reservation",
    "expire_reservations",
    "expire_reservations_by_plan",
    "get_agents",
    "get_plan",
    "get_reservation",
    "hold_plan",
    "list_reservations",
    "lock_holds",
    "mark_graph_written",
    "plan_with_key",
    "plans_behind_their_graphs",
    "release_plan",
]
