"""The GeoJSON collections of the feature endpoints, as plain dicts, and the checks they share.

Each collection is built by a plain function f(store, dataset, frame, ...) -> dict from one
SPARQL query (app.kg.queries), so that other interfaces (OGC API - Features) serve the same.
"""

import math
from datetime import datetime

import numpy as np

from app.errors import InvalidRequestError
from app.geo import coverage_matrix, unit_vectors
from app.kg import queries
from app.kg.namespace import WAITR, graph_iri, iri
from app.kg.pathlets import (
    FrameInfo,
    current_index,
    fetch_pathlet,
    list_datasets,
    list_frames,
    parse_time,
)
from app.kg.store import AnyStore
from app.kg.terms import iso
from app.planning.models import PlanOut

DEFAULT_LIMIT = 5000
MAX_LIMIT = 50_000
# A whole-Gulf data set has about 3,800 nodes and 14,500 edges: some 4 MB of GeoJSON.
MAX_PATHLET_NODES = 5000
ONT = str(WAITR._NS)


def waypoint_collection(store: AnyStore, dataset: str, frame: int | None) -> dict:
    """The FeatureCollection of a data set's waypoints, from one SPARQL query."""
    static = graph_iri("static", dataset, base=store.base_iri)
    dataset_iri = iri("dataset", dataset, base=store.base_iri)
    rows = store.select(queries.waypoint_features(static, dataset_iri, frame))
    features: dict[str, dict] = {}
    states: dict[str, dict] = {}
    start = None
    frame_found = False
    for row in rows:
        if "fg" in row:
            frame_found = True
            start = row.get("start", start)
            if "sw" in row:
                states[row["sw"]] = {
                    "event_density": row["density"],
                    "hazard_severity": row["severity"],
                    "active": row["active"],
                }
            continue
        feature = features.get(row["w"])
        if feature is None:
            feature = features[row["w"]] = _feature(row)
        if "index" in row:
            feature["properties"]["cluster"].append([row["mlon"], row["mlat"], row["mweight"]])
    if frame is not None and not frame_found:
        raise InvalidRequestError(
            f"data set {dataset!r} has no frame {frame}: {_frame_range(store, dataset)}",
            details={"field": "frame", "value": frame},
        )
    ordered = sorted(features.values(), key=lambda f: f["properties"]["rank"])
    if frame is not None:
        empty = {"event_density": None, "hazard_severity": None, "active": None}
        for feature in ordered:
            feature["properties"].update(states.get(feature["id"], empty))
    return {
        "type": "FeatureCollection",
        "dataset": dataset,
        "frame": frame,
        "time": start,
        "features": ordered,
    }


def _feature(row: dict) -> dict:
    """A waypoint row as a GeoJSON Feature with an empty tour."""
    return {
        "type": "Feature",
        "id": row["w"],
        "geometry": {"type": "Point", "coordinates": [row["lon"], row["lat"]]},
        "properties": {
            "iri": row["w"],
            "rank": row["rank"],
            "pr_score": row["pr"],
            "wpr_score": row["wpr"],
            "covered_events": row["covered"],
            "tour_length_km": row.get("tour"),
            "prep_score": row.get("prep"),
            "cluster": [],
        },
    }


def _frame_range(store: AnyStore, dataset: str) -> str:
    """Which frame indices a data set has, for an error message."""
    count = next((d["frames"] for d in list_datasets(store) if d["label"] == dataset), 0)
    return f"its frames are 0..{count - 1}" if count else "it has no frames"


def _box_polygon(south: float, west: float, north: float, east: float) -> dict:
    """A box as a GeoJSON Polygon, counter-clockwise (RFC 7946 right-hand rule)."""
    ring = [[west, south], [east, south], [east, north], [west, north], [west, south]]
    return {"type": "Polygon", "coordinates": [ring]}


def dataset_collection(store: AnyStore) -> dict:
    """The FeatureCollection of every data set with committed frames, from one SPARQL query."""
    features = []
    for row in store.select(queries.dataset_features()):
        geometry = None
        if row.get("south") is not None:
            geometry = _box_polygon(row["south"], row["west"], row["north"], row["east"])
        same_length = row["shortest"] == row["longest"]
        features.append(
            {
                "type": "Feature",
                "id": row["dataset"],
                "geometry": geometry,
                "properties": {
                    "name": row["label"],
                    "iri": row["dataset"],
                    "frames": row["frames"],
                    "start": row["first"],
                    "end": row["last"],
                    "hours_per_frame": row["shortest"] / 3600 if same_length else None,
                    "plannable": row["frames"] >= 2,
                    "waypoints": row.get("waypoints", 0),
                },
            }
        )
    return {"type": "FeatureCollection", "features": features}


