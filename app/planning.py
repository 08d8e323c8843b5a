"""Plan requests end to end: pathlets from the graph, the planner, reservations, plan records."""

import hashlib
import json
import logging
import math
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta

import numpy as np
from global_land_mask import globe
from pydantic import ValidationError
from sqlalchemy.orm import Session, sessionmaker

from app import reservations as rsv
from app.api.schemas import (
    AgentPlanOut,
    PlanOut,
    PlanRequest,
    ReservationOut,
    StaleStep,
    StepOut,
)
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
from app.ingest.geo import haversine_km
from app.ingest.state import DatasetState, read_state
from app.kg.pathlets import (
    KM_PER_DEG_LAT,
    FrameInfo,
    PathletCache,
    box_area,
    clip_box,
    current_index,
    fetch_pathlet,
    first_open,
    list_frames,
    merge_boxes,
    merge_pathlets,
    node_extent,
    region_box,
    resolve_dataset,
    to_planner_input,
    top_waypoints,
)
from app.kg.store import AnyStore
from app.kg.terms import stamp as frame_stamp
from app.lru import LRUCache
from app.metrics import NO_METRICS, Recorder
from app.plan_graphs import PlanGraphs
from app.planner import run_planner
from app.planner.models import Agent, Problem

log = logging.getLogger("waitr.planning")

# A pathlet reaches 20% beyond what the agent can travel in the horizon (ALGORITHMS.md).
PATHLET_SLACK = 1.2
# Pathlets covering more than this share of the data set's extent are widened to all of it.
WIDEN_SHARE = 0.5
# How often a plan reads the graph again when an ingest commits during its pathlet's read.
GRAPH_MOVED_RETRIES = 2


