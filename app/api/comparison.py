"""/v1/comparison: the paper's protocol (WAITR vs greedy) on a stored data set, and its optimum."""

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request

from app.api.deps import SettingsDep, StoreDep
from app.api.features.routes import ERRORS, DatasetQuery
from app.config import Settings
from app.errors import BusyError, InvalidRequestError, NoDataError, WaitrError
from app.evaluation import report_dict, run_protocol, store_scenario
from app.kg.pathlets import list_frames, resolve_dataset
from app.kg.store import AnyStore
from app.lru import LRUCache
from app.memory import release_freed_memory
from app.planner.evaluate import TARGETS, PlannerSpec, Scenario, check_specs, check_target

log = logging.getLogger("waitr")

# The planners a comparison may run: the receding-horizon ones. The oracle solves a MILP over
# the whole episode (up to its time limit), too much for a GET: it runs in the background.
ALLOWED = ("waitr", "greedy", "greedy-reachable")
MAX_AGENTS = 10
CACHE_SIZE = 8
MAX_WAITING = 2
# Optimum solves waiting for the worker; past that, new ones are refused and asked for again by
# a later request, so that a burst of parameters cannot queue hours of solving.
OPTIMUM_QUEUE = 4
OPTIMUM_CACHE = 32
# How long shutdown waits for a running solve (HiGHS cannot be interrupted) before leaving it.
STOP_TIMEOUT_S = 30.0
PENDING = {"status": "pending"}

router = APIRouter(prefix="/v1", tags=["comparison"], responses=ERRORS)


