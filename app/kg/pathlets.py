"""Pathlets: one SPARQL query per agent's region, into networkx graphs and planner data."""

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from app.errors import NoDataError, NotFoundError
from app.geo import KM_PER_DEG_LAT
from app.kg import queries
from app.kg.namespace import graph_iri, iri
from app.kg.store import AnyStore
from app.kg.terms import check_name, iso
from app.lru import LRUCache
from app.planner.models import Frame, Node


@dataclass(frozen=True)
class FrameInfo:
    """A time frame of a data set as the graph describes it."""

    index: int
    iri: str
    graph: str
    start: datetime
    end: datetime
    duration_s: float


@dataclass
class Pathlet:
    """A bounded subgraph of the knowledge graph over a run of frames."""

    nodes: dict[str, tuple[float, float, str]]  # IRI -> (lat, lon, kind)
    edges: dict[str, list[tuple[str, str, float, float, float]]]  # frame graph -> edges
    hazards: dict[str, dict[str, float]]  # frame graph -> node IRI -> severity
    events: dict[str, list[tuple[float, float]]]  # frame graph -> (lat, lon) of events
    significant: dict[str, set[str]] = field(default_factory=dict)  # frame graph -> TED flags


class PathletCache(LRUCache):
    """Planner inputs and shortest-travel-time tables, valid while the graph version holds;
    keyed by (prefix, window, boxes), so that a pathlet over a larger region, or over more
    frames from the same first frame, serves a request inside it."""

    def covering(self, prefix: tuple, window: tuple, boxes: list[tuple], *, count: bool = True):
        """A value cached under (prefix, a window starting with window, boxes holding each of
        boxes), or None.

        A pathlet over a larger region serves a request inside it: the planner only sees more
        nodes, which the agents' reach tables then rule in or out. One over a longer horizon
        from the same frame serves a shorter one: its first frames are the shorter window's.
        count: whether the lookup counts as a hit or miss (a second look after waiting for a
        fill does not).
        """
        with self._lock:
            for key in reversed(self._items):
                cached_prefix, cached_window, cached_boxes = key
                if (
                    cached_prefix == prefix
                    and cached_window[: len(window)] == window
                    and all(any(contains(c, b) for c in cached_boxes) for b in boxes)
                ):
                    self.hits += count
                    self._items.move_to_end(key)
                    return self._items[key]
            self.misses += count
            return None


def parse_time(text: str) -> datetime:
    """An ISO 8601 time as the graph writes it (UTC with a Z) as an aware datetime."""
    value = datetime.fromisoformat(text)
    # A time without an offset is taken as UTC, the service's only time zone.
    return value if value.tzinfo else value.replace(tzinfo=UTC)


def first_open(ends: Iterable[datetime], at: datetime) -> int | None:
    """The index of the earliest frame not yet over at a time (by the frames' ends), or None."""
    return next((i for i, end in enumerate(ends) if end > at), None)


def current_index(ends: Iterable[datetime], now: datetime | None = None) -> int:
    """The index of the frame a plan made now starts in: the earliest not over, else the first."""
    found = first_open(ends, now or datetime.now(UTC))
    # An archive wholly in the past plans from its start.
    return 0 if found is None else found


def list_datasets(store: AnyStore) -> list[dict]:
    """Every data set in the graph with its frame count and time span."""
    return store.select(queries.DATASETS)


def resolve_dataset(store: AnyStore, name: str | None) -> str:
    """The named data set, or when none is named the latest of those one can plan over."""
    if name is not None:
        # Before the store is asked anything: a bad name is refused the same with or without data.
        check_name(name)
    datasets = list_datasets(store)
    if not datasets:
        raise NoDataError("no data set has been ingested yet: run `waitr ingest SOURCE` first")
    if name is None:
        # A single time step has no frame to move into; prefer data sets with two or more.
        return max(datasets, key=lambda d: (d["frames"] > 1, d.get("last", ""), d["label"]))[
            "label"
        ]
    if name not in {d["label"] for d in datasets}:
        known = ", ".join(sorted(d["label"] for d in datasets))
        raise NotFoundError(f"no data set named {name!r}; known: {known}")
    return name


