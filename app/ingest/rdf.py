"""The ingest's products as N-Triples, one text per named graph: a data set's static graph,
its frames, its temporal graph and state, and the provenance of the run (DESIGN.md IRIs)."""

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from app.ingest.clustering import WaypointPick
from app.ingest.fields import event_steps
from app.ingest.products import IngestProducts
from app.ingest.state import (
    DatasetState,
    frame_digest,
    state_from_products,
    state_graph,
    state_lines,
    value_digest,
)
from app.kg.graph import RDFS_LABEL, SOFTWARE_VERSION, A, W, frame_iri, nt_term
from app.kg.namespace import BASE_IRI, DCAT, GEO, PROV, SOSA, graph_iri, iri
from app.kg.terms import boolean, date_time, double, integer, string, u, wkt
from app.kg.terms import stamp as frame_stamp
from app.water import WaterMask

DCAT_DATASET = "<http://www.w3.org/ns/dcat#Dataset>"
TIME_INTERVAL = "<http://www.w3.org/2006/time#ProperInterval>"
OWL_VERSION_INFO = "<http://www.w3.org/2002/07/owl#versionInfo>"
# Grid coordinates carry float32 noise (25.440001); 4 decimals (11 m) is far below a cell.
COORD_DIGITS = 4


def node_local(kind: str, row: int, col: int) -> str:
    """The local part of a node IRI: waypoint/r12c34 or bridge/r12c34."""
    return f"{kind}/r{row}c{col}"


def node_iri(dataset: str, kind: str, row: int, col: int, base: str = BASE_IRI) -> str:
    """The IRI of a waypoint or bridge node of a data set."""
    return iri(kind, dataset, f"r{row}c{col}", base=base)


@dataclass
class SourceFile:
    """One local file an ingest read: its path, size in bytes and SHA-256."""

    path: str
    size: int
    sha256: str


@dataclass
class IngestRunInfo:
    """What the provenance record of one ingest run says."""

    run_id: str
    source: str
    started: datetime
    ended: datetime
    files: list[SourceFile] = field(default_factory=list)
    parameters: dict = field(default_factory=dict)


@dataclass
class DatasetWrite:
    """The graphs one ingest writes, the data set's state after it, and what it left alone."""

    graphs: dict[str, list[str]]
    state: DatasetState
    written: list[str]  # stamps of the frames written
    unchanged: list[str]  # stamps of frames already in the graph exactly as computed
    appended: dict[str, list[str]] = field(default_factory=dict)  # lines added to kept graphs


def products_to_graphs(products: IngestProducts, base: str = BASE_IRI) -> dict[str, list[str]]:
    """Every graph of a first ingest as N-Triples lines, keyed by graph IRI."""
    return dataset_graphs(products, base).graphs


def dataset_graphs(
    products: IngestProducts, base: str = BASE_IRI, previous: DatasetState | None = None
) -> DatasetWrite:
    """Every graph a first ingest (previous None) or a continuation writes, all in memory."""
    writer = DatasetWriter(products, base, previous)
    built = dict(writer.graphs())
    write = writer.finish()
    write.graphs = built | write.graphs
    return write


