"""What the graph keeps of an ingested data set so that later sources can continue it.

A continuation must mean what the first ingest meant: the same event threshold, waypoints and
TED delta, and events of its first new frame measured against the data set's last step. The
state holds those, the frames' digests (so that re-ingesting the same data writes nothing) and
each frame's waypoint densities (so that the temporal graph can be rebuilt whole). It is one
JSON literal in the data set's own graph, graph/state/{dataset}, written in the same transaction
as the frames it describes.
"""

import base64
import dataclasses
import hashlib
import json
import zlib
from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidSourceError
from app.ingest.clustering import WaypointPick
from app.ingest.fields import HycomData, event_steps
from app.ingest.products import Continuation, IngestOptions, IngestProducts
from app.kg.namespace import BASE_IRI, WAITR, graph_iri, iri
from app.kg.terms import stamp as frame_stamp
from app.kg.terms import string, u
from app.water import WaterMask

STATE_FORMAT = 1
_PICK_FIELDS = ("rank", "row", "col", "lat", "lon", "pr_score", "wpr_score", "covered_events")


@dataclass
class DatasetState:
    """The continuation state of one data set (see the module docstring)."""

    dataset: str
    options: dict
    event_variable: str
    theta: float | None
    ted_delta: float | None
    grid: str  # digest of lat, lon and the ocean mask: a continuation must share the grid
    picks: list[dict]
    node_ids: list[str]  # waypoint/r12c34, bridge/r3c4: the waypoints first, in rank order
    stamps: list[str]  # every step of the data set, in time order
    digests: dict[str, str]  # stamp -> digest of its frame graph (end time left out)
    densities: dict[str, list[int]]  # stamp -> event density at each node (as node_ids)
    last_time: str  # ISO time of the last step
    last_values: str = ""  # X at the last step: float64, zlib, base64 (a triple of its own)
    # stamp -> digest of X at that step: a step whose field changed where no event shows is
    # still a change (the next frame is measured against it)
    value_digests: dict[str, str] = field(default_factory=dict)
    # stamp -> the graph holding the frame, for frames not in their first graph (a rewritten
    # frame is loaded under a new name ahead of the commit that switches to it)
    frame_graphs: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        """The state as compact JSON, without the last step's values (kept apart: they are big)."""
        data = dataclasses.asdict(self)
        del data["last_values"]
        return json.dumps({"format": STATE_FORMAT, **data}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, last_values: str = "") -> "DatasetState":
        """A state read back from its JSON and the last step's values."""
        data = json.loads(text)
        if data.pop("format", None) != STATE_FORMAT:
            raise InvalidSourceError("the data set's stored state has an unknown format")
        return cls(**data, last_values=last_values)

    def node_density(self, stamp: str, node_id: str) -> int | None:
        """Events near a node in a frame, or None when the data set has no such frame or node."""
        densities = self.densities.get(stamp)
        if densities is None or node_id not in self.node_ids:
            return None
        return densities[self.node_ids.index(node_id)]

    def ingest_options(self) -> IngestOptions:
        """The options of the first ingest, which a continuation keeps."""
        return IngestOptions(**self.options)

    def frame_graph(self, stamp: str, base: str = BASE_IRI) -> str:
        """The graph that holds a frame of the data set now."""
        return self.frame_graphs.get(stamp) or graph_iri("frame", self.dataset, stamp, base=base)

    def last_field(self) -> np.ndarray:
        """X at the data set's last step."""
        raw = zlib.decompress(base64.b64decode(self.last_values))
        return np.frombuffer(raw, dtype="<f8").copy()

    def waypoint_picks(self) -> list[WaypointPick]:
        """The data set's waypoints, in rank order."""
        return [WaypointPick(**p) for p in self.picks]


def grid_digest(data: HycomData) -> str:
    """A digest of the grid and its ocean mask (4 decimals: float32 noise is not a new grid)."""
    h = hashlib.sha256()
    for axis in (data.lat, data.lon):
        h.update(np.round(axis, 4).astype("<f8").tobytes())
    h.update(np.packbits(data.ocean).tobytes())
    h.update(str(data.ocean.shape).encode())
    return h.hexdigest()


def frame_digest(lines: list[str], end_lines: set[str]) -> str:
    """A digest of a frame graph's lines, leaving out those that say when the frame ends.

    A frame's end is only estimated until the next step arrives, so it must not make the same
    data look changed.
    """
    kept = sorted(set(lines) - end_lines)
    # One update of the joined text: the same digest as a line and a newline at a time.
    text = "\n".join(kept) + "\n" if kept else ""
    return hashlib.sha256(text.encode()).hexdigest()


def value_digest(values: np.ndarray) -> str:
    """A digest of one step's field of the event variable (float64, NaN where no ocean)."""
    return hashlib.sha256(np.ascontiguousarray(values, dtype="<f8").tobytes()).hexdigest()