def top_waypoints(store: AnyStore, dataset: str, count: int) -> list[dict]:
    """The count best-ranked waypoints of a data set: rank, lat, lon."""
    static = graph_iri("static", dataset, base=store.base_iri)
    return store.select(queries.top_waypoints(static, count))


def list_frames(store: AnyStore, dataset: str) -> list[FrameInfo]:
    """The frames of a data set, in time order."""
    rows = store.select(queries.frames(iri("dataset", dataset, base=store.base_iri)))
    return [
        FrameInfo(
            index=r["index"],
            iri=r["frame"],
            graph=r["graph"],
            start=parse_time(r["start"]),
            end=parse_time(r["end"]),
            duration_s=r["duration"],
        )
        for r in rows
    ]


def node_extent(store: AnyStore, dataset: str) -> tuple[float, float, float, float] | None:
    """(south, west, north, east) around a data set's nodes; None when it has none."""
    static = graph_iri("static", dataset, base=store.base_iri)
    rows = store.select(queries.node_extent(static))
    if not rows or rows[0].get("south") is None:
        return None
    row = rows[0]
    return (row["south"], row["west"], row["north"], row["east"])


def clip_box(box: tuple, extent: tuple) -> tuple[float, float, float, float] | None:
    """The part of box within extent, or None when they do not meet."""
    south, west = max(box[0], extent[0]), max(box[1], extent[1])
    north, east = min(box[2], extent[2]), min(box[3], extent[3])
    return (south, west, north, east) if south <= north and west <= east else None


def box_area(box: tuple) -> float:
    """Area of a box in square degrees (for comparing boxes of one region)."""
    return (box[2] - box[0]) * (box[3] - box[1])


def contains(outer: tuple, inner: tuple) -> bool:
    """Whether box inner lies within box outer."""
    return (
        outer[0] <= inner[0]
        and outer[1] <= inner[1]
        and inner[2] <= outer[2]
        and inner[3] <= outer[3]
    )


def region_box(
    lat: float, lon: float, radius_km: float, snap_deg: float = 0.5
) -> tuple[float, float, float, float]:
    """(south, west, north, east) of a box reaching radius_km from a point.

    The box grows outward to whole multiples of snap_deg, so that agents near each other
    share pathlets and their cached lookup tables.
    """
    dlat = radius_km / KM_PER_DEG_LAT
    dlon = radius_km / (KM_PER_DEG_LAT * max(math.cos(math.radians(lat)), 0.05))
    return (
        max(-90.0, math.floor((lat - dlat) / snap_deg) * snap_deg),
        max(-180.0, math.floor((lon - dlon) / snap_deg) * snap_deg),
        min(90.0, math.ceil((lat + dlat) / snap_deg) * snap_deg),
        min(180.0, math.ceil((lon + dlon) / snap_deg) * snap_deg),
    )


def merge_boxes(boxes: list[tuple[float, float, float, float]]) -> list[tuple]:
    """Overlapping boxes joined into their bounding boxes: one query serves agents close by."""
    merged: list[tuple[float, float, float, float]] = []
    for box in sorted(set(boxes)):
        for i, other in enumerate(merged):
            if (
                box[0] <= other[2]
                and other[0] <= box[2]
                and box[1] <= other[3]
                and other[1] <= box[3]
            ):
                merged[i] = (
                    min(box[0], other[0]),
                    min(box[1], other[1]),
                    max(box[2], other[2]),
                    max(box[3], other[3]),
                )
                break
        else:
            merged.append(box)
    return merged if len(merged) == len(set(boxes)) else merge_boxes(merged)


