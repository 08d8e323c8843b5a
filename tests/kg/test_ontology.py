"""ontology/waitr.ttl and ontology/shapes.ttl against each other and app.kg.namespace."""

import re

import owlrl
import pyoxigraph as ox
import pytest
import rdflib.namespace as rns
from rdflib import BNode, Dataset, Graph, Literal, URIRef
from rdflib.collection import Collection
from rdflib.namespace import DCTERMS, OWL, RDF, RDFS, SH, SKOS

from app.kg.namespace import (
    DCAT,
    GEO,
    ONTOLOGY_IRI,
    ONTOLOGY_VERSION,
    PROV,
    QUDT,
    SOSA,
    TIME,
    UNIT,
    WAITR,
)
from app.kg.shacl import ONTOLOGY_PATH, SHAPES_PATH, load_ontology, load_shapes
from tests.kg.test_shapes import VALID_PATH

ONT = URIRef(ONTOLOGY_IRI)
# Not XSD itself at module level: pytest's collection probes it and rdflib warns.
XSD = str(rns.XSD)
NS = str(WAITR._NS)
TERMS = sorted(WAITR.__annotations__)
CLASSES = [t for t in TERMS if t[0].isupper()]
PROPERTIES = [t for t in TERMS if t[0].islower()]
PROPERTY_TYPES = {OWL.ObjectProperty, OWL.DatatypeProperty, OWL.AnnotationProperty}


@pytest.fixture(scope="module")
def ont() -> Graph:
    return load_ontology()


@pytest.fixture(scope="module")
def shapes() -> Graph:
    return load_shapes()


def term(name: str) -> URIRef:
    return URIRef(NS + name)


def english(graph: Graph, subject: URIRef, predicate: URIRef) -> list[Literal]:
    objects = graph.objects(subject, predicate)
    return [o for o in objects if isinstance(o, Literal) and o.language == "en"]


def waitr_iris(graph: Graph) -> set[str]:
    found = set()
    for triple in graph:
        for node in triple:
            if isinstance(node, URIRef) and str(node).startswith(NS):
                found.add(str(node)[len(NS) :])
    return found


# ---- parsing and header ---------------------------------------------------------------------


@pytest.mark.parametrize("path", [ONTOLOGY_PATH, SHAPES_PATH], ids=lambda p: p.name)
def test_rdflib_and_oxigraph_parse_the_same_triples(path):
    rdflib_count = len(Graph().parse(path, format="turtle"))
    store = ox.Store()
    store.load(path=str(path), format=ox.RdfFormat.TURTLE)
    assert rdflib_count > 0
    assert len(store) == rdflib_count


def test_ontology_header(ont):
    assert (ONT, RDF.type, OWL.Ontology) in ont
    assert ont.value(ONT, OWL.versionIRI) == URIRef(f"{ONTOLOGY_IRI}/{ONTOLOGY_VERSION}")
    assert ont.value(ONT, OWL.versionInfo) == Literal(ONTOLOGY_VERSION)
    assert english(ont, ONT, DCTERMS.title)
    assert english(ont, ONT, DCTERMS.description)
    assert isinstance(ont.value(ONT, DCTERMS.license), URIRef)
    created = ont.value(ONT, DCTERMS.created)
    assert isinstance(created, Literal) and created.datatype == URIRef(XSD + "date")


def test_only_one_ontology_header(ont):
    assert set(ont.subjects(RDF.type, OWL.Ontology)) == {ONT}


# ---- the namespace and the ontology agree ---------------------------------------------------


@pytest.mark.parametrize("name", TERMS)
def test_every_namespace_term_is_defined(ont, name):
    iri = term(name)
    types = set(ont.objects(iri, RDF.type))
    if name in CLASSES:
        assert OWL.Class in types, f"waitr:{name} is not an owl:Class"
    else:
        assert types & {OWL.ObjectProperty, OWL.DatatypeProperty}, f"waitr:{name} has no type"
    assert len(english(ont, iri, RDFS.label)) == 1, f"waitr:{name} needs one English label"
    assert len(english(ont, iri, SKOS.definition)) == 1, f"waitr:{name} needs one definition"
    assert ont.value(iri, RDFS.isDefinedBy) == ONT