def _packed(values: np.ndarray) -> str:
    """A field as float64, zlib, base64 text.

    Exact: float32 would shift the first new frame's differences off what one whole ingest
    computes.
    """
    return base64.b64encode(zlib.compress(values.astype("<f8").tobytes(), 6)).decode()


def state_from_products(
    products: IngestProducts,
    digests: dict[str, str],
    previous: DatasetState | None = None,
    value_digests: dict[str, str] | None = None,
    frame_graphs: dict[str, str] | None = None,
) -> DatasetState:
    """The state after writing products: a first ingest, or previous continued by them.

    frame_graphs: the graphs of the frames written that are not at their first name.
    """
    data = products.data
    value_digests = value_digests or {}
    frame_graphs = frame_graphs or {}
    stamps = [frame_stamp(t) for t in data.times]
    densities = {
        stamp: [int(x) for x in products.node_density[s]]
        for s, stamp in enumerate(stamps)
        if s >= products.first_written
    }
    last = event_steps(data, products.event_variable)[-1]
    if previous is not None:
        merged_stamps = sorted(set(previous.stamps) | set(stamps))
        return dataclasses.replace(
            previous,
            ted_delta=products.ted_delta,
            stamps=merged_stamps,
            digests={**previous.digests, **digests},
            value_digests={**previous.value_digests, **value_digests},
            frame_graphs=frame_graphs,
            densities={**previous.densities, **densities},
            last_values=_packed(last)
            if stamps[-1] >= previous.stamps[-1]
            else previous.last_values,
            last_time=max(previous.last_time, str(data.times[-1])),
        )
    return DatasetState(
        dataset=products.dataset,
        options=dataclasses.asdict(products.options),
        event_variable=products.event_variable,
        theta=products.events.theta,
        ted_delta=products.ted_delta if products.significant.size else None,
        grid=grid_digest(data),
        picks=[
            {name: _plain(getattr(p, name)) for name in _PICK_FIELDS}
            for p in products.clustering.waypoints
        ],
        node_ids=node_ids(products),
        stamps=stamps,
        digests=digests,
        densities=densities,
        value_digests=value_digests,
        frame_graphs=frame_graphs,
        last_values=_packed(last),
        last_time=str(data.times[-1]),
    )


def node_ids(products: IngestProducts) -> list[str]:
    """The local ids of the products' nodes (waypoint/r12c34), in node order."""
    nodes = products.nodes
    return [f"{k}/r{r}c{c}" for k, r, c in zip(nodes.kind, nodes.rows, nodes.cols, strict=True)]


def _plain(value):
    """numpy scalars as Python numbers, for JSON."""
    return value.item() if isinstance(value, np.generic) else value


def state_graph(dataset: str, base: str = BASE_IRI) -> str:
    """The IRI of a data set's state graph."""
    return graph_iri("state", dataset, base=base)


def state_lines(
    state: DatasetState, base: str = BASE_IRI, water: WaterMask | None = None
) -> list[str]:
    """The state graph: the state, the last step's values, the grid's water (where given) and
    the data set's frames.

    The frames, and the graph that holds each, are listed here, and the service lists and
    plans on a frame only through these links: they are written by the transaction that
    commits an ingest, so a frame graph loaded ahead of the commit (app.kg.staging), new or
    replacing one, stays out of sight until then.
    """
    subject = u(iri("dataset", state.dataset, base=base))
    return [
        f"{subject} <{WAITR.ingestState}> {string(state.to_json())} .",
        f"{subject} <{WAITR.lastStepValues}> {string(state.last_values)} .",
        *([f"{subject} <{WAITR.waterMask}> {string(water.to_text())} ."] if water else []),
        *frame_link_lines(state, base),
    ]


def frame_link_lines(state: DatasetState, base: str = BASE_IRI) -> list[str]:
    """The state graph's links from the data set to its frames and from each to its graph."""
    subject = u(iri("dataset", state.dataset, base=base))
    lines = []
    for t in state.stamps:
        frame = u(iri("frame", state.dataset, t, base=base))
        lines.append(f"{subject} <{WAITR.hasFrame}> {frame} .")
        lines.append(f"{frame} <{WAITR.frameGraph}> <{state.frame_graph(t, base)}> .")
    return lines


def link_committed_frames(store) -> int:
    """Give data sets ingested before their state linked frames and frame graphs those links;
    returns how many.

    Their state lists their frames, all committed: without the links the service would no
    longer list or plan on them. A frame graph that named itself loses that line, so that
    each frame has one link to its graph.
    """
    rows = store.select(
        f"SELECT ?g ?state WHERE {{ GRAPH ?g {{ ?d <{WAITR.ingestState}> ?state "
        f"FILTER NOT EXISTS {{ ?d <{WAITR.hasFrame}> ?f . ?f <{WAITR.frameGraph}> ?fg }} }} }}"
    )
    for row in rows:
        state = DatasetState.from_json(str(row["state"]), "")
        base = store.base_iri
        patches = [
            f"DELETE WHERE {{ GRAPH <{state.frame_graph(t, base)}> {{ "
            f"{u(iri('frame', state.dataset, t, base=base))} <{WAITR.frameGraph}> ?fg }} }}"
            for t in state.stamps
        ]
        # Appended lines already in the graph are not added twice (a graph is a set).
        store.replace_graphs(
            {}, append={str(row["g"]): frame_link_lines(state, base)}, patches=patches
        )
    return len(rows)