class DatasetWriter:
    """The graphs of a first ingest (previous None), or of a source continuing previous.

    graphs() builds the big ones one at a time, for a caller that writes each before the
    next is built: a first ingest's static graph, then every frame that is new or changed.
    finish() then gives the rest: the temporal graph and the state, which lists the frames.
    A continuation whose frames are all unchanged writes nothing.
    """

    def __init__(
        self,
        products: IngestProducts,
        base: str = BASE_IRI,
        previous: DatasetState | None = None,
        *,
        taken: set[str] = frozenset(),
        run_id: str = "",
    ) -> None:
        """taken: graphs in the store now; a frame whose first graph is one of them is written
        under a name of this run (run_id), which the commit then links to."""
        self.products = products
        self.base = base
        self.previous = previous
        self.taken = taken
        self.run_id = run_id
        self.frame_graphs = dict(previous.frame_graphs) if previous else {}
        self.stamps = [frame_stamp(t) for t in products.data.times]
        self.merged = sorted(set(self.stamps) | set(previous.stamps if previous else ()))
        self.node_iris = [
            node_iri(products.dataset, kind, r, c, base)
            for kind, r, c in zip(
                products.nodes.kind, products.nodes.rows, products.nodes.cols, strict=True
            )
        ]
        self.edges = edge_terms(products, base)
        self.digests: dict[str, str] = {}
        self.value_digests: dict[str, str] = {}
        self.written: list[str] = []
        self.unchanged: list[str] = []

    def graphs(self) -> Iterator[tuple[str, list[str]]]:
        """(graph IRI, N-Triples lines) of each big graph to write, built one at a time."""
        products, base, ds = self.products, self.base, self.products.dataset
        if self.previous is None:
            yield graph_iri("static", ds, base=base), _static_lines(products, self.node_iris, base)
        values = event_steps(products.data, products.event_variable)
        for s in range(products.first_written, len(self.stamps)):
            stamp = self.stamps[s]
            index = self.merged.index(stamp)
            lines = _frame_lines(products, s, stamp, self.node_iris, self.edges, base, index=index)
            first = graph_iri("frame", ds, stamp, base=base)
            # Frame graphs once named themselves: the digest still counts that line, so that
            # data ingested then compares equal to the same data now.
            self_link = f"{u(frame_iri(ds, stamp, base))} {W['frameGraph']} <{first}> ."
            ends = set(frame_end_lines(lines, ds, stamp, base))
            self.digests[stamp] = frame_digest([*lines, self_link], ends)
            self.value_digests[stamp] = value_digest(values[s])
            previous = self.previous
            if previous is not None and (
                previous.digests.get(stamp) == self.digests[stamp]
                and previous.value_digests.get(stamp) == self.value_digests[stamp]
            ):
                self.unchanged.append(stamp)
                continue
            self.written.append(stamp)
            graph = (
                first if first not in self.taken else f"{first}/{self.run_id.replace('-', '')[:12]}"
            )
            if graph == first:
                self.frame_graphs.pop(stamp, None)
            else:
                self.frame_graphs[stamp] = graph
            yield graph, lines

    def finish(self) -> DatasetWrite:
        """The temporal graph and the state, once graphs() has been run through."""
        products, base, previous = self.products, self.base, self.previous
        ds = products.dataset
        state = state_from_products(
            products, self.digests, previous, self.value_digests, self.frame_graphs
        )
        graphs, appended = {}, {}
        if self.written or previous is None:
            temporal = graph_iri("temporal", ds, base=base)
            only_new = previous is not None and not set(self.written) & set(previous.stamps)
            if only_new and state.ted_delta == previous.ted_delta:
                # Every edge already written stays as it is: add the ones the new frames
                # bring. Rebuilding the whole graph cost 0.2 s of a 2.3 s one-frame update
                # (48 frames).
                appended[temporal] = temporal_lines(state, base, since=previous.stamps[-1])
            else:
                graphs[temporal] = temporal_lines(state, base)
            data = products.data
            water = WaterMask(lat=data.lat, lon=data.lon, ocean=data.ocean)
            graphs[state_graph(ds, base=base)] = state_lines(state, base, water)
        return DatasetWrite(graphs, state, self.written, self.unchanged, appended)


def frame_end_lines(lines: list[str], dataset: str, stamp: str, base: str = BASE_IRI) -> list[str]:
    """The lines of a frame graph that say when the frame ends (its end time and duration)."""
    f = u(frame_iri(dataset, stamp, base))
    heads = (f"{f} {W['endTime']} ", f"{f} {W['durationS']} ")
    return [line for line in lines if line.startswith(heads)]


