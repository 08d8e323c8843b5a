"""What a plan reads from the graph: the data set's context (frames, state, extent, targets)
and the agents' pathlets, each cached by graph version."""

import dataclasses
import threading
import time
from dataclasses import dataclass

import numpy as np

from app.config import Settings
from app.errors import InvalidRequestError
from app.geo import KM_PER_DEG_LAT
from app.ingest.state import DatasetState, read_state, read_water
from app.kg.pathlets import (
    FrameInfo,
    PathletCache,
    box_area,
    clip_box,
    fetch_pathlet,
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
from app.lru import LRUCache
from app.planner.models import Frame, Node
from app.planning.models import PlanRequest
from app.water import WaterMask

# A pathlet reaches 20% beyond what the agent can travel in the horizon (ALGORITHMS.md).
PATHLET_SLACK = 1.2
# Pathlets covering more than this share of the data set's extent are widened to all of it.
WIDEN_SHARE = 0.5
# How long plans may stay on the prepared version once a newer one is in the store.
PIN_AT_MOST_S = 30.0


class GraphMoved(Exception):
    """An ingest committed while a pathlet was read: what was read may be half gone."""


class NotPrepared(Exception):
    """A plan pinned to the prepared version needs inputs the cache does not hold."""


@dataclass(frozen=True)
class DatasetContext:
    """What every plan on a data set reads first: its frames, state and extent."""

    dataset: str
    frames: list[FrameInfo]
    state: DatasetState | None
    extent: tuple[float, float, float, float] | None
    targets: np.ndarray  # (lat, lon) of the top-K waypoints: the "waypoints" target set
    water: WaterMask | None  # where the data set's grid is ocean; None if ingested without it


@dataclass(frozen=True)
class PlannerInput:
    """The planner's view of the agents' pathlets over a window, shared by the plans on it."""

    nodes: list[Node]
    frames: list[Frame]
    reach_cache: dict  # filled by the planner: reachable sets of this pathlet
    significant: dict[str, set[str]]  # frame graph -> waypoints TED flagged there
    previous: np.ndarray | None  # (lat, lon) of the events of the frame before the window


class PlanningInputs:
    """Data-set contexts and pathlets from one store, cached by graph version."""

    def __init__(self, store: AnyStore, settings: Settings) -> None:
        self.store = store
        self.settings = settings
        self.cache = PathletCache()
        # Data set, frames and state by graph version: each request would read them again.
        self.contexts = LRUCache(size=16)
        self._filling = threading.Lock()
        # The newest version the warm-up has finished with (None without it): while a newer
        # one is being prepared, plans that its cached inputs cover stay on it.
        self.prepared_version: int | None = None
        self._behind_since: float | None = None  # when a newer version was first seen

    def pinned_version(self, current: int) -> int | None:
        """The prepared version if the store's current one is newer (still being prepared),
        for at most PIN_AT_MOST_S after the newer one was first seen."""
        prepared = self.prepared_version
        if prepared is None or prepared >= current:
            return None
        if self._behind_since is None:
            self._behind_since = time.monotonic()
        # A warm-up that never finishes (ingests landing faster than it prepares, or its
        # thread gone) must not keep plans on old data for good.
        return prepared if time.monotonic() - self._behind_since < PIN_AT_MOST_S else None

    def mark_prepared(self, version: int) -> None:
        """Plans may use version now; what older versions cached is no longer needed."""
        self.prepared_version = version
        self._behind_since = None
        self.contexts.forget(lambda key: key[0] < version)
        self.cache.forget(lambda key: key[0][0] < version)

    def context(
        self, version: int, name: str | None, *, cached_only: bool = False
    ) -> DatasetContext:
        """The data set a request names (or the default one), as the graph version has it
        (cached_only: from the cache, else NotPrepared)."""
        key = (version, name)
        context = self.contexts.get(key)
        s = self.settings
        if context is None and cached_only:
            raise NotPrepared()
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
                water=read_water(self.store, dataset),
            )
            # Cached only if no write committed while it was read: then it is all of version.
            if self.store.version() == version:
                self.contexts.put(key, context)
                if name is None:
                    # The default data set, as a request that names it finds it too.
                    self.contexts.put((version, dataset), context)
        return context

    def planner_input(
        self,
        context: DatasetContext,
        window: list[FrameInfo],
        before: FrameInfo | None,
        request: PlanRequest,
        version: int,
        *,
        cached_only: bool = False,
    ) -> PlannerInput:
        """Nodes and frame graphs of the agents' pathlets, cached by graph version
        (cached_only: from the cache, else NotPrepared)."""
        extent = context.extent
        travel_s = sum(f.duration_s for f in window[:-1])
        # Room to snap a start position onto a node, and to see events around the edge.
        margin_km = 2 * self.settings.bridge_spacing_deg * KM_PER_DEG_LAT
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
        return self.pathlet(context, window, before, boxes, radius, version, cached_only)

    def pathlet(
        self,
        context: DatasetContext,
        window: list[FrameInfo],
        before: FrameInfo | None,
        boxes: list[tuple],
        radius: float,
        version: int,
        cached_only: bool = False,
    ) -> PlannerInput:
        """The planner input over boxes and the window: from the cache, or read and cached
        (cached_only: from the cache, else NotPrepared)."""
        dataset, extent = context.dataset, context.extent
        prefix = (version, dataset, radius)
        frames = tuple(f.index for f in window)
        cached = self.cache.covering(prefix, frames, boxes)
        if cached is not None:
            return first_frames(cached, len(window))
        if cached_only:
            raise NotPrepared()
        with self._filling:
            # Concurrent requests that missed together fetch once: the others wait here.
            cached = self.cache.covering(prefix, frames, boxes, count=False)
            if cached is not None:
                return first_frames(cached, len(window))
            if sum(box_area(b) for b in boxes) > WIDEN_SHARE * box_area(extent):
                # Most of the data set anyway: take all of it, so that every request over
                # the region shares this one pathlet and its lookup tables.
                boxes = [extent]
            fetched = ([before] if before else []) + window
            pathlets = [fetch_pathlet(self.store, dataset, fetched, box, radius) for box in boxes]
            merged = merge_pathlets(pathlets)
            nodes, planner_frames = to_planner_input(merged, window, as_rows=True)
            previous = (
                np.array(merged.events.get(before.graph, []), dtype=float).reshape(-1, 2)
                if before
                else None
            )
            cached = PlannerInput(nodes, planner_frames, {}, merged.significant, previous)
            if self.store.version() != version:
                # An ingest committed while the pathlet was read: the frame graphs it read
                # may be retired ones, partly dropped (app.kg.staging). Read it all again.
                raise GraphMoved()
            self.cache.put((prefix, frames, tuple(boxes)), cached)
            return cached


def first_frames(found: PlannerInput, count: int) -> PlannerInput:
    """A cached input cut to the first count frames of its window; its tables stay shared."""
    if len(found.frames) == count:
        return found
    return dataclasses.replace(found, frames=found.frames[:count])
