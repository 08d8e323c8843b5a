"""SPARQL text of the service's own queries; only validated terms and numbers go in.

Every IRI goes in through safe_iri (pyoxigraph validates and serialises it) even when the
code built it: a data-set name that slipped past its check must fail here, not change the query.
"""

import math

from app.kg.namespace import WAITR
from app.kg.terms import safe_iri

PREFIXES = f"""PREFIX waitr: <{WAITR._NS}>
PREFIX xsd: <http://www.w3.org/2001/XMLSchema#>
PREFIX geo: <http://www.opengis.net/ont/geosparql#>
PREFIX prov: <http://www.w3.org/ns/prov#>
PREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#>
"""


def committed(dataset: str, frame: str = "?frame", graph: str = "?graph") -> str:
    """The pattern of a data set's committed frames and the graph of each: links in its state
    graph that an ingest's commit writes, so a frame graph loaded ahead of it (new, or the next
    version of a frame) is not read before then. dataset is SPARQL text (safe_iri)."""
    return f"GRAPH ?state {{ {dataset} waitr:hasFrame {frame} . {frame} waitr:frameGraph {graph} }}"


DATASETS = (
    PREFIXES
    + """SELECT ?dataset ?label ?variable ?threshold ?radius ?source
       (COUNT(DISTINCT ?frame) AS ?frames) (MIN(?start) AS ?first) (MAX(?start) AS ?last)
WHERE {
  ?dataset a waitr:Dataset ; rdfs:label ?label ; waitr:eventVariable ?variable ;
           waitr:observationRadiusKm ?radius ; waitr:sourceFile ?source .
  OPTIONAL { ?dataset waitr:eventThreshold ?threshold }
  # Only the frames an ingest has committed, in the graphs it linked (app.kg.staging).
  """
    + committed("?dataset")
    + """
  GRAPH ?graph { ?frame a waitr:TimeFrame ; waitr:startTime ?start }
}
GROUP BY ?dataset ?label ?variable ?threshold ?radius ?source
ORDER BY ?label"""
)


def frames(dataset_iri: str) -> str:
    """The frames of one data set in time order."""
    d = safe_iri(dataset_iri)
    return (
        PREFIXES
        + f"""SELECT ?frame ?index ?start ?end ?duration ?graph WHERE {{
  {committed(d)}
  GRAPH ?graph {{
    ?frame a waitr:TimeFrame ; waitr:dataset {d} ; waitr:frameIndex ?index ;
           waitr:startTime ?start ; waitr:endTime ?end ; waitr:durationS ?duration .
  }}
}} ORDER BY ?index"""
    )


def top_waypoints(static_graph: str, count: int) -> str:
    """The best-ranked waypoints of a data set's static graph."""
    return (
        PREFIXES
        + f"""SELECT ?rank ?lat ?lon WHERE {{ GRAPH {safe_iri(static_graph)} {{
  ?w a waitr:Waypoint ; waitr:rank ?rank ; waitr:lat ?lat ; waitr:lon ?lon .
}} }} ORDER BY ?rank LIMIT {int(count)}"""
    )


def waypoint_features(static_graph: str, dataset_iri: str, frame: int | None = None) -> str:
    """A data set's waypoints with their PREP tours, and their states in one frame if asked.

    Waypoint rows (?w bound) come once per cluster member, in rank then tour order (a
    waypoint without a tour comes once, ?index unbound). With a frame index, one more branch
    gives the frame (?fg, ?start) and, where it has them, each waypoint's state in it: no
    ?fg row at all means the data set has no such frame.
    """
    static, d = safe_iri(static_graph), safe_iri(dataset_iri)
    frame_branch = ""
    if frame is not None:
        frame_branch = f"""
  UNION {{
    {committed(d, graph="?fg")}
    GRAPH ?fg {{
      ?frame a waitr:TimeFrame ; waitr:dataset {d} ; waitr:frameIndex {int(frame)} ;
             waitr:startTime ?start .
    }}
    OPTIONAL {{
      GRAPH ?fg {{ ?s waitr:stateOf ?sw ; waitr:eventDensity ?density ;
                   waitr:hazardSeverity ?severity ; waitr:active ?active . }}
      GRAPH {static} {{ ?sw a waitr:Waypoint }}
    }}
  }}"""
    return (
        PREFIXES
        + f"""SELECT ?w ?rank ?lat ?lon ?pr ?wpr ?covered ?tour ?prep ?index ?mlat ?mlon ?mweight
       ?fg ?start ?sw ?density ?severity ?active
WHERE {{
  {{
    GRAPH {static} {{
      ?w a waitr:Waypoint ; waitr:rank ?rank ; waitr:lat ?lat ; waitr:lon ?lon ;
         waitr:prScore ?pr ; waitr:wprScore ?wpr ; waitr:coveredEvents ?covered .
      OPTIONAL {{ ?w waitr:tourLengthKm ?tour }}
      OPTIONAL {{ ?w waitr:prepScore ?prep }}
      OPTIONAL {{
        ?m waitr:memberOf ?w ; waitr:tourIndex ?index ; waitr:lat ?mlat ; waitr:lon ?mlon ;
           waitr:memberWeight ?mweight .
      }}
    }}
  }}{frame_branch}
}} ORDER BY ?rank ?index"""
    )