class _GraphMoved(Exception):
    """An ingest committed while a pathlet was read: what was read may be half gone."""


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
class DatasetContext:
    """What every plan on a data set reads first: its frames, state and extent."""

    dataset: str
    frames: list[FrameInfo]
    state: DatasetState | None
    extent: tuple[float, float, float, float] | None
    targets: np.ndarray  # (lat, lon) of the top-K waypoints: the "waypoints" target set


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
        self.cache = PathletCache()
        # Data set, frames and state by graph version: each request would read them again.
        self.contexts = LRUCache(size=16)
        self._filling = threading.Lock()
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
                plan, window = self._make_plan(ask.request, ask.now, ask.replaces)
                try:
                    return self._commit(ask, window, plan)
                except ReservationConflictError as exc:
                    self.metrics.reservation_conflict()
                    log.info("plan %s lost a waypoint (%s); planning again", plan.id, exc)
            # The last attempt cannot lose: nobody takes holds between its read and its write,
            # so a conflict now means no plan remains (every node near a start is held).
            with self.sessions() as session:
                plan, window = self._make_plan(ask.request, ask.now, ask.replaces, session)
                return self._commit(ask, window, plan, session)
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
            return _first_response(row)

    def _make_plan(self, request: PlanRequest, now: datetime, replaces: str | None, session=None):
        """The plan (not yet held) for a request over the graph and the holds as they are.

        session: take rsv.lock_holds in it before reading the holds (after the pathlet, which
        may take seconds to fetch), and leave the transaction open for _commit.
        """
        for attempt in range(GRAPH_MOVED_RETRIES + 1):
            try:
                return self._plan_on_graph(request, now, replaces, session)
            except _GraphMoved:
                if attempt == GRAPH_MOVED_RETRIES:
                    raise BusyError(
                        "the data set changed while its pathlet was read, again and again; "
                        "try again shortly"
                    ) from None
        raise AssertionError("unreachable")

    def _plan_on_graph(self, request: PlanRequest, now: datetime, replaces, session):
        """_make_plan on the graph as it is now (_GraphMoved if an ingest commits meanwhile)."""
        s = self.settings
        # The version first: what is read after it is at least as new, so a plan recorded
        # with it can only look staler than it is, never fresher.
        version = self.store.version()
        context = self._context(version, request.dataset)
        dataset, frames = context.dataset, context.frames
        if len(frames) < 2:
            raise NoDataError(
                f"data set {dataset} has a single time step: there is nothing to plan over "
                "until data that continues it is ingested"
            )
        window = _window(frames, request.start, request.horizon, s.horizon, now)
        # The frame before the window, whose events give the TED predictor its trend.
        before = frames[window[0].index - 1] if window[0].index > 0 else None
        # Read with the graph the plan is made on: an ingest that lands while it plans must
        # make it stale, not be recorded as what it saw.
        state = context.state
        radius = {a.id: a.observation_radius_km or s.observation_radius_km for a in request.agents}
        nodes, planner_frames, reach_cache, significant, previous = self._planner_input(
            context, window, before, request, version
        )
        if not nodes:
            raise InvalidRequestError("no ocean node of the data set lies near the agents")
        with ExitStack() as stack:
            if session is None:
                session = stack.enter_context(self.sessions())
            else:
                rsv.lock_holds(session=session)
            holds = rsv.active_holds(
                session=session,
                start=window[0].start,
                end=window[-1].end,
                now=now,
                exclude_plan_id=replaces,
            )
            others = rsv.get_agents(session=session, agent_ids={h.agent_id for h in holds})
        other_radius = {i: a.observation_radius_km for i, a in others.items()}
        blocked, claims = _others(holds, other_radius, nodes, window, s.observation_radius_km)
        agents = _place_agents(
            request, nodes, blocked, radius, s.bridge_spacing_deg, holds, window[0].end
        )
        problem = Problem(
            nodes=nodes,
            frames=planner_frames,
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
            # The service reads one frame before the window: blend's climatology is that
            # frame and the present.
            history=[] if previous is None else [previous],
            targets=context.targets if request.target == "waypoints" else None,
            target_radius_km=s.observation_radius_km,
        )
        options = {"time_limit_s": s.oracle_time_limit_s} if request.planner == "oracle" else {}
        result = run_planner(problem, request.planner, **options)
        plan = _plan_out(request, dataset, window, version, problem, result, significant, now)
        for agent in plan.agents:
            for step in agent.steps:
                step.node_events = _node_events(state, step.time, step.waypoint)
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

    def _context(self, version: int, name: str | None) -> DatasetContext:
        """The data set a request names (or the default one), as the graph version has it."""
        key = (version, name)
        context = self.contexts.get(key)
        s = self.settings
        if context is None:
            dataset = resolve_dataset(self.store, name)
            context = DatasetContext(
                dataset=dataset,
                frames=list_frames(self.store, dataset),
                state=read_state(self.store, dataset, with_values=False),
                extent=node_extent(self.store, dataset),
                targets=np.array(
                    [(w["lat"], w["lon"]) for w in top_waypoints(self.store, dataset, s.waypoints)],
                    dtype=float,
                ).reshape(-1, 2),
            )
            self.contexts.put(key, context)
        return context

    def _planner_input(self, context, window, before, request, version):
        """Nodes and frame graphs of the agents' pathlets, cached by graph version."""
        dataset, extent = context.dataset, context.extent
        travel_s = sum(f.duration_s for f in window[:-1])
        # Room to snap a start position onto a node, and to see events around the edge.
        margin_km = 2 * self.settings.bridge_spacing_deg * 111.2
        reach = [
            region_box(
                a.position.lat,
                a.position.lon,
                a.speed_mps * travel_s / 1000.0 * PATHLET_SLACK + margin_km,
            )
            for a in request.agents
        ]
        # Only the part within the data set's nodes matters: boxes that differ beyond it
        # are the same pathlet, and share one cache entry.
        clipped = [b for b in (clip_box(r, extent) for r in reach) if b] if extent else []
        if not clipped:
            raise InvalidRequestError("no ocean node of the data set lies near the agents")
        boxes = merge_boxes(clipped)
        # Events up to the largest observation radius beyond the boxes count too.
        radius = max(
            a.observation_radius_km or self.settings.observation_radius_km for a in request.agents
        )
        prefix = (version, dataset, tuple(f.index for f in window), radius)
        cached = self.cache.covering(prefix, boxes)
        if cached is not None:
            return cached
        with self._filling:
            # Concurrent requests that missed together fetch once: the others wait here.
            cached = self.cache.covering(prefix, boxes, count=False)
            if cached is not None:
                return cached
            if sum(box_area(b) for b in boxes) > WIDEN_SHARE * box_area(extent):
                # Most of the data set anyway: take all of it, so that every request over
                # the region shares this one pathlet and its lookup tables.
                boxes = [extent]
            fetched = ([before] if before else []) + window
            pathlets = [fetch_pathlet(self.store, dataset, fetched, box, radius) for box in boxes]
            merged = merge_pathlets(pathlets)
            nodes, frames = to_planner_input(merged, window)
            previous = (
                np.array(merged.events.get(before.graph, []), dtype=float).reshape(-1, 2)
                if before
                else None
            )
            cached = (nodes, frames, {}, merged.significant, previous)
            if self.store.version() != version:
                # An ingest committed while the pathlet was read: the frame graphs it read
                # may be retired ones, partly dropped (app.kg.staging). Read it all again.
                raise _GraphMoved()
            self.cache.put((prefix, tuple(boxes)), cached)
            return cached

    def _commit(self, ask: _Ask, window, plan: PlanOut, locked=None) -> tuple[PlanOut, int | None]:
        """Record the plan and hold its steps in one transaction: the plan and its revision.

        locked: a session whose transaction holds rsv.lock_holds; the plan is held in it.
        A twin request with the same key stored first: its plan, and None.
        """
        request, now = ask.request, ask.now
        lease_s = self.settings.reservation_ttl_s
        ttl = request.reservation_ttl_s or lease_s
        steps, holds = [], []
        for agent in plan.agents:
            for k, step in enumerate(agent.steps):
                steps.append(
                    rsv.StepSpec(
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
                        rsv.HoldRequest(
                            agent_id=agent.agent_id,
                            waypoint=step.waypoint,
                            start=window[k].start,
                            end=window[k].end,
                            expires_at=_expiry(request, window[k], now, lease_s),
                        )
                    )
        agent_specs = [
            rsv.AgentSpec(
                id=a.agent_id, speed_mps=a.speed_mps, observation_radius_km=a.observation_radius_km
            )
            for a in plan.agents
        ]
        # The response is complete before the write (ids are chosen here), so the stored copy
        # is exactly what the client gets, and what a retry with the same key gets again.
        plan.reservations = sorted(
            (
                ReservationOut(
                    id=h.id,
                    plan_id=plan.id,
                    agent_id=h.agent_id,
                    waypoint=h.waypoint,
                    start=h.start,
                    end=h.end,
                    status="held",
                    expires_at=h.expires_at,
                )
                for h in holds
            ),
            # The order list_reservations gives, so GET /v1/plans/{id} shows the same list.
            key=lambda r: (r.start, r.waypoint, r.id),
        )
        with ExitStack() as stack:
            session = locked or stack.enter_context(self.sessions())
            row = rsv.hold_plan(
                session=session,
                plan=rsv.PlanSpec(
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
                locked=locked is not None,
            )
        if row.id != plan.id:
            # A concurrent request with the same key stored its plan first.
            return _first_response(row), None
        self.metrics.reservations_held(len(holds))
        return plan, row.revision

    def get_plan(self, plan_id: str, *, now: datetime | None = None) -> PlanOut:
        """A stored plan with its reservations as they stand now."""
        return self._read_plan(plan_id, now)[0]

    def _read_plan(
        self, plan_id: str, now: datetime | None = None, session: Session | None = None
    ) -> tuple[PlanOut, int]:
        """A stored plan as get_plan shows it, and the revision it is at least as new as."""
        now = now or datetime.now(UTC)
        with ExitStack() as stack:
            if session is None:
                session = stack.enter_context(self.sessions())
            row = rsv.get_plan(session=session, plan_id=plan_id)
            # Read before the reservations: what follows is this revision or newer.
            revision = row.revision
            body = dict(row.response)
            body["status"] = row.status
            body["reservations"] = [
                _reservation_out(r, now)
                for r in rsv.list_reservations(session=session, plan_id=plan_id)
            ]
        plan = PlanOut.model_validate(body)
        plan.stale_steps = self._stale_steps(plan)
        plan.stale = bool(plan.stale_steps)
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
            plan.stale_steps = self._stale_steps(plan, version)
            plan.stale = bool(plan.stale_steps)
            plans.append(plan)
        return plans

    def plans_version(self) -> tuple:
        """A key that changes whenever list_plans could answer otherwise (plans or graph)."""
        with self.sessions() as session:
            state = rsv.plans_state(session=session)
        return (self.store.version(), *state)

    def _stale_steps(self, plan: PlanOut, version: int | None = None) -> list[StaleStep]:
        """The plan's steps whose node gained or lost events since it was made."""
        recorded = [
            (agent, step)
            for agent in plan.agents
            for step in agent.steps
            if step.node_events is not None
        ]
        if not recorded:
            return []
        try:
            if version is None:
                version = self.store.version()
            state = self._context(version, plan.dataset).state
        except (NotFoundError, NoDataError):
            state = None  # the data set is gone: every recorded step has changed
        stale = []
        for agent, step in recorded:
            now = _node_events(state, step.time, step.waypoint)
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
            rows = rsv.list_reservations(session=session, now=now, limit=limit, **filters)
            return [_reservation_out(r, now) for r in rows]

    def count_active_reservations(self) -> int:
        """How many reservations are held and unexpired now, over every replica."""
        with self.sessions() as session:
            return rsv.count_active_holds(session=session)

    def get_reservation(self, reservation_id: str) -> ReservationOut:
        """One reservation as it stands now."""
        with self.sessions() as session:
            return _reservation_out(
                rsv.get_reservation(session=session, reservation_id=reservation_id),
                datetime.now(UTC),
            )

    def delete_reservation(self, reservation_id: str, *, caller: Caller = OPEN) -> None:
        """Release one reservation (of the caller's own plans, unless an admin)."""
        with self.sessions() as session:
            row = rsv.get_reservation(session=session, reservation_id=reservation_id)
            _check_owner(caller, row.plan.owner_key_id, f"reservation {reservation_id}")
            row = rsv.delete_reservation(session=session, reservation_id=reservation_id)
        self.graphs.copy(row.plan_id)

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


class ExpirySweeper:
    """A thread that marks expired holds as expired every interval_s, and heals plan graphs.

    Reads never wait for it (expiry is checked at read); it makes the database and the plan
    graphs say so. Every replica runs one: the sweep is idempotent, and rows another replica
    is sweeping are skipped (FOR UPDATE SKIP LOCKED on PostgreSQL).
    """

    def __init__(self, planning: PlanningService, interval_s: float) -> None:
        self.planning = planning
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="expiry-sweeper", daemon=True)

    def start(self) -> None:
        """Start sweeping in the background."""
        self._thread.start()

    def stop(self) -> None:
        """Stop, waiting for a sweep in progress."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                expired = self.planning.expire_reservations()
                if expired:
                    log.info("marked %d held reservation(s) expired", expired)
                healed = self.planning.sync_plan_graphs()
                if healed:
                    log.info("wrote %d plan graph(s) that were behind", healed)
            except Exception:
                # A database or store hiccup must not end the sweeping; the next round retries.
                log.exception("reservation expiry sweep failed")


def _request_hash(request: PlanRequest) -> str:
    """A digest of a plan request as sent (what an Idempotency-Key is bound to)."""
    body = json.dumps(request.model_dump(mode="json", by_alias=True), sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def _first_response(row) -> PlanOut:
    """The response first given for a stored plan, marked as a replay."""
    plan = PlanOut.model_validate(row.response)
    plan.mark_replayed()
    return plan


def _plan_out(request, dataset, window, version, problem, result, significant, now) -> PlanOut:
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
        id=rsv.new_id(),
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


def _node_events(state: DatasetState | None, time: datetime, node: str) -> int | None:
    """Events near a node (by IRI) in the frame starting at time, from a data set's state."""
    if state is None:
        return None
    kind, _, cell = node.rsplit("/", 3)[1:]  # .../id/{kind}/{dataset}/{cell}
    return state.node_density(frame_stamp(time), f"{kind}/{cell}")


def _expiry(request: PlanRequest, frame: FrameInfo, now: datetime, lease_s: int) -> datetime:
    """When a hold lapses: after the request's TTL if given, else when its frame is over."""
    # Never sooner than the service's lease, so that plans over archives hold too.
    if request.reservation_ttl_s:
        return now + timedelta(seconds=request.reservation_ttl_s)
    return max(frame.end, now + timedelta(seconds=lease_s))


def _window(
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


def _others(holds, other_radius, nodes, window, default_radius):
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


def _place_agents(request, nodes, blocked, radius, spacing_deg, holds, first_end) -> list[Agent]:
    """Each agent on the nearest free node; positions on land or far from every node refused.

    When the nodes near a position are all held by others at the start (first_end: the end
    of the first frame), that is a conflict with those holds.
    """
    lat = np.array([n.lat for n in nodes])
    lon = np.array([n.lon for n in nodes])
    # 1.5 lattice spacings: open water always has a node nearer; coasts may need the margin.
    max_km = 1.5 * spacing_deg * KM_PER_DEG_LAT
    taken = {node for k, node in blocked if k == 0}
    agents = []
    for i, a in enumerate(request.agents):
        where = f"agents[{i}].position ({a.position.lat}, {a.position.lon})"
        if globe.is_land(a.position.lat, a.position.lon):
            raise InvalidRequestError(f"{where} of agent {a.id} is on land")
        dist = haversine_km(a.position.lat, a.position.lon, lat, lon)
        free = [int(n) for n in np.argsort(dist, kind="stable") if int(n) not in taken]
        if (not free or dist[free[0]] > max_km) and dist.size and dist.min() <= max_km:
            near = {nodes[n].id for n in np.flatnonzero(dist <= max_km)}
            held = [h for h in holds if h.waypoint in near and h.start < first_end]
            if held:
                raise ReservationConflictError(
                    f"{where} of agent {a.id}: every node within {max_km:.0f} km is held by "
                    "another plan at the start",
                    details=[rsv.reservation_to_dict(h) for h in held],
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
            recovery = _nearest_node(a.recovery, f"agents[{i}].recovery", a.id, lat, lon, max_km)
        endurance_s = a.endurance_h * 3600.0 if a.endurance_h is not None else None
        agents.append(
            Agent(
                a.id, free[0], a.speed_mps, radius[a.id], recovery=recovery, endurance_s=endurance_s
            )
        )
    return agents


def _nearest_node(position, where: str, agent_id: str, lat, lon, max_km: float) -> int:
    """The node nearest a position, refusing land and places far from every node."""
    label = f"{where} ({position.lat}, {position.lon}) of agent {agent_id}"
    if globe.is_land(position.lat, position.lon):
        raise InvalidRequestError(f"{label} is on land")
    dist = haversine_km(position.lat, position.lon, lat, lon)
    node = int(np.argmin(dist))
    if dist[node] > max_km:
        raise InvalidRequestError(
            f"{label} is {dist[node]:.0f} km from the nearest node of the data set "
            f"(at most {max_km:.0f} km) or outside this agent's reach"
        )
    return node


def _reservation_out(row, now: datetime) -> ReservationOut:
    """A reservation row as the API shows it (held past expiry shows as expired)."""
    status = row.status
    if status == "held" and row.expires_at <= now:
        status = "expired"
    return ReservationOut(
        id=row.id,
        plan_id=row.plan_id,
        agent_id=row.agent_id,
        waypoint=row.waypoint,
        start=row.start,
        end=row.end,
        status=status,
        expires_at=row.expires_at,
    )