def _static_lines(products: IngestProducts, node_iris: list[str], base: str) -> list[str]:
    """The data set, its waypoints, bridge nodes and the traversal edges between them."""
    ds = products.dataset
    opts = products.options
    d = u(iri("dataset", ds, base=base))
    sensor = u(iri("sensor", "hycom", base=base))
    lines = [
        f"{d} {A} {W['Dataset']} .",
        f"{d} {A} {DCAT_DATASET} .",
        f"{d} {RDFS_LABEL} {string(ds)} .",
        f"{d} {W['eventVariable']} {string(products.event_variable)} .",
        f"{d} {W['hazardSpeedThreshold']} {double(opts.hazard_speed_mps)} .",
        f"{d} {W['observationRadiusKm']} {double(opts.radius_km)} .",
        f"{d} {W['sourceFile']} {string(products.data.source)} .",
        f"{sensor} {A} {W['HycomModel']} .",
        f"{sensor} {RDFS_LABEL} {string('HYCOM ocean model output')} .",
    ]
    if products.events.theta is not None:
        lines.append(f"{d} {W['eventThreshold']} {double(products.events.theta)} .")
    nodes = products.nodes
    for i, node in enumerate(node_iris):
        n = u(node)
        kind = nodes.kind[i]
        lines += [
            f"{n} {A} {W['Waypoint' if kind == 'waypoint' else 'BridgeNode']} .",
            f"{n} {W['dataset']} {d} .",
            f"{n} {W['lat']} {double(round(float(nodes.lat[i]), COORD_DIGITS))} .",
            f"{n} {W['lon']} {double(round(float(nodes.lon[i]), COORD_DIGITS))} .",
            f"{n} {W['gridRow']} {integer(nodes.rows[i])} .",
            f"{n} {W['gridCol']} {integer(nodes.cols[i])} .",
            f"{n} {nt_term(GEO.hasGeometry)} <{node}/geom> .",
            f"<{node}/geom> {A} {nt_term(GEO.Geometry)} .",
            f"<{node}/geom> {nt_term(GEO.asWKT)} "
            f"{wkt(f'POINT({nodes.lon[i]:.4f} {nodes.lat[i]:.4f})')} .",
        ]
    lines += _edge_topology_lines(products, node_iris, base)
    for pick, node in zip(nodes.picks, node_iris, strict=False):
        n = u(node)
        lines += [
            f"{n} {RDFS_LABEL} {string(f'Waypoint {pick.rank} of {ds}')} .",
            f"{n} {W['rank']} {integer(pick.rank)} .",
            f"{n} {W['prScore']} {double(pick.pr_score)} .",
            f"{n} {W['wprScore']} {double(pick.wpr_score)} .",
            f"{n} {W['coveredEvents']} {integer(pick.covered_events)} .",
        ]
        lines += _cluster_lines(pick, node)
    return lines


def _cluster_lines(pick: WaypointPick, node: str) -> list[str]:
    """A waypoint's PREP tour: its score, length and members {node}/member/{tour index}."""
    n = u(node)
    lines = [
        f"{n} {W['tourLengthKm']} {double(round(pick.tour_length_km, 4))} .",
        f"{n} {W['prepScore']} {double(round(pick.prep_score, 6))} .",
    ]
    for k, member in enumerate(pick.cluster):
        m = f"<{node}/member/{k}>"
        lines += [
            f"{m} {A} {W['ClusterMember']} .",
            f"{m} {W['memberOf']} {n} .",
            f"{m} {W['tourIndex']} {integer(k)} .",
            f"{m} {W['lat']} {double(round(member.lat, COORD_DIGITS))} .",
            f"{m} {W['lon']} {double(round(member.lon, COORD_DIGITS))} .",
            f"{m} {W['memberWeight']} {integer(member.weight)} .",
        ]
    return lines