def test_ontology_defines_no_term_missing_from_namespace(ont):
    defined = {
        str(s)[len(NS) :] for s in ont.subjects() if isinstance(s, URIRef) and str(s).startswith(NS)
    }
    assert defined - set(TERMS) == set()


@pytest.mark.parametrize("path", [ONTOLOGY_PATH, SHAPES_PATH], ids=lambda p: p.name)
def test_no_undefined_waitr_term_is_used(path):
    graph = Graph().parse(path, format="turtle")
    assert waitr_iris(graph) - set(TERMS) == set()
    # SPARQL constraints and comments mention terms as text, which the graph does not see.
    in_text = set(re.findall(r"\bwaitr:([A-Za-z_][A-Za-z0-9_]*)", path.read_text()))
    assert in_text - set(TERMS) == set()


def test_terms_are_used_with_the_right_kind(ont):
    for name in PROPERTIES:
        assert (term(name), RDF.type, OWL.Class) not in ont
    for name in CLASSES:
        assert not set(ont.objects(term(name), RDF.type)) & PROPERTY_TYPES


# ---- axioms ---------------------------------------------------------------------------------

ALIGNMENTS = [
    ("Dataset", DCAT.Dataset),
    ("Dataset", PROV.Entity),
    ("TimeFrame", TIME.ProperInterval),
    ("PersistentFeature", GEO.Feature),
    ("Node", GEO.Feature),
    ("Waypoint", WAITR.Node),
    ("Waypoint", WAITR.PersistentFeature),
    ("BridgeNode", WAITR.Node),
    ("BridgeNode", WAITR.PersistentFeature),
    ("NodeState", SOSA.Observation),
    ("PointOfInterest", GEO.Feature),
    ("PointOfInterest", SOSA.FeatureOfInterest),
    ("Hazard", GEO.Feature),
    ("StrongCurrentHazard", WAITR.Hazard),
    ("TraversalEdge", WAITR.Edge),
    ("TemporalEdge", WAITR.Edge),
    ("AUV", SOSA.Platform),
    ("HycomModel", SOSA.Sensor),
    ("Plan", PROV.Entity),
    ("IngestRun", PROV.Activity),
    ("PlanningRun", PROV.Activity),
]


@pytest.mark.parametrize(("name", "parent"), ALIGNMENTS, ids=lambda x: str(x).split("/")[-1])
def test_class_alignment(ont, name, parent):
    assert (term(name), RDFS.subClassOf, parent) in ont


@pytest.mark.parametrize("name", PROPERTIES)
def test_property_has_domain(ont, name):
    assert ont.value(term(name), RDFS.domain) is not None


def test_datatype_properties_have_an_xsd_range(ont):
    datatype_properties = [
        n for n in PROPERTIES if (term(n), RDF.type, OWL.DatatypeProperty) in ont
    ]
    assert len(datatype_properties) >= 40
    for name in datatype_properties:
        rng = ont.value(term(name), RDFS.range)
        assert isinstance(rng, URIRef) and str(rng).startswith(XSD), name


def test_object_properties_have_a_range_unless_they_name_a_graph(ont):
    for name in PROPERTIES:
        if (term(name), RDF.type, OWL.ObjectProperty) in ont and name not in (
            "frameGraph",
            "createsGraph",
            "retiresGraph",
        ):
            assert ont.value(term(name), RDFS.range) is not None, name


@pytest.mark.parametrize(
    "name", ["lat", "lon", "inFrame", "dataset", "observationRadiusKm", "hazardExposure"]
)
def test_shared_property_has_union_domain(ont, name):
    domain = ont.value(term(name), RDFS.domain)
    assert isinstance(domain, BNode)
    members = list(Collection(ont, ont.value(domain, OWL.unionOf)))
    assert len(members) >= 2


