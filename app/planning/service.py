"""Plan requests end to end: limits, idempotency, the planning lane, the attempts that plan
again when others take the waypoints first, and the plan and reservation operations."""

import hashlib
import json
import logging
import threading
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta

from pydantic import ValidationError
from sqlalchemy.orm import Session, sessionmaker

from app.auth import OPEN, Caller
from app.config import Settings
from app.errors import (
    BusyError,
    ForbiddenError,
    InvalidRequestError,
    NoDataError,
    NotFoundError,
    ReservationConflictError,
    WaitrError,
)
from app.holds import repository as rsv
from app.holds.model import AgentSpec, HoldRequest, PlanSpec, StepSpec
from app.holds.unit import HoldsUnit
from app.kg.pathlets import FrameInfo, resolve_dataset, top_waypoints
from app.kg.store import AnyStore
from app.metrics import NO_METRICS, Recorder
from app.planner import run_planner
from app.planning.graph_sync import PlanGraphs
from app.planning.inputs import (
    DatasetContext,
    GraphMoved,
    NotPrepared,
    PlannerInput,
    PlanningInputs,
)
from app.planning.models import PlanOut, PlanRequest, ReservationOut
from app.planning.problem import assemble_problem, plan_window
from app.planning.views import (
    first_response,
    node_events,
    plan_out,
    reservation_out,
    stale_steps,
)

log = logging.getLogger("waitr.planning")

# How often a plan reads the graph again when an ingest commits during its pathlet's read.
GRAPH_MOVED_RETRIES = 2


@dataclass(frozen=True, kw_only=True)
class _Ask:
    """One plan request as it passes through the attempts: what, when, for whom."""

    request: PlanRequest
    now: datetime
    replaces: str | None = None
    owner: str = ""
    key: str | None = None
    digest: str | None = None


@dataclass(frozen=True)
class _Inputs:
    """What a plan read of one graph version: the data set's context, the window of frames
    and the agents' pathlet."""

    version: int
    context: DatasetContext
    window: list[FrameInfo]
    found: PlannerInput