def _frame_lines(
    products: IngestProducts,
    s: int,
    stamp: str,
    node_iris: list[str],
    edges: list[str],
    base: str,
    index: int,
) -> list[str]:
    """One time step: the frame, node states, POIs, hazards and traversal edges."""
    ds = products.dataset
    data = products.data
    f = u(frame_iri(ds, stamp, base))
    start = data.times[s]
    end = start + np.timedelta64(int(products.durations_s[s]), "s")
    lines = [
        f"{f} {A} {W['TimeFrame']} .",
        f"{f} {A} {TIME_INTERVAL} .",
        f"{f} {W['dataset']} {u(iri('dataset', ds, base=base))} .",
        f"{f} {W['frameIndex']} {integer(index)} .",
        f"{f} {W['startTime']} {date_time(start)} .",
        f"{f} {W['endTime']} {date_time(end)} .",
        f"{f} {W['durationS']} {double(products.durations_s[s])} .",
    ]
    nodes = products.nodes
    density = products.node_density[s]
    hazard = products.node_hazard[s]
    state_prefix = iri("state", ds, stamp, base=base)
    sensor = u(iri("sensor", "hycom", base=base))
    for i, node in enumerate(node_iris):
        # Bridge nodes get a state only when it says something (a hazard over them).
        if nodes.kind[i] == "bridge" and hazard[i] <= 0:
            continue
        st = f"<{state_prefix}/{node_local(nodes.kind[i], nodes.rows[i], nodes.cols[i])}>"
        lines += [
            f"{st} {A} {W['NodeState']} .",
            f"{st} {W['stateOf']} {u(node)} .",
            f"{st} {W['inFrame']} {f} .",
            f"{st} {W['eventDensity']} {integer(density[i])} .",
            f"{st} {W['hazardSeverity']} {double(hazard[i])} .",
            f"{st} {W['active']} {boolean(density[i] > 0)} .",
            f"{st} {nt_term(SOSA.madeBySensor)} {sensor} .",
        ]
    events = products.events.steps[s]
    poi_prefix = iri("poi", ds, stamp, base=base)
    for r, c, value in zip(events.rows, events.cols, events.values, strict=True):
        p = f"<{poi_prefix}/r{r}c{c}>"
        lines += [
            f"{p} {A} {W['PointOfInterest']} .",
            f"{p} {W['inFrame']} {f} .",
            f"{p} {W['lat']} {double(round(float(data.lat[r]), COORD_DIGITS))} .",
            f"{p} {W['lon']} {double(round(float(data.lon[c]), COORD_DIGITS))} .",
            f"{p} {W['eventValue']} {double(value)} .",
        ]
    hazard_prefix = iri("hazard", ds, stamp, base=base)
    for n, hz in enumerate(products.hazards[s]):
        h = f"{hazard_prefix}/{n}"
        lines += [
            f"<{h}> {A} {W['StrongCurrentHazard']} .",
            f"<{h}> {W['inFrame']} {f} .",
            f"<{h}> {W['lat']} {double(round(hz.lat, COORD_DIGITS))} .",
            f"<{h}> {W['lon']} {double(round(hz.lon, COORD_DIGITS))} .",
            f"<{h}> {W['severity']} {double(hz.severity)} .",
            f"<{h}> {W['maxSpeedMps']} {double(hz.max_speed_mps)} .",
            f"<{h}> {W['cellCount']} {integer(hz.cell_count)} .",
            f"<{h}> {nt_term(GEO.hasGeometry)} <{h}/geom> .",
            f"<{h}/geom> {A} {nt_term(GEO.Geometry)} .",
            f"<{h}/geom> {nt_term(GEO.asWKT)} {wkt(hz.wkt)} .",
        ]
    lines += _edge_condition_lines(products, s, edges)
    return lines


def _edge_id(products: IngestProducts, e: int, base: str) -> str:
    """The IRI of segment e: the same edge in every frame, whose graph holds its conditions."""
    nodes = products.nodes
    a, b = int(products.segments.a[e]), int(products.segments.b[e])
    ends = [f"{nodes.kind[i]}-r{nodes.rows[i]}c{nodes.cols[i]}" for i in (a, b)]
    return iri("edge", products.dataset, f"{ends[0]}--{ends[1]}", base=base)


def edge_terms(products: IngestProducts, base: str) -> list[str]:
    """The N-Triples terms of every segment's IRI, in segment order."""
    return [u(_edge_id(products, e, base)) for e in range(products.segments.a.size)]


def _edge_topology_lines(products: IngestProducts, node_iris: list[str], base: str) -> list[str]:
    """Traversal edges for the static graph: endpoints, length and the truthy adjacentTo."""
    seg = products.segments
    lines = []
    for e, edge in enumerate(edge_terms(products, base)):
        a, b = u(node_iris[int(seg.a[e])]), u(node_iris[int(seg.b[e])])
        lines += [
            f"{edge} {A} {W['TraversalEdge']} .",
            f"{edge} {W['source']} {a} .",
            f"{edge} {W['target']} {b} .",
            f"{edge} {W['distanceKm']} {double(round(float(seg.distance_km[e]), 4))} .",
            f"{a} {W['adjacentTo']} {b} .",
        ]
    return lines


def _edge_condition_lines(products: IngestProducts, s: int, edges: list[str]) -> list[str]:
    """What one time step's currents make of each edge (in that frame's graph)."""
    seg = products.segments
    nominal = products.options.nominal_speed_mps
    lines = []
    exposures = seg.hazard_exposure[s].tolist()
    currents = seg.current_along_mps[s].tolist()
    for edge, exposure, along, km in zip(
        edges, exposures, currents, seg.distance_km.tolist(), strict=True
    ):
        lines += [
            f"{edge} {W['hazardExposure']} {double(round(exposure, 6))} .",
            f"{edge} {W['currentAlongMps']} {double(round(along, 4))} .",
        ]
        # The nominal AUV's time source -> target; absent where it makes no headway.
        if nominal + along > 0:
            travel = km * 1000 / (nominal + along)
            lines.append(f"{edge} {W['travelTimeS']} {double(round(travel, 1))} .")
    return lines


