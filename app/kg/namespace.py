"""Vocabularies and IRI builders: a typo in a term is an AttributeError, never a new IRI."""

from rdflib import Namespace
from rdflib.namespace import DefinedNamespace
from rdflib.term import URIRef

BASE_IRI = "https://w3id.org/waitr/"
ONTOLOGY_IRI = BASE_IRI + "ont"
ONTOLOGY_VERSION = "0.1.0"

SOSA = Namespace("http://www.w3.org/ns/sosa/")
GEO = Namespace("http://www.opengis.net/ont/geosparql#")
TIME = Namespace("http://www.w3.org/2006/time#")
PROV = Namespace("http://www.w3.org/ns/prov#")
DCAT = Namespace("http://www.w3.org/ns/dcat#")
QUDT = Namespace("http://qudt.org/schema/qudt/")
UNIT = Namespace("http://qudt.org/vocab/unit/")
SKOS = Namespace("http://www.w3.org/2004/02/skos/core#")
SH = Namespace("http://www.w3.org/ns/shacl#")


class WAITR(DefinedNamespace):
    """The WAITR ontology (ontology/waitr.ttl); every term here is defined there."""

    _NS = Namespace(BASE_IRI + "ont#")
    _fail = True

    # Classes
    Dataset: URIRef
    TimeFrame: URIRef
    PersistentFeature: URIRef
    Node: URIRef
    Waypoint: URIRef
    BridgeNode: URIRef
    NodeState: URIRef
    PointOfInterest: URIRef
    Hazard: URIRef
    StrongCurrentHazard: URIRef
    Edge: URIRef
    TraversalEdge: URIRef
    TemporalEdge: URIRef
    Pathlet: URIRef
    AUV: URIRef
    Plan: URIRef
    PlanStep: URIRef
    Reservation: URIRef
    IngestRun: URIRef
    PlanningRun: URIRef
    HycomModel: URIRef
    ClusterMember: URIRef

    # Data sets and frames
    dataset: URIRef
    eventVariable: URIRef
    eventThreshold: URIRef
    ingestState: URIRef
    lastStepValues: URIRef
    waterMask: URIRef
    hasFrame: URIRef
    createsGraph: URIRef
    retiresGraph: URIRef
    ingestParameters: URIRef
    sha256: URIRef
    hazardSpeedThreshold: URIRef
    observationRadiusKm: URIRef
    sourceFile: URIRef
    frameIndex: URIRef
    frameGraph: URIRef
    startTime: URIRef
    endTime: URIRef
    durationS: URIRef
    inFrame: URIRef

    # Positions and features
    lat: URIRef
    lon: URIRef
    gridRow: URIRef
    gridCol: URIRef
    rank: URIRef
    prScore: URIRef
    wprScore: URIRef
    coveredEvents: URIRef

    # PREP cluster tours
    tourLengthKm: URIRef
    prepScore: URIRef
    memberOf: URIRef
    tourIndex: URIRef
    memberWeight: URIRef

    # Per-frame states, events, hazards
    stateOf: URIRef
    eventDensity: URIRef
    hazardSeverity: URIRef
    active: URIRef
    eventValue: URIRef
    severity: URIRef
    maxSpeedMps: URIRef
    cellCount: URIRef

    # Edges
    source: URIRef
    target: URIRef
    adjacentTo: URIRef
    distanceKm: URIRef
    hazardExposure: URIRef
    weight: URIRef
    travelTimeS: URIRef
    currentAlongMps: URIRef
    densityChange: URIRef
    dynamicallySignificant: URIRef

    # Agents, plans, reservations
    speedMps: URIRef
    planner: URIRef
    kgVersion: URIRef
    forAgent: URIRef
    hasStep: URIRef
    stepIndex: URIRef
    atNode: URIRef
    expectedEvents: URIRef
    score: URIRef
    forPlan: URIRef
    reservedBy: URIRef
    holdsNode: URIRef
    intervalStart: URIRef
    intervalEnd: URIRef
    status: URIRef

    # Ingest runs
    frameCount: URIRef
    eventCount: URIRef
    hazardCount: URIRef
    waypointCount: URIRef
    quadCount: URIRef


def iri(kind: str, *parts: str | int, base: str = BASE_IRI) -> str:
    """The instance IRI base/id/{kind}/{part}/...; parts must already be IRI-safe."""
    return base + "id/" + "/".join([kind, *(str(p) for p in parts)])


def graph_iri(*parts: str, base: str = BASE_IRI) -> str:
    """The named-graph IRI base/graph/{part}/..."""
    return base + "graph/" + "/".join(parts)