def node_extent(static_graph: str) -> str:
    """The box (south, west, north, east) around a data set's waypoints and bridge nodes."""
    return (
        PREFIXES
        + f"""SELECT (MIN(?y) AS ?south) (MIN(?x) AS ?west) (MAX(?y) AS ?north) (MAX(?x) AS ?east)
WHERE {{
  GRAPH {safe_iri(static_graph)} {{ ?a a ?t ; waitr:lat ?y ; waitr:lon ?x . }}
  FILTER(?t IN (waitr:Waypoint, waitr:BridgeNode))
}}"""
    )


def _box(lat: str, lon: str, box: tuple[float, float, float, float]) -> str:
    """A FILTER clause keeping (lat, lon) inside (south, west, north, east)."""
    south, west, north, east = (float(x) for x in box)
    if not all(math.isfinite(x) for x in (south, west, north, east)):
        # repr() of NaN or infinity is no SPARQL number: refuse rather than write it.
        raise ValueError(f"refusing a box with a non-finite bound: {box}")
    return (
        f"FILTER({lat} >= {south!r} && {lat} <= {north!r} && "
        f"{lon} >= {west!r} && {lon} <= {east!r})"
    )


def pathlet(
    static_graph: str,
    temporal_graph: str,
    frame_graphs: list[str],
    box: tuple[float, float, float, float],
    event_box: tuple[float, float, float, float],
) -> str:
    """One query for a pathlet: its nodes, and per frame its edges' conditions, hazards, events
    and the waypoints TED flags as dynamically significant.

    Rows are tagged by ?kind; ?g is the frame graph (the static graph for nodes).
    """
    graphs = " ".join(safe_iri(g) for g in frame_graphs)
    static, temporal = safe_iri(static_graph), safe_iri(temporal_graph)
    return (
        PREFIXES
        + f"""SELECT ?kind ?g ?a ?b ?x ?y ?z WHERE {{
  {{
    BIND("node" AS ?kind) BIND({static} AS ?g)
    GRAPH {static} {{ ?a a ?b ; waitr:lat ?y ; waitr:lon ?z . }}
    FILTER(?b IN (waitr:Waypoint, waitr:BridgeNode))
    {_box("?y", "?z", box)}
  }} UNION {{
    BIND("edge" AS ?kind)
    # The static part first: Oxigraph then looks each edge up in the frame graphs.
    {{ SELECT ?e ?a ?b ?x WHERE {{
      GRAPH {static} {{
        ?e waitr:source ?a ; waitr:target ?b ; waitr:distanceKm ?x .
        ?a waitr:lat ?alat ; waitr:lon ?alon . ?b waitr:lat ?blat ; waitr:lon ?blon .
      }}
      {_box("?alat", "?alon", box)}
      {_box("?blat", "?blon", box)}
    }} }}
    VALUES ?g {{ {graphs} }}
    GRAPH ?g {{ ?e waitr:currentAlongMps ?z ; waitr:hazardExposure ?y . }}
  }} UNION {{
    BIND("hazard" AS ?kind)
    VALUES ?g {{ {graphs} }}
    GRAPH ?g {{ ?s waitr:stateOf ?a ; waitr:hazardSeverity ?x . FILTER(?x > 0) }}
  }} UNION {{
    BIND("significant" AS ?kind)
    GRAPH {temporal} {{ ?t waitr:target ?s ; waitr:dynamicallySignificant true . }}
    VALUES ?g {{ {graphs} }}
    GRAPH ?g {{ ?s waitr:stateOf ?a . }}
  }} UNION {{
    BIND("event" AS ?kind)
    VALUES ?g {{ {graphs} }}
    GRAPH ?g {{ ?a a waitr:PointOfInterest ; waitr:lat ?y ; waitr:lon ?z . }}
    {_box("?y", "?z", event_box)}
  }}
}}"""
    )


def dataset_features() -> str:
    """Per data set with committed frames: frame span and durations, waypoints, node box."""
    # The box is south, west, north, east, unbound when the data set has no nodes.
    return (
        PREFIXES
        + """SELECT ?dataset ?label ?frames ?first ?last ?shortest ?longest ?waypoints
       ?south ?west ?north ?east
WHERE {
  { SELECT ?dataset ?label (COUNT(DISTINCT ?frame) AS ?frames) (MIN(?start) AS ?first)
           (MAX(?end) AS ?last) (MIN(?duration) AS ?shortest) (MAX(?duration) AS ?longest)
    WHERE {
      ?dataset a waitr:Dataset ; rdfs:label ?label .
      """
        + committed("?dataset")
        + """
      GRAPH ?graph {
        ?frame a waitr:TimeFrame ; waitr:startTime ?start ; waitr:endTime ?end ;
               waitr:durationS ?duration .
      }
    } GROUP BY ?dataset ?label }
  OPTIONAL { SELECT ?dataset (COUNT(DISTINCT ?w) AS ?waypoints) WHERE {
    ?w a waitr:Waypoint ; waitr:dataset ?dataset .
  } GROUP BY ?dataset }
  OPTIONAL { SELECT ?dataset (MIN(?y) AS ?south) (MIN(?x) AS ?west) (MAX(?y) AS ?north)
                    (MAX(?x) AS ?east) WHERE {
    VALUES ?type { waitr:Waypoint waitr:BridgeNode }
    ?n a ?type ; waitr:dataset ?dataset ; waitr:lat ?y ; waitr:lon ?x .
  } GROUP BY ?dataset }
} ORDER BY ?label"""
    )