def read_state(store, dataset: str, *, with_values: bool = True) -> DatasetState | None:
    """The stored state of a data set, or None when it has none (not ingested yet).

    with_values=False leaves the last step's values out (readers of densities need not fetch
    a field of the whole grid).
    """
    graph = state_graph(dataset, base=store.base_iri)
    values = f"OPTIONAL {{ ?d <{WAITR.lastStepValues}> ?values }}" if with_values else ""
    rows = store.select(
        f"SELECT ?state ?values WHERE {{ GRAPH <{graph}> {{ ?d <{WAITR.ingestState}> ?state "
        f"{values} }} }}"
    )
    if not rows:
        return None
    return DatasetState.from_json(str(rows[0]["state"]), str(rows[0].get("values") or ""))


def read_water(store, dataset: str) -> WaterMask | None:
    """The data set's water mask, or None when its state has none (written before the mask
    was kept, and not continued since) or it is not ingested."""
    graph = state_graph(dataset, base=store.base_iri)
    rows = store.select(
        f"SELECT ?mask WHERE {{ GRAPH <{graph}> {{ ?d <{WAITR.waterMask}> ?mask }} }}"
    )
    if not rows:
        return None
    return WaterMask.from_text(str(rows[0]["mask"]))


@dataclass
class ContinuationPlan:
    """How a source continues a data set: what it is given and which of its steps it writes."""

    continuation: Continuation
    prior_stamp: str  # the data set's step just before the first written one
    appends: bool  # True: the source starts after the data set's last step


def plan_continuation(
    state: DatasetState, data: HycomData, event_variable: str
) -> ContinuationPlan:
    """Check a source against the data set it continues; InvalidSourceError when it cannot."""
    where = f"data set {state.dataset!r}"
    if event_variable != state.event_variable:
        raise InvalidSourceError(
            f"{where} uses the event variable {state.event_variable}, not {event_variable}"
        )
    if grid_digest(data) != state.grid:
        raise InvalidSourceError(
            f"{data.source}: its grid or land mask differs from that of {where}; ingest it as "
            "another data set, or replace the data set"
        )
    if state.theta is None or not state.picks:
        raise InvalidSourceError(
            f"{where} was ingested from a single time step, so it has no events and no waypoints "
            "to continue: ingest its steps together, or replace it"
        )
    stamps = [frame_stamp(t) for t in data.times]
    first = stamps[0]
    picks = [WaypointPick(**p) for p in state.picks]
    if first > state.stamps[-1]:
        previous = state.last_field().reshape(data.ocean.shape)
        prior = state.stamps[-1]
        appends = True
    elif first in state.stamps:
        # The source's first step is one of the data set's: it is the base of the differences,
        # so it must be the data set's own (its frame is not rewritten).
        stored = state.value_digests.get(first)
        if stored is not None and stored != value_digest(event_steps(data, event_variable)[0]):
            raise InvalidSourceError(
                f"{data.source}: its first step, {first}, differs from that of {where}; that "
                "step is only the base of the next frame's differences, so start the source one "
                "step earlier, or replace the data set"
            )
        previous = None
        prior = first
        appends = False
    else:
        raise InvalidSourceError(
            f"{data.source}: it starts at {first}, between two steps of {where}; a continuation "
            f"must start at one of its steps or after its last ({state.stamps[-1]})"
        )
    # Within the data set's span the steps must be the data set's own: a skipped or an extra
    # step would measure a frame against another base than the data set's neighbour.
    inside = [t for t in stamps if t <= state.stamps[-1]]
    known = [t for t in state.stamps if first <= t <= stamps[-1]]
    if inside != known:
        odd = sorted(set(inside) ^ set(known))
        raise InvalidSourceError(
            f"{data.source}: its steps differ from those of {where} where they overlap (at "
            f"{', '.join(odd[:3])}{'...' if len(odd) > 3 else ''}); give the data set's steps, "
            "or replace it"
        )
    if not appends and len(stamps) < 2:
        raise InvalidSourceError(
            f"{data.source}: its only step, {first}, is already in {where}: nothing to add"
        )
    prior_density = np.array(state.densities.get(prior, [0] * len(picks))[: len(picks)], dtype=int)
    continuation = Continuation(
        theta=state.theta,
        ted_delta=state.ted_delta,
        picks=picks,
        previous_values=previous,
        prior_density=prior_density,
    )
    return ContinuationPlan(continuation, prior, appends)
