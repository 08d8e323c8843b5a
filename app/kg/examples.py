"""Ready SPARQL queries for analysts, shown as tabs of the /sparql page.

Each query reads the graph the service writes (app/ingest/rdf.py, app/kg/graph.py) with the
union of all graphs as the default graph, the way the /sparql endpoint runs it; none names an
instance IRI, so they work whatever base IRI the service was configured with. They reach frames
through the data set's waitr:hasFrame and each frame's waitr:frameGraph, and read a frame
inside that graph, as the service does, so an ingest still loading its graphs (before its
commit, app/kg/staging.py), new frames or the next version of a frame, stays out of their
answers.
"""

from app.kg.namespace import GEO, PROV, WAITR

PREFIXES = f"""PREFIX waitr: <{WAITR._NS}>
PREFIX prov: <{PROV}>
PREFIX geo: <{GEO}>
PREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#>
PREFIX xsd: <http://www.w3.org/2001/XMLSchema#>
"""

FRAME_EVENTS = """\
# The events (points of interest) of one time frame, strongest first. An event is a change
# since the frame before, so frame 0 has none: change the index to look at another frame.
SELECT ?dataset ?start ?poi ?lat ?lon ?value
WHERE {
  ?ds waitr:hasFrame ?frame ;
      rdfs:label ?dataset .
  ?frame waitr:frameGraph ?frameGraph .
  GRAPH ?frameGraph {
    ?frame waitr:frameIndex 1 ;
           waitr:startTime ?start .
    ?poi a waitr:PointOfInterest ;
         waitr:inFrame ?frame ;
         waitr:lat ?lat ;
         waitr:lon ?lon ;
         waitr:eventValue ?value .
  }
}
ORDER BY DESC(?value)
LIMIT 100
"""

HAZARDS_NEAR_WAYPOINT = """\
# Strong-current hazards nearest to one waypoint (rank 1: change VALUES for another), in every
# frame, with their distance in km from the waypoint to the hazard's centroid. SPARQL 1.1 has
# neither trigonometry nor a square root, so cos(latitude) is a Taylor series and the root an
# alpha-max-plus-beta-min estimate refined by one Newton step: well under 1% off.
# A hazard covers cellCount grid cells around its centroid, so a large one reaches closer.
SELECT ?rank ?waypoint ?start ?hazard ?severity ?maxSpeedMps ?cellCount ?km ?withinRadius
WHERE {
  VALUES ?rank { 1 }
  ?waypoint a waitr:Waypoint ;
            waitr:rank ?rank ;
            waitr:dataset ?dataset ;
            waitr:lat ?wlat ;
            waitr:lon ?wlon .
  ?dataset waitr:observationRadiusKm ?radius .
  ?dataset waitr:hasFrame ?frame .
  ?frame waitr:frameGraph ?frameGraph .
  GRAPH ?frameGraph {
    ?frame waitr:startTime ?start .
    ?hazard a waitr:StrongCurrentHazard ;
            waitr:inFrame ?frame ;
            waitr:lat ?hlat ;
            waitr:lon ?hlon ;
            waitr:severity ?severity ;
            waitr:maxSpeedMps ?maxSpeedMps ;
            waitr:cellCount ?cellCount .
  }
  BIND(?wlat * 3.141592653589793 / 180 AS ?phi)
  BIND(1 - ?phi * ?phi / 2 + ?phi * ?phi * ?phi * ?phi / 24 AS ?cosLat)
  BIND(ABS(?hlat - ?wlat) * 111.195 AS ?dy)
  BIND(ABS(?hlon - ?wlon) * 111.195 * ?cosLat AS ?dx)
  BIND(IF(?dx > ?dy, ?dx, ?dy) AS ?longer)
  BIND(IF(?dx > ?dy, ?dy, ?dx) AS ?shorter)
  BIND(0.96 * ?longer + 0.398 * ?shorter AS ?guess)
  BIND(IF(?guess > 0, (?guess + (?dx * ?dx + ?dy * ?dy) / ?guess) / 2, 0.0) AS ?exact)
  BIND(ROUND(?exact * 10) / 10 AS ?km)
  BIND(?exact <= ?radius AS ?withinRadius)
}
ORDER BY ?km ?start
LIMIT 50
"""

AGENT_PLANS = """\
# One agent's plans, step by step, each with the reservation that holds its node for that
# frame (none when the plan was made with "reserve": false). The status is as last copied to
# the graph; the database is authoritative (GET /v1/reservations).
# DISTINCT because the agent is described again in the graph of every plan it is in.
SELECT DISTINCT ?plan ?planner ?created ?step ?time ?node ?expectedEvents ?reservation ?status
       ?until
WHERE {
  ?agent a waitr:AUV ;
         rdfs:label "auv-1" .
  ?plan a waitr:Plan ;
        waitr:planner ?planner ;
        prov:generatedAtTime ?created ;
        waitr:hasStep ?s .
  ?s waitr:forAgent ?agent ;
     waitr:stepIndex ?step ;
     waitr:inFrame/waitr:startTime ?time ;
     waitr:atNode ?node ;
     waitr:expectedEvents ?expectedEvents .
  OPTIONAL {
    ?reservation a waitr:Reservation ;
                 waitr:forPlan ?plan ;
                 waitr:reservedBy ?agent ;
                 waitr:holdsNode ?node ;
                 waitr:intervalStart ?time ;
                 waitr:intervalEnd ?until ;
                 waitr:status ?status .
  }
}
ORDER BY DESC(?created) ?plan ?step
"""