def frame_features(dataset_iri: str) -> str:
    """The frames of one data set in time order, with their event and hazard counts."""
    d = safe_iri(dataset_iri)
    return (
        PREFIXES
        + f"""SELECT ?frame ?index ?start ?end ?duration ?graph ?events ?hazards WHERE {{
  {committed(d)}
  GRAPH ?graph {{
    ?frame a waitr:TimeFrame ; waitr:dataset {d} ; waitr:frameIndex ?index ;
           waitr:startTime ?start ; waitr:endTime ?end ; waitr:durationS ?duration .
  }}
  # Counted by type and severity alone (every POI and hazard has its place), ten times
  # faster than joining lat and lon too.
  OPTIONAL {{ SELECT ?graph (COUNT(?p) AS ?events) WHERE {{
    {committed(d, "?f")}
    GRAPH ?graph {{ ?p a waitr:PointOfInterest }}
  }} GROUP BY ?graph }}
  OPTIONAL {{ SELECT ?graph (COUNT(?h) AS ?hazards) WHERE {{
    {committed(d, "?f")}
    GRAPH ?graph {{ ?h waitr:severity ?severity }}
  }} GROUP BY ?graph }}
}} ORDER BY ?index"""
    )


def _top(order: str, limit: int | None) -> str:
    """ORDER BY ... LIMIT for the first limit rows, or nothing: all rows, in any order."""
    return "" if limit is None else f"ORDER BY {order} LIMIT {int(limit)}"


def hazard_features(frame_graph: str, limit: int | None = None) -> str:
    """The hazards of one frame graph: the limit worst (by severity), or all of them."""
    return (
        PREFIXES
        + f"""SELECT ?h ?type ?lat ?lon ?severity ?speed ?cells ?wkt WHERE {{
  GRAPH {safe_iri(frame_graph)} {{
    ?h waitr:severity ?severity ; waitr:lat ?lat ; waitr:lon ?lon .
    OPTIONAL {{ ?h a ?type }}
    OPTIONAL {{ ?h waitr:maxSpeedMps ?speed }}
    OPTIONAL {{ ?h waitr:cellCount ?cells }}
    OPTIONAL {{ ?h geo:hasGeometry/geo:asWKT ?wkt }}
  }}
}} {_top("DESC(?severity) ?h", limit)}"""
    )


def hazard_count(frame_graph: str) -> str:
    """How many hazards one frame graph holds (counted as frame_features counts them)."""
    return (
        PREFIXES
        + f"""SELECT (COUNT(?h) AS ?n) WHERE {{
  GRAPH {safe_iri(frame_graph)} {{ ?h waitr:severity ?severity }}
}}"""
    )


def event_features(frame_graph: str, limit: int | None = None) -> str:
    """The events (POIs) of one frame graph: the limit largest (by value), or all of them."""
    return (
        PREFIXES
        + f"""SELECT ?p ?lat ?lon ?value WHERE {{
  GRAPH {safe_iri(frame_graph)} {{
    ?p a waitr:PointOfInterest ; waitr:lat ?lat ; waitr:lon ?lon .
    OPTIONAL {{ ?p waitr:eventValue ?value }}
  }}
}} {_top("DESC(?value) ?p", limit)}"""
    )


def event_count(frame_graph: str) -> str:
    """How many events (POIs) one frame graph holds (counted as frame_features counts them)."""
    return (
        PREFIXES
        + f"""SELECT (COUNT(?p) AS ?n) WHERE {{
  GRAPH {safe_iri(frame_graph)} {{ ?p a waitr:PointOfInterest }}
}}"""
    )


def nodes_in_box(static_graph: str, box: tuple[float, float, float, float]) -> str:
    """How many waypoints and bridge nodes of a static graph lie in (south, west, north, east)."""
    return (
        PREFIXES
        + f"""SELECT (COUNT(?a) AS ?nodes) WHERE {{
  GRAPH {safe_iri(static_graph)} {{ ?a a ?b ; waitr:lat ?y ; waitr:lon ?z . }}
  FILTER(?b IN (waitr:Waypoint, waitr:BridgeNode))
  {_box("?y", "?z", box)}
}}"""
    )