def frame_collection(store: AnyStore, dataset: str, now: datetime | None = None) -> dict:
    """The FeatureCollection of a data set's frames with their counts, from one SPARQL query."""
    rows = store.select(queries.frame_features(iri("dataset", dataset, base=store.base_iri)))
    current = current_index((parse_time(r["end"]) for r in rows), now)
    features = [
        {
            "type": "Feature",
            "id": row["frame"],
            "geometry": None,
            "properties": {
                "index": row["index"],
                "iri": row["frame"],
                "graph": row["graph"],
                "start": row["start"],
                "end": row["end"],
                "events": row.get("events", 0),
                "hazards": row.get("hazards", 0),
                "current": i == current,
            },
        }
        for i, row in enumerate(rows)
    ]
    return {"type": "FeatureCollection", "dataset": dataset, "features": features}


def pick_frame(
    store: AnyStore, dataset: str, frame: int | None, now: datetime | None = None
) -> FrameInfo:
    """The frame of that index, or the current one; 422 naming the field if there is none."""
    frames = list_frames(store, dataset)
    if frame is None:
        if not frames:
            raise InvalidRequestError(f"data set {dataset!r} has no frames")
        return frames[current_index((f.end for f in frames), now)]
    if not 0 <= frame < len(frames):
        known = f"its frames are 0..{len(frames) - 1}" if frames else "it has no frames"
        raise InvalidRequestError(
            f"data set {dataset!r} has no frame {frame}: {known}",
            details={"field": "frame", "value": frame},
        )
    return frames[frame]


def _slice(dataset: str, info: FrameInfo, limit: int | None, matched: int, features: list) -> dict:
    """A collection of one frame's features, the first limit of the matched ones."""
    return {
        "type": "FeatureCollection",
        "dataset": dataset,
        "frame": info.index,
        "time": iso(info.start),
        "limit": limit,
        "matched": matched,
        "truncated": matched > len(features[:limit]),
        "features": features[:limit],
    }


def _check_limit(limit: int) -> int:
    """A limit within 1..MAX_LIMIT (the route checks it too; other callers may not)."""
    if not 1 <= limit <= MAX_LIMIT:
        raise InvalidRequestError(
            f"limit must be 1..{MAX_LIMIT}", details={"field": "limit", "value": limit}
        )
    return limit


# Up to this many matches the query returns all of them, unordered, and Python sorts and
# cuts: a SPARQL ORDER BY ... LIMIT doubles the query's time (measured on the demo's busiest
# frame, 18,455 events: 600 ms for all unordered, 1,350 ms for the first 5,000 ordered).
SORT_IN_PYTHON = 200_000


def _top(store: AnyStore, count_sparql: str, limit: int | None) -> tuple[int, int | None]:
    """(matched, the limit to put in the features query: None to fetch all and sort here)."""
    matched = store.select(count_sparql)[0]["n"]
    return matched, (limit if limit is not None and matched > SORT_IN_PYTHON else None)


def _descending(features: list[dict], key: str, limit: int | None) -> list[dict]:
    """The first limit features by a property, largest first (None last), then by id."""
    return sorted(
        features,
        key=lambda f: (f["properties"][key] is None, -(f["properties"][key] or 0), f["id"]),
    )[:limit]


def hazard_collection(
    store: AnyStore,
    dataset: str,
    frame: int | None,
    *,
    limit: int | None = DEFAULT_LIMIT,
    now: datetime | None = None,
) -> dict:
    """The FeatureCollection of one frame's hazards, worst first, the limit worst (None: all)."""
    info = pick_frame(store, dataset, frame, now)
    if limit is not None:
        _check_limit(limit)
    matched, top = _top(store, queries.hazard_count(info.graph), limit)
    features: dict[str, dict] = {}
    for row in store.select(queries.hazard_features(info.graph, top)):
        # setdefault: a hazard given a second class would come twice; the first row stands.
        kind = row.get("type", "")
        features.setdefault(
            row["h"],
            {
                "type": "Feature",
                "id": row["h"],
                "geometry": {"type": "Point", "coordinates": [row["lon"], row["lat"]]},
                "properties": {
                    "iri": row["h"],
                    "severity": row["severity"],
                    "kind": kind.removeprefix(ONT) or None,
                    "max_speed_mps": row.get("speed"),
                    "cell_count": row.get("cells"),
                    "wkt": row.get("wkt"),
                },
            },
        )
    ordered = _descending(list(features.values()), "severity", limit)
    return _slice(dataset, info, limit, matched, ordered)