INGEST_RUNS = """\
# What each ingest run (a PROV-O activity) read and produced: its counts, and one row per
# named graph it generated with the number of triples that graph holds now.
SELECT ?run ?dataset ?started ?ended ?source ?frames ?events ?hazards ?waypoints ?quads ?graph
       ?triples
WHERE {
  ?run a waitr:IngestRun ;
       prov:startedAtTime ?started ;
       prov:endedAtTime ?ended ;
       prov:used/waitr:sourceFile ?source ;
       waitr:dataset/rdfs:label ?dataset ;
       waitr:frameCount ?frames ;
       waitr:eventCount ?events ;
       waitr:hazardCount ?hazards ;
       waitr:waypointCount ?waypoints ;
       waitr:quadCount ?quads ;
       prov:generated ?graph .
  OPTIONAL {
    { SELECT ?graph (COUNT(*) AS ?triples) WHERE { GRAPH ?graph { ?s ?p ?o } } GROUP BY ?graph }
  }
}
ORDER BY DESC(?started) ?graph
"""

TOP_WAYPOINTS = """\
# The waypoints in the order clustering picked them (rank 1 is the best), with their WPR and
# PR scores, PREP tour, and over all frames how often events were around them.
SELECT ?dataset ?rank ?waypoint ?lat ?lon ?wprScore ?prScore ?coveredEvents ?prepScore
       ?tourLengthKm ?activeFrames ?eventDensitySum
WHERE {
  ?waypoint a waitr:Waypoint ;
            waitr:rank ?rank ;
            waitr:dataset ?ds ;
            waitr:lat ?lat ;
            waitr:lon ?lon ;
            waitr:wprScore ?wprScore ;
            waitr:prScore ?prScore ;
            waitr:coveredEvents ?coveredEvents .
  ?ds rdfs:label ?dataset .
  FILTER EXISTS { ?ds waitr:hasFrame ?anyFrame }
  OPTIONAL { ?waypoint waitr:prepScore ?prepScore ; waitr:tourLengthKm ?tourLengthKm }
  OPTIONAL {
    SELECT ?waypoint (SUM(IF(?active, 1, 0)) AS ?activeFrames)
           (SUM(?density) AS ?eventDensitySum)
    WHERE {
      ?committed waitr:hasFrame ?frame .
      ?frame waitr:frameGraph ?frameGraph .
      GRAPH ?frameGraph {
        ?state waitr:stateOf ?waypoint ;
               waitr:active ?active ;
               waitr:eventDensity ?density .
      }
    }
    GROUP BY ?waypoint
  }
}
ORDER BY ?dataset ?rank
LIMIT 20
"""

TED_SIGNIFICANT = """\
# Waypoints the Temporal Event Dynamics (TED) predictor flags as dynamically significant:
# their event density changed by more than its threshold from one frame to the next. Listed
# under the later frame; add FILTER(?frameIndex = 2) to keep one frame.
SELECT ?frameIndex ?start ?waypoint ?rank ?lat ?lon ?densityBefore ?densityAfter ?change
WHERE {
  ?edge a waitr:TemporalEdge ;
        waitr:dynamicallySignificant true ;
        waitr:densityChange ?change ;
        waitr:source/waitr:eventDensity ?densityBefore ;
        waitr:target ?state .
  ?ds waitr:hasFrame ?frame .
  ?frame waitr:frameGraph ?frameGraph .
  GRAPH ?frameGraph {
    ?state waitr:stateOf ?waypoint ;
           waitr:inFrame ?frame ;
           waitr:eventDensity ?densityAfter .
    ?frame waitr:frameIndex ?frameIndex ;
           waitr:startTime ?start .
  }
  ?waypoint waitr:rank ?rank ;
            waitr:lat ?lat ;
            waitr:lon ?lon .
}
ORDER BY ?frameIndex DESC(ABS(?change))
"""

HAZARDOUS_EDGES = """\
# The traversal edges with the most hazard exposure in one frame (index 1), with the current
# along them and the travel time of a nominal AUV. An edge is one resource in every frame:
# its ends and length are in the static graph, its conditions in each frame's own graph.
SELECT ?start ?edge ?from ?to ?distanceKm ?hazardExposure ?currentAlongMps ?travelHours
WHERE {
  # The worst edges first, from the frame graph alone; then their ends from the static graph.
  {
    SELECT ?start ?edge ?hazardExposure ?currentAlongMps ?travelS
    WHERE {
      ?ds waitr:hasFrame ?frame .
      ?frame waitr:frameGraph ?frameGraph .
      GRAPH ?frameGraph {
        ?frame waitr:frameIndex 1 ;
               waitr:startTime ?start .
        ?edge waitr:hazardExposure ?hazardExposure ;
              waitr:currentAlongMps ?currentAlongMps .
        OPTIONAL { ?edge waitr:travelTimeS ?travelS }
      }
    }
    ORDER BY DESC(?hazardExposure)
    LIMIT 25
  }
  ?edge waitr:source ?from ;
        waitr:target ?to ;
        waitr:distanceKm ?distanceKm .
  BIND(ROUND(?travelS / 36) / 100 AS ?travelHours)
}
ORDER BY DESC(?hazardExposure)
"""

EXAMPLE_QUERIES: list[tuple[str, str]] = [
    (title, PREFIXES + "\n" + body)
    for title, body in (
        ("Events of a frame", FRAME_EVENTS),
        ("Hazards near a waypoint", HAZARDS_NEAR_WAYPOINT),
        ("An agent's plans and reservations", AGENT_PLANS),
        ("What ingest runs produced", INGEST_RUNS),
        ("Top waypoints", TOP_WAYPOINTS),
        ("TED significant waypoints", TED_SIGNIFICANT),
        ("Hazardous edges of a frame", HAZARDOUS_EDGES),
    )
]