def test_units_are_qudt_units(ont):
    units = list(ont.subject_objects(QUDT.unit))
    assert len(units) >= 20
    for prop, unit in units:
        assert str(unit).startswith(str(UNIT)), prop
        assert (prop, RDF.type, OWL.DatatypeProperty) in ont


def test_adjacent_to_is_explained_as_the_truthy_link(ont):
    definition = str(english(ont, WAITR.adjacentTo, SKOS.definition)[0])
    assert "truthy" in definition and "Wikidata" in definition and "traversal edge" in definition


def test_rdfs_inference_on_valid_data_breaks_no_disjointness(ont):
    """Domains and ranges must not give an instance two disjoint types."""
    data = Dataset()
    data.parse(VALID_PATH, format="trig")
    graph = Graph()
    for s, p, o, _ in data.quads((None, None, None, None)):
        graph.add((s, p, o))
    graph += ont
    owlrl.DeductiveClosure(owlrl.RDFS_Semantics).expand(graph)
    groups = []
    for axiom in ont.subjects(RDF.type, OWL.AllDisjointClasses):
        groups.append(list(Collection(ont, ont.value(axiom, OWL.members))))
    for a, b in ont.subject_objects(OWL.disjointWith):
        groups.append([a, b])
    assert groups
    for members in groups:
        for instance in set(graph.subjects(RDF.type, None)):
            types = set(graph.objects(instance, RDF.type))
            assert len(types & set(members)) <= 1, (instance, types & set(members))


# ---- shapes ---------------------------------------------------------------------------------


def test_shapes_target_classes_that_exist(ont, shapes):
    targets = list(shapes.subject_objects(SH.targetClass))
    assert len(targets) >= 15
    for shape, cls in targets:
        assert (cls, RDF.type, OWL.Class) in ont, f"{shape} targets undefined class {cls}"
        assert str(cls).startswith(NS)


def test_shapes_target_properties_that_exist(ont, shapes):
    for predicate in (SH.targetSubjectsOf, SH.targetObjectsOf):
        for shape, prop in shapes.subject_objects(predicate):
            known = set(ont.objects(prop, RDF.type)) & PROPERTY_TYPES or prop == GEO.hasGeometry
            assert known, f"{shape} targets unknown property {prop}"


def test_every_node_shape_is_targeted_or_referenced(shapes):
    targets = {SH.targetClass, SH.targetSubjectsOf, SH.targetObjectsOf, SH.targetNode}
    referenced = set(shapes.objects(None, SH.node))
    for shape in shapes.subjects(RDF.type, SH.NodeShape):
        targeted = any(shapes.value(shape, t) is not None for t in targets)
        assert targeted or shape in referenced, f"{shape} is never used"


def test_every_referenced_shape_is_defined(shapes):
    for ref in set(shapes.objects(None, SH.node)):
        assert (ref, RDF.type, SH.NodeShape) in shapes, ref
    for ref in set(shapes.objects(None, SH.property)):
        assert shapes.value(ref, SH.path) is not None, ref


def test_every_shape_is_labelled_and_has_a_message(shapes):
    for shape in shapes.subjects(RDF.type, SH.NodeShape):
        assert shapes.value(shape, RDFS.label) is not None, shape
        assert shapes.value(shape, SH.message) is not None, shape
    for prop in set(shapes.objects(None, SH.property)):
        assert shapes.value(prop, SH.message) is not None, prop
    for constraint in set(shapes.objects(None, SH.sparql)):
        assert shapes.value(constraint, SH.message) is not None, constraint
        assert shapes.value(constraint, SH.select) is not None, constraint


def test_shapes_declare_the_prefixes_their_sparql_uses(shapes):
    declared = {
        str(shapes.value(d, SH.prefix)): str(shapes.value(d, SH.namespace))
        for d in shapes.objects(None, SH.declare)
    }
    assert declared["waitr"] == NS
    for constraint in set(shapes.objects(None, SH.sparql)):
        query = str(shapes.value(constraint, SH.select))
        for prefix in set(re.findall(r"\b([a-z]+):[A-Za-z]", query)):
            assert prefix in declared, (constraint, prefix)