def event_collection(
    store: AnyStore,
    dataset: str,
    frame: int | None,
    *,
    limit: int = DEFAULT_LIMIT,
    now: datetime | None = None,
) -> dict:
    """The FeatureCollection of one frame's events, largest first, the limit largest at most."""
    info = pick_frame(store, dataset, frame, now)
    matched, top = _top(store, queries.event_count(info.graph), _check_limit(limit))
    # Lexical rows: thousands of events, read without a Python object per term; features
    # are made only for the events that make the cut.
    rows = {}
    for poi, lat, lon, value in store.select_lexical(queries.event_features(info.graph, top)):
        rows.setdefault(poi, (None if value is None else float(value), lat, lon))
    ranked = sorted(rows.items(), key=lambda r: (r[1][0] is None, -(r[1][0] or 0), r[0]))
    features = [
        {
            "type": "Feature",
            "id": poi,
            "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]},
            "properties": {"iri": poi, "value": value},
        }
        for poi, (value, lat, lon) in ranked[:limit]
    ]
    return _slice(dataset, info, limit, matched, features)


def parse_bbox(text: str, *, antimeridian: bool = False) -> tuple[float, float, float, float]:
    """The bbox "minlon,minlat,maxlon,maxlat" as (south, west, north, east); 422 if bad.

    antimeridian: accept minlon > maxlon, a box crossing the antimeridian (then west > east).
    """
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    problem = None
    if len(parts) != 4 or len(values) != 4 or not all(math.isfinite(v) for v in values):
        problem = "bbox is four numbers: minlon,minlat,maxlon,maxlat"
    else:
        west, south, east, north = values
        if not (-180 <= west <= 180 and -180 <= east <= 180):
            problem = "bbox longitudes lie in -180..180"
        elif not (-90 <= south <= 90 and -90 <= north <= 90):
            problem = "bbox latitudes lie in -90..90"
        elif south > north:
            problem = "bbox is minlon,minlat,maxlon,maxlat: minlat at most maxlat"
        elif west > east and not antimeridian:
            problem = (
                "bbox minlon > maxlon would cross the antimeridian, which is not supported "
                "here: ask for each side of it separately"
            )
    if problem:
        raise InvalidRequestError(
            f"{problem} (got {text[:100]!r})", details={"field": "bbox", "value": text[:100]}
        )
    return (south, west, north, east)


def _travel_s(distance_km: float, speed_mps: float, along_mps: float) -> float | None:
    """Seconds to cover distance_km at speed_mps with along_mps of current behind (None: never)."""
    ground = speed_mps + along_mps
    return round(distance_km * 1000 / ground, 1) if ground > 0 else None