def fetch_pathlet(
    store: AnyStore,
    dataset: str,
    frames: list[FrameInfo],
    box: tuple[float, float, float, float],
    margin_km: float,
) -> Pathlet:
    """Cut one pathlet out of the graph with a single SPARQL query."""
    south, west, north, east = box
    mid = (south + north) / 2
    dlat = margin_km / KM_PER_DEG_LAT
    dlon = margin_km / (KM_PER_DEG_LAT * max(math.cos(math.radians(mid)), 0.05))
    event_box = (south - dlat, west - dlon, north + dlat, east + dlon)
    static = graph_iri("static", dataset, base=store.base_iri)
    temporal = graph_iri("temporal", dataset, base=store.base_iri)
    sparql = queries.pathlet(static, temporal, [f.graph for f in frames], box, event_box)
    pathlet = Pathlet({}, {f.graph: [] for f in frames}, {f.graph: {} for f in frames}, {})
    for graph in pathlet.edges:
        pathlet.events[graph] = []
    for kind, g, a, b, x, y, z in store.select_lexical(sparql):
        if kind == "edge":
            pathlet.edges[g].append((a, b, float(x), float(y), float(z)))
        elif kind == "event":
            pathlet.events[g].append((float(y), float(z)))
        elif kind == "hazard":
            pathlet.hazards[g][a] = float(x)
        elif kind == "significant":
            pathlet.significant.setdefault(g, set()).add(a)
        else:
            kind = "waypoint" if b.endswith("#Waypoint") else "bridge"
            pathlet.nodes[a] = (float(y), float(z), kind)
    return pathlet


def merge_pathlets(pathlets: list[Pathlet]) -> Pathlet:
    """The union of several pathlets (agents' regions overlap)."""
    merged = Pathlet({}, {}, {}, {})
    for p in pathlets:
        merged.nodes.update(p.nodes)
        for g, edges in p.edges.items():
            merged.edges.setdefault(g, set()).update(edges)
        for g, hz in p.hazards.items():
            merged.hazards.setdefault(g, {}).update(hz)
        for g, ev in p.events.items():
            merged.events.setdefault(g, set()).update(ev)
        for g, flagged in p.significant.items():
            merged.significant.setdefault(g, set()).update(flagged)
    merged.edges = {g: sorted(e) for g, e in merged.edges.items()}
    merged.events = {g: sorted(e) for g, e in merged.events.items()}
    return merged


def to_planner_input(
    pathlet: Pathlet, frames: list[FrameInfo], *, as_rows: bool = False
) -> tuple[list[Node], list[Frame]]:
    """Planner nodes (waypoints first, then by IRI) and one directed graph per frame.

    as_rows: each frame's edges as Frame.edge_rows instead of a DiGraph (the same edges, a
    fraction of the memory).
    """
    order = sorted(pathlet.nodes, key=lambda n: (pathlet.nodes[n][2] != "waypoint", n))
    index = {n: i for i, n in enumerate(order)}
    nodes = [Node(n, *pathlet.nodes[n][:2], kind=pathlet.nodes[n][2]) for n in order]
    planner_frames = []
    for f in frames:
        rows = []
        for a, b, dist, exposure, along in pathlet.edges.get(f.graph, []):
            if a in index and b in index:
                rows.append((index[a], index[b], dist, exposure, along))
                rows.append((index[b], index[a], dist, exposure, -along))
        hazard = np.zeros(len(nodes))
        for n, severity in pathlet.hazards.get(f.graph, {}).items():
            if n in index:
                hazard[index[n]] = severity
        events = np.array(pathlet.events.get(f.graph, []), dtype=float).reshape(-1, 2)
        frame = Frame(
            index=f.index,
            time=iso(f.start),
            duration_s=f.duration_s,
            graph=None,
            node_hazard=hazard,
            events=events,
            edge_rows=_last_of_each_pair(np.array(rows, dtype=float).reshape(-1, 5)),
        )
        if not as_rows:
            frame.graph, frame.edge_rows = frame.movement_graph(), None
        planner_frames.append(frame)
    return nodes, planner_frames


def _last_of_each_pair(rows: np.ndarray) -> np.ndarray:
    """The rows with one per (a, b), the last given, as a DiGraph keeps an edge added twice."""
    if rows.shape[0] == 0:
        return rows
    pairs = rows[:, :2]
    # np.unique keeps the first of each: look from the end.
    _, first_from_end = np.unique(pairs[::-1], axis=0, return_index=True)
    return rows[::-1][np.sort(first_from_end)][::-1]
