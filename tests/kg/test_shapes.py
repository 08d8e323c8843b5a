"""Hand-written instance data against ontology/shapes.ttl, through app.kg.shacl."""

import re
from pathlib import Path

import pyoxigraph as ox
import pyshacl
import pytest
from rdflib import Dataset, Graph, Literal, URIRef
from rdflib.namespace import RDF, RDFS, SH

from app.kg.namespace import WAITR
from app.kg.shacl import (
    copy_graph,
    load_ontology,
    load_shapes,
    union_graph,
    validate,
    validate_each_graph,
    validate_report,
)

DATA = Path(__file__).parent.parent / "data"
VALID_PATH = DATA / "instances_valid.trig"
INVALID_PATHS = sorted(
    p for p in (DATA / "instances_invalid").iterdir() if p.suffix in {".ttl", ".trig"}
)
EXPECT = re.compile(r"^# expect-path: (\S+)$", re.MULTILINE)
BASE = "https://w3id.org/waitr/"


def load(path: Path) -> Dataset:
    """A data file as a Dataset (a Turtle file becomes its default graph)."""
    data = Dataset()
    data.parse(path, format="trig" if path.suffix == ".trig" else "turtle")
    return data


def graphs_of(data: Dataset) -> dict[str, Graph]:
    """The non-empty graphs of a dataset as standalone graphs, keyed by graph IRI."""
    return {str(c.identifier): copy_graph(c) for c in data.graphs() if len(c)}


def violations(results: Graph) -> list[tuple[URIRef, set[URIRef]]]:
    """(focus node, paths it names) of every top-level sh:Violation in a results graph.

    A result found through sh:node names its own path and those of the nested results in its
    sh:detail (a bad WKT under geo:hasGeometry names both geo:hasGeometry and geo:asWKT).
    """
    found = []
    for result in results.objects(None, SH.result):
        assert results.value(result, SH.resultSeverity) == SH.Violation
        paths = {results.value(result, SH.resultPath)}
        for detail in results.transitive_objects(result, SH.detail):
            paths.add(results.value(detail, SH.resultPath))
        paths.discard(None)
        found.append((results.value(result, SH.focusNode), paths))
    return found


@pytest.fixture(scope="module")
def valid() -> Dataset:
    return load(VALID_PATH)


# ---- the valid data -------------------------------------------------------------------------


def test_valid_data_has_every_named_graph(valid):
    names = set(graphs_of(valid))
    assert {
        BASE + "graph/static",
        BASE + "graph/static/gulf",
        BASE + "graph/frame/gulf/20240101T0000Z",
        BASE + "graph/frame/gulf/20240102T0000Z",
        BASE + "graph/temporal/gulf",
        BASE + "graph/prov",
        BASE + "graph/plan/p-7d1e",
    } <= names


def test_valid_data_conforms_as_a_union(valid):
    conforms, text = validate(union_graph(valid))
    assert conforms, text


def test_valid_data_conforms_graph_by_graph(valid):
    reports = validate_each_graph(valid)
    assert len(reports) >= 7
    for name, (conforms, text) in reports.items():
        assert conforms, f"{name}:\n{text}"


def test_validate_takes_a_dataset_as_its_union(valid):
    conforms, text = validate(valid)
    assert conforms, text


def test_valid_data_has_an_instance_of_every_targeted_class(valid):
    union = union_graph(valid)
    union += load_ontology()
    for cls in set(load_shapes().objects(None, SH.targetClass)):
        instances = set(union.subjects(RDF.type, cls))
        for sub in union.transitive_subjects(RDFS.subClassOf, cls):
            instances |= set(union.subjects(RDF.type, sub))
        assert instances, f"no instance of {cls} in {VALID_PATH.name}"


def frame_graphs(data: Dataset) -> dict[str, Graph]:
    """The frame graphs of a dataset, keyed by graph IRI."""
    return {name: g for name, g in graphs_of(data).items() if "/graph/frame/" in name}


def test_valid_data_exercises_the_optional_travel_time(valid):
    conditions = [
        (name, edge, graph.value(edge, WAITR.travelTimeS))
        for name, graph in frame_graphs(valid).items()
        for edge in set(graph.subjects(WAITR.currentAlongMps, None))
    ]
    assert any(t is not None for *_, t in conditions)
    assert any(t is None for *_, t in conditions)


def test_valid_data_has_the_edge_layout_of_the_ingest(valid):
    """Edges once in the static graph, with adjacentTo; per frame only their conditions."""
    static = graphs_of(valid)[BASE + "graph/static/gulf"]
    edges = set(static.subjects(RDF.type, WAITR.TraversalEdge))
    assert len(edges) >= 2
    for edge in edges:
        source, target = static.value(edge, WAITR.source), static.value(edge, WAITR.target)
        assert (source, WAITR.adjacentTo, target) in static
        assert static.value(edge, WAITR.distanceKm) is not None
        assert static.value(edge, WAITR.currentAlongMps) is None
    frames = frame_graphs(valid)
    assert len(frames) >= 2
    for name, graph in frames.items():
        assert set(graph.subjects(WAITR.currentAlongMps, None)) == edges, name
        assert not set(graph.triples((None, WAITR.adjacentTo, None))), name
        for edge in edges:
            stated = set(graph.predicates(edge, None))
            assert stated <= {
                WAITR.hazardExposure,
                WAITR.currentAlongMps,
                WAITR.travelTimeS,
                WAITR.weight,
            }, name


