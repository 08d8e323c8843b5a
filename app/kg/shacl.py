"""SHACL validation of WAITR graphs against ontology/shapes.ttl, with the ontology mixed in."""

from functools import lru_cache

import pyoxigraph as ox
import pyshacl
from pyshacl.helper.sparql_query_helper import SPARQLQueryHelper
from rdflib import Dataset, Graph
from rdflib.graph import ConjunctiveGraph

from app.kg.store import ONTOLOGY_DIR

ONTOLOGY_PATH = ONTOLOGY_DIR / "waitr.ttl"
SHAPES_PATH = ONTOLOGY_DIR / "shapes.ttl"


_check_sparql_text = SPARQLQueryHelper.check_invalid_sparql


@lru_cache(maxsize=1024)
def _sparql_text_allowed(text: str, has_value: bool, extravars: tuple[str, ...]) -> bool:
    """pyshacl's own check of a constraint's SPARQL text (raising if it is not allowed)."""
    return _check_sparql_text(SPARQLQueryHelper, text, True if has_value else None, extravars)


def _check_each_text_once(self, sparql_text, valuenode=None, extravars=None):
    """SPARQLQueryHelper.check_invalid_sparql, remembered per text."""
    return _sparql_text_allowed(sparql_text, valuenode is not None, tuple(extravars or ()))


# pyshacl checks a SPARQL constraint's text for forbidden forms again for every focus node,
# which is half the time of validating a frame graph; the answer depends on the text alone
# (the checks are the class's regular expressions), so each text is checked once.
SPARQLQueryHelper.check_invalid_sparql = _check_each_text_once


@lru_cache(maxsize=1)
def load_ontology() -> Graph:
    """The WAITR ontology (TBox) as parsed from ontology/waitr.ttl; callers must not modify it."""
    return Graph().parse(ONTOLOGY_PATH, format="turtle")


@lru_cache(maxsize=1)
def load_shapes() -> Graph:
    """The SHACL shapes as parsed from ontology/shapes.ttl; callers must not modify it."""
    return Graph().parse(SHAPES_PATH, format="turtle")


@lru_cache(maxsize=1)
def _ontology_ntriples() -> bytes:
    """The ontology as N-Triples, ready to load into a scratch store."""
    return load_ontology().serialize(format="nt", encoding="utf-8")


def validate_report(graph: Graph) -> tuple[bool, Graph, str]:
    """Validate one graph: (conforms, results graph, report text).

    The data and the ontology are copied into one in-memory Oxigraph store (so that
    sh:targetClass sees subclasses, as pyshacl's ont_graph would do) and no inference runs.
    pyshacl then evaluates the SPARQL-based constraints on Oxigraph, which is what makes
    validating a whole ingest affordable: rdflib's engine is 20-30 times slower here.
    A Dataset is validated as the union of its graphs; validate_each_graph checks its graphs
    one by one. Both are meaningful for traversal edges, whose IRI is the same in every frame:
    the shapes count an edge's conditions (one per frame graph) only where the data holds at
    most one frame of its data set, so a union of several frames is not refused for them.
    """
    if isinstance(graph, ConjunctiveGraph):  # a Dataset is one too
        graph = union_graph(graph)
    store = ox.Store()
    store.bulk_load(graph.serialize(format="nt", encoding="utf-8"), format=ox.RdfFormat.N_TRIPLES)
    store.bulk_load(_ontology_ntriples(), format=ox.RdfFormat.N_TRIPLES)
    conforms, results, text = pyshacl.validate(
        store,
        shacl_graph=load_shapes(),
        inference="none",
        inplace=True,  # the store is our own scratch copy
        abort_on_first=False,
        allow_warnings=False,
        meta_shacl=False,
        advanced=False,
    )
    return bool(conforms), results, str(text)


def validate(graph: Graph) -> tuple[bool, str]:
    """Validate one graph against the WAITR shapes: (conforms, human-readable report)."""
    conforms, _, text = validate_report(graph)
    return conforms, text


def validate_each_graph(dataset: Dataset) -> dict[str, tuple[bool, str]]:
    """Validate every non-empty graph of a dataset on its own, keyed by graph IRI."""
    reports = {}
    for context in dataset.graphs():
        if len(context) == 0:
            continue
        reports[str(context.identifier)] = validate(copy_graph(context))
    return reports


def union_graph(dataset: ConjunctiveGraph) -> Graph:
    """All triples of all graphs of a dataset in one plain Graph."""
    union = Graph()
    for s, p, o, _ in dataset.quads((None, None, None, None)):
        union.add((s, p, o))
    return union


def copy_graph(graph: Graph) -> Graph:
    """The triples of a graph (for instance one graph of a Dataset) as a standalone Graph."""
    copy = Graph()
    for triple in graph:
        copy.add(triple)
    return copy