class Optima:
    """The optimum of each comparison, solved one at a time by a background thread.

    Results are kept by key (graph version, data set, agents, target), at most `cache_size` of
    them; at most `queue_size` solves wait. Requests only look up and enqueue: no lock is held
    while a solve runs.
    """

    def __init__(self, queue_size: int = OPTIMUM_QUEUE, cache_size: int = OPTIMUM_CACHE) -> None:
        self.cache_size = cache_size
        self._results: OrderedDict = OrderedDict()
        self._pending: set = set()  # keys queued or being solved
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._started = False
        self._thread = threading.Thread(target=self._run, name="waitr-optimum", daemon=True)

    def lookup(self, key: tuple, solve: Callable[[], dict]) -> dict:
        """The optimum of key if solved, else PENDING with solve() queued (when there is room)."""
        with self._lock:
            if key in self._results:
                self._results.move_to_end(key)
                return self._results[key]
            if key in self._pending or self._stopping.is_set():
                return PENDING
            try:
                self._queue.put_nowait((key, solve))
            except queue.Full:
                return PENDING  # refused: a later request (the map polls) asks again
            self._pending.add(key)
            # Started on first use: an app that never compares runs no thread.
            if not self._started:
                self._started = True
                self._thread.start()
        return PENDING

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Drop the queued solves, let a running one finish (for a while), end the thread."""
        self._stopping.set()
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass  # the worker sees _stopping once its solve ends
        if self._thread.is_alive():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("an optimum solve is still running at shutdown; it is abandoned")

    @property
    def alive(self) -> bool:
        """Whether the worker thread runs."""
        return self._thread.is_alive()

    def _run(self) -> None:
        while not self._stopping.is_set():
            item = self._queue.get()
            if item is None or self._stopping.is_set():
                return
            key, solve = item
            try:
                result = solve()
            except WaitrError as exc:
                result = {"status": "failed", "message": exc.message}
            except Exception:  # noqa: BLE001 - a failed solve is reported in the answer, not raised
                log.exception("the optimum of comparison %s failed", key)
                result = {"status": "failed", "message": "the solve failed (see the service log)"}
            with self._lock:
                self._pending.discard(key)
                self._results[key] = result
                while len(self._results) > self.cache_size:
                    self._results.popitem(last=False)
            del item, solve
            release_freed_memory()


class Comparisons:
    """One app's comparison reports, whole-region scenarios and optima, kept by graph version.

    Reports by (kg_version, dataset, params); scenarios by (kg_version, dataset): fetching the
    whole region is most of a first comparison's time, and every agent count and horizon
    shares it. One comparison computes at a time (`lock`): concurrent askers of the same one
    wait and find it cached, and the CPU-bound planners do not swamp a small machine. At most
    MAX_WAITING requests wait for it, each no longer than the plan queue's timeout, so waiting
    comparisons cannot take every worker thread of the service. The optima (`optima`) are
    solved apart, in the background.
    """

    def __init__(self) -> None:
        self.reports = LRUCache(size=CACHE_SIZE)
        self.regions = LRUCache(size=2)
        self.lock = threading.Lock()
        self.guard = threading.Lock()  # the count of waiters, and its cache check
        self.waiting = 0
        self.optima = Optima()

    def stop(self) -> None:
        """End the optimum worker (at the app's shutdown)."""
        self.optima.stop()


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
                "(the optimum comes with every comparison; the oracle itself runs in "
                "`waitr evaluate`)",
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


def prepare_region(
    cache: "Comparisons", store: AnyStore, settings: Settings, dataset: str, version: int
) -> None:
    """Read a data set's whole region ahead (app.planning.warmup calls it for each new graph
    version), so that its first comparison finds it cached; older versions' regions go."""
    with cache.lock:
        _region(cache, store, dataset, version, settings)
    cache.regions.forget(lambda key: key[0] < version)


def _scenario(
    cache: Comparisons, store: AnyStore, dataset: str, version: int, agents: int, settings
) -> Scenario:
    """The whole region with the agents started on the top waypoints."""
    region = _region(cache, store, dataset, version, settings)
    if len(region.waypoints) < agents:
        raise InvalidRequestError(
            f"{agents} agents need as many waypoints to start on; "
            f"data set {dataset!r} has {len(region.waypoints)}",
            details={"field": "agents", "value": agents},
        )
    return Scenario(
        nodes=region.nodes,
        frames=region.frames,
        waypoints=region.waypoints,
        starts=region.waypoints[:agents],
        speed_mps=region.speed_mps,
        radius_km=region.radius_km,
    )


def compare(
    cache: Comparisons,
    store: AnyStore,
    dataset: str,
    *,
    agents: int,
    horizon: int,
    specs: list[PlannerSpec],
    settings: Settings,
    target: str = "waypoints",
) -> dict:
    """The planners' report of a data set, computed once per graph version and parameters."""
    version = store.version()
    key = (version, dataset, agents, horizon, target, tuple(s.label for s in specs))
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
            cached = _computed(
                cache, store, dataset, version, agents, horizon, specs, settings, target
            )
            with cache.guard:
                cache.reports.put(key, cached)
        return cached
    finally:
        cache.lock.release()


def _busy() -> BusyError:
    """The 503 for a comparison that found the queue full or waited too long."""
    return BusyError("other comparisons are running; retry in a moment")


def _computed(cache, store, dataset, version, agents, horizon, specs, settings, target) -> dict:
    """The planners' report, computed (the caller holds the lock)."""
    started = time.perf_counter()
    scenario = _scenario(cache, store, dataset, version, agents, settings)
    evaluation = run_protocol(
        scenario,
        specs,
        horizon=horizon,
        gamma=settings.gamma,
        predictor="forecast",
        oracle_time_limit_s=settings.oracle_time_limit_s,
        settings=settings,
        target=target,
    )
    report = report_dict(evaluation, scenario)
    report["starts"] = report.pop("agents")
    for entry in report["planners"].values():
        entry.pop("ratio_to_oracle")  # always null here: ratio_to_optimum says it per request
    report.update(
        dataset=dataset,
        kg_version=str(version),
        agents=agents,
        times=[f.time for f in scenario.frames],
        elapsed_s=round(time.perf_counter() - started, 3),
    )
    return report


def solve_optimum(cache, store, dataset, version, agents, target, settings) -> dict:
    """The optimum's figures: the oracle on the comparison's scenario, within its time limit."""
    if store.version() != version:
        # Nobody asks for this version's optimum any more: a new key does.
        return {"status": "failed", "message": "the graph changed before the solve began"}
    scenario = _scenario(cache, store, dataset, version, agents, settings)
    evaluation = run_protocol(
        scenario,
        [PlannerSpec("oracle", "oracle")],
        horizon=1,  # the oracle plans the whole episode at once: no horizon
        gamma=settings.gamma,
        predictor="forecast",
        oracle_time_limit_s=settings.oracle_time_limit_s,
        settings=settings,
        target=target,
    )
    oracle = report_dict(evaluation, scenario)["planners"]["oracle"]
    fields = ("status", "covered", "total", "ecr", "gap", "bound", "objective", "solver_seconds")
    fields += ("covered_other", "total_other", "ecr_other", "hazard_exposure", "distance_km")
    return {
        **{name: oracle.get(name) for name in fields},
        "time_limit_s": settings.oracle_time_limit_s,
    }


def ratio(covered: int, optimum: int) -> float | None:
    """covered / the optimum's covered (evaluate's rule: 0 of 0 is 1, more than 0 of 0 none)."""
    if optimum > 0:
        return round(covered / optimum, 6)
    return 1.0 if covered == 0 else None


def with_optimum(report: dict, optimum: dict) -> dict:
    """A copy of a (cached, shared) report with the optimum and each planner's share of it."""
    known = "covered" in optimum and optimum["covered"] is not None
    planners = {
        label: {
            **entry,
            "ratio_to_optimum": ratio(entry["covered"], optimum["covered"]) if known else None,
        }
        for label, entry in report["planners"].items()
    }
    return {**report, "optimum": optimum, "planners": planners}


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
    target: Annotated[
        str,
        Query(
            max_length=20,
            description="the events to cover: 'waypoints' (within the observation radius of "
            "the top-K waypoints) or 'all'",
            json_schema_extra={"enum": list(TARGETS)},
        ),
    ] = "waypoints",
) -> dict:
    """WAITR vs greedy on a data set by the paper's protocol, each as a share of the optimum.

    The optimum is solved in the background: `optimum.status` is "pending" until it is known.
    """
    if horizon > settings.max_horizon:
        raise InvalidRequestError(
            f"horizon must be at most {settings.max_horizon}, got {horizon}",
            details={"field": "horizon", "value": horizon},
        )
    specs = check_planners(planners)
    target = check_target(target)
    name = resolve_dataset(store, dataset)
    report = compare(
        comparisons,
        store,
        name,
        agents=agents,
        horizon=horizon,
        specs=specs,
        settings=settings,
        target=target,
    )
    version = int(report["kg_version"])
    # The optimum does not depend on the horizon or the planners: one solve serves them all.
    key = (version, name, agents, target)
    optimum = comparisons.optima.lookup(
        key,
        lambda: solve_optimum(comparisons, store, name, version, agents, target, settings),
    )
    return with_optimum(report, optimum)