def test_edge_conditions_are_counted_per_frame(valid):
    """The union of two frames holds two conditions per edge; one frame graph may hold one."""
    first, second = sorted(frame_graphs(valid).items())[:2]
    both = Graph()
    both += first[1]
    both += second[1]
    conforms, text = validate(both)
    assert conforms, text

    # Frame 1's edge conditions pasted into frame 0's graph, without frame 1 itself.
    pasted = copy_graph(first[1])
    for edge in set(second[1].subjects(WAITR.currentAlongMps, None)):
        for p, o in second[1].predicate_objects(edge):
            pasted.add((edge, p, o))
    conforms, results, text = validate_report(pasted)
    assert not conforms
    per_path = {path for _, paths in violations(results) for path in paths}
    assert per_path == {WAITR.currentAlongMps, WAITR.hazardExposure, WAITR.travelTimeS}, text


def test_edge_conditions_about_a_stamped_edge_iri_are_refused(valid):
    """The earlier layout put the frame stamp in the edge IRI; frame graphs must not."""
    frame, graph = sorted(frame_graphs(valid).items())[0]
    stamp = frame.rsplit("/", 1)[1]
    renamed = Graph()
    old_style = set()
    for s, p, o in graph:
        if p in {WAITR.currentAlongMps, WAITR.hazardExposure, WAITR.travelTimeS, WAITR.weight}:
            s = URIRef(str(s).replace("/id/edge/gulf/", f"/id/edge/gulf/{stamp}/"))
            old_style.add(s)
        renamed.add((s, p, o))
    conforms, results, text = validate_report(renamed)
    assert not conforms
    found = violations(results)
    assert {focus for focus, _ in found} == old_style, text
    assert all(paths == set() for _, paths in found), text  # the node's own IRI pattern


def test_valid_data_loads_in_oxigraph(valid):
    store = ox.Store()
    store.load(path=str(VALID_PATH), format=ox.RdfFormat.TRIG)
    assert len(store) == sum(len(g) for g in graphs_of(valid).values())


def test_validate_of_an_empty_graph_conforms():
    conforms, text = validate(Graph())
    assert conforms and "Conforms: True" in text


def test_report_names_focus_node_and_path(valid):
    broken = union_graph(valid)
    node = URIRef(BASE + "id/waypoint/gulf/r10c20")
    broken.remove((node, WAITR.rank, None))
    conforms, results, text = validate_report(broken)
    assert not conforms
    assert violations(results) == [(node, {WAITR.rank})]
    assert "rank" in text


# ---- the invalid data -----------------------------------------------------------------------


def test_there_are_invalid_examples():
    assert len(INVALID_PATHS) >= 20


@pytest.mark.parametrize("path", INVALID_PATHS, ids=lambda p: p.name)
def test_invalid_data_does_not_conform(path):
    headers = EXPECT.findall(path.read_text())
    assert len(headers) == 1, f"{path.name} needs one '# expect-path: prefix:name' line"
    data = load(path)
    expected = data.namespace_manager.expand_curie(headers[0])

    # Per graph and as a union, as the ingest validates; a defect may show in only one of them.
    candidates = [union_graph(data)]
    if path.suffix == ".trig":
        candidates += list(graphs_of(data).values())
    found = []
    for graph in candidates:
        conforms, results, text = validate_report(graph)
        assert conforms == (not violations(results)), text
        found += violations(results)

    assert found, f"{path.name} conforms"
    # The file holds one defect, so every violation is about the expected path.
    for focus, paths in found:
        assert expected in paths, f"{path.name}: {focus} broke {paths}, expected {expected}"


# ---- the Oxigraph-backed helper and plain pyshacl agree -------------------------------------


@pytest.mark.parametrize("path", [VALID_PATH, *INVALID_PATHS], ids=lambda p: p.name)
def test_helper_agrees_with_pyshacl_on_rdflib_with_ont_graph(path):
    """validate_report runs on Oxigraph; pyshacl's own rdflib route must give the same results."""
    union = union_graph(load(path))
    shapes_before = len(load_shapes())
    conforms, results, _ = validate_report(union)
    ref_conforms, ref_results, ref_text = pyshacl.validate(
        union, shacl_graph=load_shapes(), ont_graph=load_ontology(), inference="none"
    )
    assert conforms == ref_conforms, ref_text
    key = sorted((str(f), sorted(map(str, p))) for f, p in violations(results))
    ref_key = sorted((str(f), sorted(map(str, p))) for f, p in violations(ref_results))
    assert key == ref_key
    assert len(load_shapes()) == shapes_before


# ---- PREP cluster members -------------------------------------------------------------------

MEMBER = URIRef(BASE + "id/waypoint/gulf/r10c20/member/1")


@pytest.mark.parametrize(
    ("predicate", "value"),
    [
        (WAITR.tourIndex, Literal(0)),  # the IRI says 1
        (WAITR.memberOf, URIRef(BASE + "id/waypoint/gulf/r30c40")),  # not the IRI's waypoint
        (WAITR.memberWeight, Literal(0)),  # a member holds at least one event
        (WAITR.lat, Literal(91.0)),
    ],
    ids=["index-not-in-iri", "other-waypoint", "no-events", "latitude"],
)
def test_a_broken_cluster_member_is_refused(valid, predicate, value):
    broken = union_graph(valid)
    broken.set((MEMBER, predicate, value))
    conforms, results, text = validate_report(broken)
    assert not conforms
    assert violations(results) == [(MEMBER, {predicate})], text


def test_a_cluster_member_needs_its_tour_index():
    graph = union_graph(load(VALID_PATH))
    graph.remove((MEMBER, WAITR.tourIndex, None))
    conforms, results, text = validate_report(graph)
    assert not conforms
    assert violations(results) == [(MEMBER, {WAITR.tourIndex})], text