def pathlet_collection(
    store: AnyStore,
    dataset: str,
    frame: int | None,
    box: tuple[float, float, float, float],
    *,
    speed_mps: float = 1.0,
    max_nodes: int = MAX_PATHLET_NODES,
    now: datetime | None = None,
) -> dict:
    """The FeatureCollection of the pathlet of box (south, west, north, east) in one frame.

    The nodes and edges are what app.kg.pathlets.fetch_pathlet (the planner's one query) cuts
    out; events are counted around each node as the planner counts them. A box holding more
    than max_nodes nodes is refused before the pathlet is fetched.
    """
    info = pick_frame(store, dataset, frame, now)
    static = graph_iri("static", dataset, base=store.base_iri)
    count = store.select(queries.nodes_in_box(static, box))[0]["nodes"]
    if count > max_nodes:
        raise InvalidRequestError(
            f"the box holds {count} nodes, more than the {max_nodes} one pathlet may have: "
            f"narrow the bbox (to about {max_nodes / count:.0%} of its area)",
            details={"field": "bbox", "nodes": count, "max_nodes": max_nodes},
        )
    radius = next(d["radius"] for d in list_datasets(store) if d["label"] == dataset)
    pathlet = fetch_pathlet(store, dataset, [info], box, margin_km=radius)
    order = sorted(pathlet.nodes, key=lambda n: (pathlet.nodes[n][2] != "waypoint", n))
    latlon = np.array([pathlet.nodes[n][:2] for n in order], dtype=float).reshape(-1, 2)
    events = np.array(pathlet.events[info.graph], dtype=float).reshape(-1, 2)
    counts = coverage_matrix(unit_vectors(latlon), unit_vectors(events), radius).sum(axis=1)
    hazards = pathlet.hazards[info.graph]
    significant = pathlet.significant.get(info.graph, set())
    features = []
    for node, n_events in zip(order, np.asarray(counts).ravel().tolist(), strict=True):
        lat, lon, kind = pathlet.nodes[node]
        features.append(
            {
                "type": "Feature",
                "id": node,
                "geometry": {"type": "Point", "coordinates": [lon, lat]},
                "properties": {
                    "kind": kind,
                    "iri": node,
                    "events": int(n_events),
                    "active": n_events > 0,
                    "hazard_severity": hazards.get(node, 0.0),
                    "significant": node in significant,
                },
            }
        )
    for a, b, km, exposure, along in sorted(pathlet.edges[info.graph]):
        if a not in pathlet.nodes or b not in pathlet.nodes:
            # An end that is no typed Waypoint or BridgeNode: the planner skips it too.
            continue
        (alat, alon, _), (blat, blon, _) = pathlet.nodes[a], pathlet.nodes[b]
        features.append(
            {
                "type": "Feature",
                "id": f"{a} {b}",
                "geometry": {"type": "LineString", "coordinates": [[alon, alat], [blon, blat]]},
                "properties": {
                    "kind": "edge",
                    "from": a,
                    "to": b,
                    "distance_km": km,
                    "hazard_exposure": exposure,
                    "current_along_mps": along,
                    "travel_time_s": _travel_s(km, speed_mps, along),
                    "travel_time_back_s": _travel_s(km, speed_mps, -along),
                },
            }
        )
    south, west, north, east = box
    return {
        "type": "FeatureCollection",
        "dataset": dataset,
        "frame": info.index,
        "time": iso(info.start),
        "bbox": [west, south, east, north],
        "radius_km": radius,
        "speed_mps": speed_mps,
        "features": features,
    }


def plan_collection(plan: PlanOut) -> dict:
    """A plan as a FeatureCollection: per agent a LineString path, then a Point per step."""
    features = []
    for agent in plan.agents:
        held = [r for r in plan.reservations if r.agent_id == agent.agent_id]
        positions = [[s.lon, s.lat] for s in agent.steps]
        if len(positions) == 1:
            # A LineString needs two positions: a one-step path stays where it is.
            positions *= 2
        line = {"type": "LineString", "coordinates": positions} if positions else None
        features.append(
            {
                "type": "Feature",
                "id": f"{plan.id}/{agent.agent_id}",
                "geometry": line,
                "properties": {
                    "kind": "path",
                    "agent_id": agent.agent_id,
                    "speed_mps": agent.speed_mps,
                    "observation_radius_km": agent.observation_radius_km,
                    "expected_events": agent.expected_events,
                    "score": agent.score,
                },
            }
        )
        for step in agent.steps:
            # The reservation of a step holds its node over an interval from the step's time.
            hold = next(
                (r for r in held if r.waypoint == step.waypoint and r.start <= step.time < r.end),
                None,
            )
            features.append(
                {
                    "type": "Feature",
                    "id": f"{plan.id}/{agent.agent_id}/{step.frame}",
                    "geometry": {"type": "Point", "coordinates": [step.lon, step.lat]},
                    "properties": {
                        "kind": "step",
                        "agent_id": agent.agent_id,
                        "frame": step.frame,
                        "time": iso(step.time),
                        "waypoint": step.waypoint,
                        "node_kind": step.kind,
                        "expected_events": step.expected_events,
                        "hazard_exposure": step.hazard_exposure,
                        "distance_km": step.distance_km,
                        "significant": step.significant,
                        "reservation": hold.status if hold else None,
                        "reservation_id": hold.id if hold else None,
                    },
                }
            )
    return {
        "type": "FeatureCollection",
        "id": plan.id,
        "planner": plan.planner,
        "predictor": plan.predictor,
        "dataset": plan.dataset,
        "kg_version": plan.kg_version,
        "status": plan.status,
        "created_at": iso(plan.created_at),
        "start": iso(plan.start),
        "horizon": plan.horizon,
        "stale": plan.stale,
        "replaces": plan.replaces,
        "features": features,
    }
