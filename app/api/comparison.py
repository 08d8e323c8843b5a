"""/v1/comparison: the paper's protocol (WAITR vs greedy) run on a stored data set."""

import threading
import time
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request

from app.api.deps import SettingsDep, StoreDep
from app.api.features import ERRORS, DatasetQuery
from app.config import Settings
from app.errors import BusyError, InvalidRequestError, NoDataError
from app.evaluation import report_dict, run_protocol, store_scenario
from app.kg.pathlets import PathletCache, list_frames, resolve_dataset
from app.kg.store import AnyStore
from app.planner.evaluate import PlannerSpec, Scenario, check_specs

# The planners a comparison may run: the receding-horizon ones. The oracle solves a MILP over
# the whole episode (a minute on the demo data), too much for a GET.
ALLOWED = ("waitr", "greedy", "greedy-reachable")
MAX_AGENTS = 10
CACHE_SIZE = 8
MAX_WAITING = 2

router = APIRouter(prefix="/v1", tags=["comparison"], responses=ERRORS)


class Comparisons:
    """One app's comparison reports and whole-region scenarios, kept by graph version.

    Reports by (kg_version, dataset, params); scenarios by (kg_version, dataset): fetching the
    whole region is most of a first comparison's time, and every agent count and horizon
    shares it. One comparison computes at a time (`lock`): concurrent askers of the same one
    wait and find it cached, and the CPU-bound planners do not swamp a small machine. At most
    MAX_WAITING requests wait for it, each no longer than the plan queue's timeout, so waiting
    comparisons cannot take every worker thread of the service.
    """

    def __init__(self) -> None:
        self.reports = PathletCache(size=CACHE_SIZE)
        self.regions = PathletCache(size=2)
        self.lock = threading.Lock()
        self.guard = threading.Lock()  # the count of waiters, and its cache check
        self.waiting = 0


def get_comparisons(request: Request) -> Comparisons:
    """This app's Comparisons (made with the app)."""
    return request.app.state.comparisons


def check_planners(text: str) -> list[PlannerSpec]:
    """The planners a comparison runs, from "waitr,greedy" (name or name@predictor)."""
    names = [p.strip() for p in text.split(",") if p.strip()]
    details = {"field": "planners", "value": text}
    if not names:
        raise InvalidRequestError("name at least one planner", details=details)
    try:
        specs = check_specs(names, "forecast")
    except InvalidRequestError as exc:
        raise InvalidRequestError(f"planners: {exc.message}", details=details) from None
    for spec in specs:
        if spec.planner not in ALLOWED:
            raise InvalidRequestError(
                f"planners: {spec.planner!r} cannot run here; choose from {', '.join(ALLOWED)} "
                "(the oracle runs in `waitr evaluate`)",
                details=details,
            )
    return specs


def _region(
    cache: Comparisons, store: AnyStore, dataset: str, version: int, settings: Settings
) -> Scenario:
    """The data set's whole region as a scenario with every top waypoint (starts unset)."""
    key = (version, dataset, settings.observation_radius_km, settings.waypoints)
    region = cache.regions.get(key)
    if region is None:
        frames = list_frames(store, dataset)
        if len(frames) < 2:
            raise NoDataError(
                f"data set {dataset!r} has {len(frames)} frame(s): there is nothing to move through"
            )
        region = store_scenario(
            store,
            dataset,
            frames,
            agents=0,
            radius_km=settings.observation_radius_km,
            waypoints=settings.waypoints,
            settings=settings,
        )
        cache.regions.put(key, region)
    return region


def compare(
    cache: Comparisons,
    store: AnyStore,
    dataset: str,
    *,
    agents: int,
    horizon: int,
    specs: list[PlannerSpec],
    settings: Settings,
) -> dict:
    """The comparison report of a data set, computed once per graph version and parameters."""
    version = store.version()
    key = (version, dataset, agents, horizon, tuple(s.label for s in specs))
    with cache.guard:
        cached = cache.reports.get(key)
        if cached is not None:
            return cached
        if cache.waiting >= MAX_WAITING:
            raise _busy()
        cache.waiting += 1
    try:
        acquired = cache.lock.acquire(timeout=settings.plan_queue_timeout_s)
    finally:
        with cache.guard:
            cache.waiting -= 1
    if not acquired:
        raise _busy()
    try:
        with cache.guard:
            cached = cache.reports.get(key)
        if cached is None:
            cached = _computed(cache, store, dataset, version, agents, horizon, specs, settings)
            with cache.guard:
                cache.reports.put(key, cached)
        return cached
    finally:
        cache.lock.release()


def _busy() -> BusyError:
    """The 503 for a comparison that found the queue full or waited too long."""
    return BusyError("other comparisons are running; retry in a moment")


def _computed(cache, store, dataset, version, agents, horizon, specs, settings) -> dict:
    """The comparison report, computed (the caller holds the lock)."""
    started = time.perf_counter()
    region = _region(cache, store, dataset, version, settings)
    if len(region.waypoints) < agents:
        raise InvalidRequestError(
            f"{agents} agents need as many waypoints to start on; "
            f"data set {dataset!r} has {len(region.waypoints)}",
            details={"field": "agents", "value": agents},
        )
    scenario = Scenario(
        nodes=region.nodes,
        frames=region.frames,
        waypoints=region.waypoints,
        starts=region.waypoints[:agents],
        speed_mps=region.speed_mps,
        radius_km=region.radius_km,
    )
    evaluation = run_protocol(
        scenario,
        specs,
        horizon=horizon,
        gamma=settings.gamma,
        predictor="forecast",
        oracle_time_limit_s=60.0,
        settings=settings,
    )
    report = report_dict(evaluation, scenario)
    report["starts"] = report.pop("agents")
    report.update(
        dataset=dataset,
        kg_version=str(version),
        agents=agents,
        times=[f.time for f in region.frames],
        elapsed_s=round(time.perf_counter() - started, 3),
    )
    return report


@router.get("/comparison")
def get_comparison(
    store: StoreDep,
    comparisons: Annotated[Comparisons, Depends(get_comparisons)],
    settings: SettingsDep,
    dataset: DatasetQuery = None,
    agents: Annotated[
        int, Query(ge=1, le=MAX_AGENTS, description="agents, started on the top waypoints")
    ] = 3,
    horizon: Annotated[int, Query(ge=1, description="frames each planning step looks ahead")] = 6,
    planners: Annotated[
        str,
        Query(
            max_length=200,
            description=f"comma-separated, from {', '.join(ALLOWED)} (name@predictor too)",
        ),
    ] = "waitr,greedy",
) -> dict:
    """WAITR vs greedy on a data set by the paper's protocol: ECR, coverage, hazard, distance."""
    if horizon > settings.max_horizon:
        raise InvalidRequestError(
            f"horizon must be at most {settings.max_horizon}, got {horizon}",
            details={"field": "horizon", "value": horizon},
        )
    specs = check_planners(planners)
    name = resolve_dataset(store, dataset)
    return compare(
        comparisons, store, name, agents=agents, horizon=horizon, specs=specs, settings=settings
    )