class PlanningService:
    """What POST/GET/DELETE /v1/plans and `waitr plan` do, over one store and one database."""

    def __init__(
        self,
        *,
        store: AnyStore,
        sessions: sessionmaker[Session],
        settings: Settings,
        metrics: Recorder = NO_METRICS,
    ) -> None:
        self.store = store
        self.sessions = sessions
        self.settings = settings
        self.metrics = metrics
        self.inputs = PlanningInputs(store, settings)
        self._lane = threading.Semaphore(settings.plan_concurrency)
        self.graphs = PlanGraphs(
            store=store,
            sessions=sessions,
            read_plan=self._read_plan,
            wait_s=settings.plan_graph_wait_s,
        )

    def create_plan(
        self,
        request: PlanRequest,
        *,
        now: datetime | None = None,
        replaces: str | None = None,
        idempotency_key: str | None = None,
        owner: str = "",
    ) -> PlanOut:
        """Plan for the request's agents around others' holds, then hold the plan's steps.

        replaces: the id of a plan this one re-plans; its holds do not count against the new
        plan, and they are released in the transaction that takes the new ones.
        idempotency_key: a request sent again with the key of a stored plan gets that plan's
        first response back (its `replayed` set) and holds nothing more.
        owner: the id of the API key that asks ("" in an open service); keys are its own.
        """
        started = time.perf_counter()
        outcome = "error"
        try:
            plan = self._create_plan(request, now, replaces, idempotency_key, owner)
        except WaitrError as exc:
            outcome = exc.code
            raise
        else:
            outcome = "replayed" if plan.replayed else "ok"
            return plan
        finally:
            self.metrics.plan_finished(
                planner=request.planner, outcome=outcome, seconds=time.perf_counter() - started
            )

    def _create_plan(self, request, now, replaces, idempotency_key, owner) -> PlanOut:
        """create_plan, unmeasured."""
        self._check_limits(request)
        now = now or datetime.now(UTC)
        ask = _Ask(request=request, now=now, replaces=replaces, owner=owner)
        if idempotency_key is None:
            return self._plan_hold_and_copy(ask)
        ask = replace(ask, key=idempotency_key, digest=_request_hash(request))
        first = self._replay(ask)
        if first is not None:
            return first
        try:
            return self._plan_hold_and_copy(ask)
        except WaitrError:
            # A twin request with the key may have been stored meanwhile, and taken what
            # this one needed: then its plan is the answer.
            first = self._replay(ask)
            if first is not None:
                return first
            raise

    def _check_limits(self, request: PlanRequest) -> None:
        """Refuse (422) more agents or a longer horizon than this service is set to plan."""
        s = self.settings
        problems = []
        if len(request.agents) > s.max_agents:
            message = f"{len(request.agents)} agents; at most {s.max_agents}"
            problems.append({"field": "agents", "message": message})
        horizon = request.horizon or s.horizon  # the default counts too
        if horizon > s.max_horizon:
            message = f"{horizon} frames; at most {s.max_horizon}"
            problems.append({"field": "horizon", "message": message})
        if problems:
            summary = "; ".join(f"{p['field']}: {p['message']}" for p in problems)
            raise InvalidRequestError(
                f"over this service's limits: {summary} (WAITR_MAX_AGENTS, WAITR_MAX_HORIZON)",
                details=problems,
            )

    def _plan_hold_and_copy(self, ask: _Ask) -> PlanOut:
        """Plan and hold in this process's planning lane, then copy the plan to its graph."""
        # One plan at a time per process: planning is CPU-bound and holds the GIL, so plans
        # interleaved in threads only finish later, and then lose more races for waypoints.
        # Replicas (processes) are what plans in parallel.
        if not self._lane.acquire(timeout=self.settings.plan_queue_timeout_s):
            raise BusyError(
                f"no plan could start within {self.settings.plan_queue_timeout_s:g} s: this "
                "replica is busy with others; retry (with an Idempotency-Key) or use another"
            )
        try:
            plan, revision = self._plan_and_hold(ask)
        finally:
            self._lane.release()
        if revision is not None:
            self.graphs.copy(plan.id)
        return plan

    def _plan_and_hold(self, ask: _Ask) -> tuple[PlanOut, int | None]:
        """Plan and hold, planning again when concurrent plans take the waypoints first.

        Returns the plan and its revision, or a replayed plan (of a twin with the same
        Idempotency-Key) and None.
        """
        try:
            # Optimistic first: plan without locking anyone out, and hold if nobody took one
            # of the waypoints meanwhile. Another request that did wins; plan again around it.
            for _ in range(self.settings.plan_attempts - 1):
                with HoldsUnit(self.sessions) as unit:
                    plan, window = self._make_plan(ask, unit)
                    try:
                        return self._commit(ask, window, plan, unit)
                    except ReservationConflictError as exc:
                        self.metrics.reservation_conflict()
                        log.info("plan %s lost a waypoint (%s); planning again", plan.id, exc)
            # The last attempt cannot lose: nobody takes holds between its read and its write,
            # so a conflict now means no plan remains (every node near a start is held).
            with HoldsUnit(self.sessions, exclusive=True) as unit:
                plan, window = self._make_plan(ask, unit)
                return self._commit(ask, window, plan, unit)
        except ReservationConflictError:
            self.metrics.reservation_conflict()
            raise

    def _replay(self, ask: _Ask) -> PlanOut | None:
        """The first response to a request with this Idempotency-Key, or None."""
        with self.sessions() as session:
            row = rsv.plan_with_key(session=session, key=ask.key, owner_key_id=ask.owner)
            if row is None:
                return None
            if row.request_hash != ask.digest:
                raise InvalidRequestError(
                    f"Idempotency-Key {ask.key!r} was used before with a different request: "
                    "send a new key for a new request"
                )
            return first_response(row.response)

    def _make_plan(self, ask: _Ask, unit: HoldsUnit) -> tuple[PlanOut, list[FrameInfo]]:
        """The plan (not yet held) for a request over the graph and the holds as they are, and
        its window of frames; the holds are read in unit."""
        for _ in range(GRAPH_MOVED_RETRIES):
            try:
                return self._plan_on_graph(ask, unit)
            except GraphMoved:
                log.info("an ingest committed while the pathlet was read; reading it again")
        try:
            return self._plan_on_graph(ask, unit)
        except GraphMoved:
            raise BusyError(
                "the data set changed while its pathlet was read, again and again; "
                "try again shortly"
            ) from None

    def _plan_on_graph(self, ask: _Ask, unit: HoldsUnit) -> tuple[PlanOut, list[FrameInfo]]:
        """_make_plan on the graph as it is now (GraphMoved if an ingest commits meanwhile),
        or on the version before it while the warm-up prepares it, if that covers the plan."""
        # The version first: what is read after it is at least as new, so a plan recorded
        # with it can only look staler than it is, never fresher.
        current = self.store.version()
        # A re-plan is asked for over the graph as it is now, never over the one before.
        pinned = None if ask.replaces else self.inputs.pinned_version(current)
        read = None
        if pinned is not None:
            try:
                read = self._read_inputs(ask, pinned, current=current)
            except (NotPrepared, WaitrError):
                # Not covered, or refused on the older data (which the new data may answer):
                # the current version decides. No hold has been read or locked yet.
                pass
        return self._plan_on_inputs(ask, unit, read or self._read_inputs(ask, current))

    def _read_inputs(self, ask: _Ask, version: int, *, current: int | None = None) -> _Inputs:
        """What a plan reads of one graph version; every input comes from that version, never
        two. With current (a newer version), from the cache only and over the same frames as
        current has for the plan's window, else NotPrepared."""
        request, s = ask.request, self.settings
        cached_only = current is not None
        context = self.inputs.context(version, request.dataset, cached_only=cached_only)
        dataset, frames = context.dataset, context.frames
        if len(frames) < 2:
            raise NoDataError(
                f"data set {dataset} has a single time step: there is nothing to plan over "
                "until data that continues it is ingested"
            )
        window = plan_window(frames, request.start, request.horizon, s.horizon, ask.now)
        if current is not None:
            newer = self.inputs.context(current, request.dataset).frames
            newer_window = plan_window(newer, request.start, request.horizon, s.horizon, ask.now)
            if _spans(newer_window) != _spans(window):
                raise NotPrepared()  # other frames now (a continuation): plan on them
        # The frame before the window, whose events give the TED predictor its trend.
        before = frames[window[0].index - 1] if window[0].index > 0 else None
        found = self.inputs.planner_input(
            context, window, before, request, version, cached_only=cached_only
        )
        if not found.nodes:
            raise InvalidRequestError("no ocean node of the data set lies near the agents")
        return _Inputs(version, context, window, found)

    def _plan_on_inputs(
        self, ask: _Ask, unit: HoldsUnit, read: _Inputs
    ) -> tuple[PlanOut, list[FrameInfo]]:
        """The plan over what was read and the others' holds, as unit reads them."""
        request, now, replaces = ask.request, ask.now, ask.replaces
        s = self.settings
        context, window, found = read.context, read.window, read.found
        holds, other_radius = unit.others(
            start=window[0].start, end=window[-1].end, now=now, replaces=replaces
        )
        problem = assemble_problem(
            request,
            s,
            window,
            found.nodes,
            found.frames,
            holds,
            other_radius,
            reach_cache=found.reach_cache,
            previous=found.previous,
            targets=context.targets,
            water=context.water,
        )
        options = {"time_limit_s": s.oracle_time_limit_s} if request.planner == "oracle" else {}
        result = run_planner(problem, request.planner, **options)
        plan = plan_out(
            request, context.dataset, window, read.version, problem, result, found.significant, now
        )
        # Node events as the version the plan was made on has them: an ingest that lands while
        # it plans must make it stale, not be recorded as what it saw.
        for agent in plan.agents:
            for step in agent.steps:
                step.node_events = node_events(context.state, step.time, step.waypoint)
        plan.replaces = replaces
        return plan, window

    def replan(
        self, plan_id: str, *, now: datetime | None = None, caller: Caller = OPEN
    ) -> PlanOut:
        """Plan again what a plan asked for, over the graph as it is now; its holds pass on.

        The new plan keeps the old one's owner, so whoever could change the old can change it.
        """
        with self.sessions() as session:
            row = rsv.get_plan(session=session, plan_id=plan_id)
            _check_owner(caller, row.owner_key_id, f"plan {plan_id}")
            status, owner = row.status, row.owner_key_id
            try:
                request = PlanRequest.model_validate(row.request)
            except ValidationError as exc:
                # Stored before today's rules (an agent id they now refuse, say).
                raise InvalidRequestError(
                    f"plan {plan_id} was asked for in a form this service no longer takes "
                    f"({exc.error_count()} problems): POST /v1/plans to plan afresh"
                ) from None
        if status != "active":
            raise InvalidRequestError(
                f"plan {plan_id} is {status}: only an active plan can be re-planned; "
                "POST /v1/plans to plan afresh"
            )
        plan = self.create_plan(request, now=now, replaces=plan_id, owner=owner)
        self.graphs.copy(plan_id)
        return plan

    def _commit(
        self, ask: _Ask, window: list[FrameInfo], plan: PlanOut, unit: HoldsUnit
    ) -> tuple[PlanOut, int | None]:
        """Record the plan and hold its steps in one transaction: the plan and its revision.

        A twin request with the same key stored first: its plan, and None.
        """
        request, now = ask.request, ask.now
        lease_s = self.settings.reservation_ttl_s
        ttl = request.reservation_ttl_s or lease_s
        steps, holds = [], []
        for agent in plan.agents:
            for k, step in enumerate(agent.steps):
                steps.append(
                    StepSpec(
                        agent_id=agent.agent_id,
                        step_index=k,
                        frame_index=step.frame,
                        frame_time=step.time,
                        waypoint=step.waypoint,
                        lat=step.lat,
                        lon=step.lon,
                        expected_events=step.expected_events,
                        hazard_exposure=step.hazard_exposure,
                    )
                )
                if request.reserve:
                    holds.append(
                        HoldRequest(
                            agent_id=agent.agent_id,
                            waypoint=step.waypoint,
                            start=window[k].start,
                            end=window[k].end,
                            expires_at=_expiry(request, window[k], now, lease_s),
                        )
                    )
        agent_specs = [
            AgentSpec(
                id=a.agent_id, speed_mps=a.speed_mps, observation_radius_km=a.observation_radius_km
            )
            for a in plan.agents
        ]
        # The response is complete before the write (ids are chosen here), so the stored copy
        # is exactly what the client gets, and what a retry with the same key gets again.
        plan.reservations = sorted(
            (reservation_out(h.as_held(plan.id)) for h in holds),
            # The order list_reservations gives, so GET /v1/plans/{id} shows the same list.
            key=lambda r: (r.start, r.waypoint, r.id),
        )
        row = unit.hold_plan(
            plan=PlanSpec(
                id=plan.id,
                planner=plan.planner,
                dataset=plan.dataset,
                kg_version=plan.kg_version,
                request=request.model_dump(mode="json", by_alias=True),
                response=plan.model_dump(mode="json"),
                idempotency_key=ask.key,
                request_hash=ask.digest,
                owner_key_id=ask.owner,
            ),
            agents=agent_specs,
            steps=steps,
            holds=holds,
            ttl_s=ttl,
            replaces_plan_id=ask.replaces,
            now=now,
        )
        if row.id != plan.id:
            # A concurrent request with the same key stored its plan first.
            return first_response(row.response), None
        self.metrics.reservations_held(len(holds))
        return plan, row.revision

    def get_plan(self, plan_id: str, *, now: datetime | None = None) -> PlanOut:
        """A stored plan with its reservations as they stand now."""
        return self._read_plan(plan_id, now)[0]

    def _read_plan(self, plan_id: str, now: datetime | None = None) -> tuple[PlanOut, int]:
        """A stored plan as get_plan shows it, and the revision it is at least as new as."""
        now = now or datetime.now(UTC)
        with self.sessions() as session:
            row = rsv.get_plan(session=session, plan_id=plan_id)
            # Read before the reservations: what follows is this revision or newer.
            revision = row.revision
            body = dict(row.response)
            body["status"] = row.status
            body["reservations"] = [
                reservation_out(h)
                for h in rsv.list_reservations(session=session, plan_id=plan_id, now=now)
            ]
        plan = PlanOut.model_validate(body)
        self._mark_stale(plan)
        return plan, revision

    def list_plans(self, limit: int) -> list[PlanOut]:
        """The newest plans, newest first, stale computed, without their reservations."""
        with self.sessions() as session:
            rows = rsv.list_plan_responses(session=session, limit=limit)
        # One graph version for all: not one store query per plan.
        version = self.store.version()
        plans = []
        for plan_id, status, response in rows:
            if not response:
                continue
            try:
                plan = PlanOut.model_validate({**response, "status": status, "reservations": []})
            except ValidationError as exc:
                # A row stored by an older version: one bad plan must not hide the others.
                log.warning("plan %s does not validate, left out: %s", plan_id, exc)
                continue
            self._mark_stale(plan, version)
            plans.append(plan)
        return plans

    def _mark_stale(self, plan: PlanOut, version: int | None = None) -> None:
        """Set the plan's stale steps as the graph version (default: now) has the data set."""
        recorded = any(s.node_events is not None for a in plan.agents for s in a.steps)
        if not recorded:
            plan.stale_steps, plan.stale = [], False
            return
        try:
            if version is None:
                version = self.store.version()
            state = self.inputs.context(version, plan.dataset).state
        except (NotFoundError, NoDataError):
            state = None  # the data set is gone: every recorded step has changed
        plan.stale_steps = stale_steps(plan, state)
        plan.stale = bool(plan.stale_steps)

    def plans_version(self) -> tuple:
        """A key that changes whenever list_plans could answer otherwise (plans or graph)."""
        with self.sessions() as session:
            state = rsv.plans_state(session=session)
        return (self.store.version(), *state)

    def delete_plan(self, plan_id: str, *, caller: Caller = OPEN) -> None:
        """Release a plan and its reservations (the caller's own, unless an admin)."""
        with self.sessions() as session:
            row = rsv.get_plan(session=session, plan_id=plan_id)
            _check_owner(caller, row.owner_key_id, f"plan {plan_id}")
            rsv.release_plan(session=session, plan_id=plan_id)
        self.graphs.copy(plan_id)

    def list_reservations(self, *, limit=None, **filters) -> list[ReservationOut]:
        """Reservations filtered by agent, waypoint, plan, status and time (list_reservations)."""
        now = datetime.now(UTC)
        with self.sessions() as session:
            holds = rsv.list_reservations(session=session, now=now, limit=limit, **filters)
        return [reservation_out(h) for h in holds]

    def count_active_reservations(self) -> int:
        """How many reservations are held and unexpired now, over every replica."""
        with self.sessions() as session:
            return rsv.count_active_holds(session=session)

    def get_reservation(self, reservation_id: str) -> ReservationOut:
        """One reservation as it stands now."""
        with self.sessions() as session:
            return reservation_out(
                rsv.get_reservation(session=session, reservation_id=reservation_id)
            )

    def delete_reservation(self, reservation_id: str, *, caller: Caller = OPEN) -> None:
        """Release one reservation (of the caller's own plans, unless an admin)."""
        with self.sessions() as session:
            hold = rsv.get_reservation(session=session, reservation_id=reservation_id)
            owner = rsv.get_plan(session=session, plan_id=hold.plan_id).owner_key_id
            _check_owner(caller, owner, f"reservation {reservation_id}")
            rsv.delete_reservation(session=session, reservation_id=reservation_id)
        self.graphs.copy(hold.plan_id)

    def expire_reservations(self, *, now: datetime | None = None) -> int:
        """Mark held reservations past expiry as expired; update their plans' graphs."""
        with self.sessions() as session:
            by_plan = rsv.expire_reservations_by_plan(session=session, now=now)
        for plan_id in sorted(by_plan):
            self.graphs.copy_now(plan_id, now)
        return sum(by_plan.values())

    def default_agents(self, count: int, *, dataset: str | None = None) -> list[dict]:
        """count agents at 1 m/s on the top-ranked waypoints (the paper's set-up)."""
        rows = top_waypoints(self.store, resolve_dataset(self.store, dataset), count)
        return [
            {"id": f"auv-{i + 1}", "position": {"lat": r["lat"], "lon": r["lon"]}, "speed_mps": 1.0}
            for i, r in enumerate(rows)
        ]

    def sync_plan_graphs(self, *, limit: int = 100) -> int:
        """Write the graphs of plans whose graph is behind (after a crash or a store outage)."""
        with self.sessions() as session:
            behind = rsv.plans_behind_their_graphs(session=session, limit=limit)
        for plan_id in behind:
            self.graphs.copy_now(plan_id)
        return len(behind)


def _check_owner(caller: Caller, owner_key_id: str, what: str) -> None:
    """Refuse (403) to let a caller change what another key made, unless an admin."""
    if not caller.owns(owner_key_id):
        raise ForbiddenError(
            f"{what} was made with another API key: only its owner or an admin may change it"
        )


def _request_hash(request: PlanRequest) -> str:
    """A digest of a plan request as sent (what an Idempotency-Key is bound to)."""
    body = json.dumps(request.model_dump(mode="json", by_alias=True), sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def _expiry(request: PlanRequest, frame: FrameInfo, now: datetime, lease_s: int) -> datetime:
    """When a hold lapses: after the request's TTL if given, else when its frame is over."""
    # Never sooner than the service's lease, so that plans over archives hold too.
    if request.reservation_ttl_s:
        return now + timedelta(seconds=request.reservation_ttl_s)
    return max(frame.end, now + timedelta(seconds=lease_s))


def _spans(window: list[FrameInfo]) -> list[tuple]:
    """A window's frames as index, start and end (not their graphs, which an ingest renames)."""
    return [(f.index, f.start, f.end) for f in window]
