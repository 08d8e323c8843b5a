"""Hand-written instance data against ontology/shapes.ttl, through app.kg.shacl."""

import re
from pathlib import Path

import pyoxigraph as ox
import pytest
from rdflib import Dataset, Graph, URIRef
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


def test_valid_data_exercises_the_optional_travel_time(valid):
    union = union_graph(valid)
    edges = set(union.subjects(RDF.type, WAITR.TraversalEdge))
    timed = {e for e in edges if union.value(e, WAITR.travelTimeS) is not None}
    assert timed and edges - timed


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