def temporal_lines(
    state: DatasetState, base: str = BASE_IRI, since: str | None = None
) -> list[str]:
    """TED temporal edges between consecutive states of each waypoint, from a data set's state.

    The first step has no events by construction (nothing came before it), so edges start at
    the second. since: only the edges from that step on.
    """
    ds = state.dataset
    stamps = state.stamps
    delta = state.ted_delta
    lines = []
    for s in range(1, len(stamps) - 1):
        if since is not None and stamps[s] < since:
            continue
        before, after = state.densities[stamps[s]], state.densities[stamps[s + 1]]
        # The waypoints come first in the node order.
        n = len(state.picks)
        for pick, d0, d1 in zip(state.picks, before[:n], after[:n], strict=True):
            local = node_local("waypoint", pick["row"], pick["col"])
            t = u(iri("temporal", ds, stamps[s], local, base=base))
            change = d1 - d0
            lines += [
                f"{t} {A} {W['TemporalEdge']} .",
                f"{t} {W['source']} {u(iri('state', ds, stamps[s], local, base=base))} .",
                f"{t} {W['target']} {u(iri('state', ds, stamps[s + 1], local, base=base))} .",
                f"{t} {W['densityChange']} {integer(change)} .",
                f"{t} {W['dynamicallySignificant']} "
                f"{boolean(delta is not None and change > delta)} .",
            ]
    return lines


def ingest_run_lines(
    products: IngestProducts,
    run: IngestRunInfo,
    graph_names: list[str],
    counts: dict[str, int],
    base: str = BASE_IRI,
) -> list[str]:
    """The PROV-O record of one ingest run (for the shared prov graph)."""
    r = u(iri("ingest", run.run_id, base=base))
    source_hash = hashlib.sha256(run.source.encode()).hexdigest()[:16]
    src = u(iri("source", source_hash, base=base))
    software = u(iri("software", "waitr-kg", SOFTWARE_VERSION, base=base))
    lines = [
        f"{r} {A} {W['IngestRun']} .",
        f"{r} {A} {nt_term(PROV.Activity)} .",
        f"{r} {nt_term(PROV.startedAtTime)} {date_time(run.started)} .",
        f"{r} {nt_term(PROV.endedAtTime)} {date_time(run.ended)} .",
        f"{r} {nt_term(PROV.used)} {src} .",
        f"{r} {nt_term(PROV.wasAssociatedWith)} {software} .",
        f"{r} {W['dataset']} {u(iri('dataset', products.dataset, base=base))} .",
        f"{src} {A} {nt_term(PROV.Entity)} .",
        f"{src} {W['sourceFile']} {string(run.source)} .",
        f"{software} {A} {nt_term(PROV.SoftwareAgent)} .",
        f"{software} {RDFS_LABEL} {string('WAITR-KG')} .",
        f"{software} {OWL_VERSION_INFO} {string(SOFTWARE_VERSION)} .",
        f"{r} {W['ingestParameters']} {string(json.dumps(run.parameters, sort_keys=True))} .",
    ]
    for file in run.files:
        # A file is named by its content: the same bytes are the same entity wherever they lie.
        entity = u(iri("file", file.sha256, base=base))
        lines += [
            f"{src} {nt_term(PROV.hadMember)} {entity} .",
            f"{entity} {A} {nt_term(PROV.Entity)} .",
            f"{entity} {W['sourceFile']} {string(file.path)} .",
            f"{entity} {nt_term(DCAT.byteSize)} {integer(file.size)} .",
            f"{entity} {W['sha256']} {string(file.sha256)} .",
        ]
    for name, key in (
        ("frameCount", "frames"),
        ("eventCount", "events"),
        ("hazardCount", "hazards"),
        ("waypointCount", "waypoints"),
        ("quadCount", "quads"),
    ):
        lines.append(f"{r} {W[name]} {integer(counts[key])} .")
    for g in graph_names:
        lines += [f"{r} {nt_term(PROV.generated)} <{g}> .", f"<{g}> {A} {nt_term(PROV.Entity)} ."]
    return lines
