"""GeoJSON feature endpoints: data sets, frames, waypoints, hazards, events, pathlets, plans.

Each collection is built by a plain function f(store, dataset, frame, ...) -> dict from one
SPARQL query (app.kg.queries), so that other interfaces (OGC API - Features) serve the same.
"""

import math
from datetime import datetime
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, FastAPI, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from pydantic.json_schema import models_json_schema

from app.api.deps import SettingsDep, StoreDep
from app.api.schemas import ErrorOut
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
    resolve_dataset,
)
from app.kg.store import AnyStore
from app.kg.terms import NAME_PATTERN, iso
from app.planning.models import MAX_SPEED_MPS, MIN_SPEED_MPS, PlanOut

GEOJSON = "application/geo+json"


class GeoJSONResponse(JSONResponse):
    """A JSON body served as GeoJSON (RFC 7946)."""

    media_type = GEOJSON


class PointGeometry(BaseModel):
    """A GeoJSON Point: [lon, lat] in WGS 84 degrees."""

    type: Literal["Point"] = "Point"
    coordinates: list[float] = Field(min_length=2, max_length=2, description="[lon, lat]")


class WaypointProperties(BaseModel):
    """What the graph says about one waypoint and its PREP tour (and its state in a frame)."""

    iri: str
    rank: int = Field(description="pick order of the PR/WPR clustering, 1 the best")
    pr_score: float
    wpr_score: float
    covered_events: int = Field(description="events it covered when picked (all its cluster)")
    tour_length_km: float | None = Field(
        description="waypoint -> first member -> ... -> last member (null: ingested without tours)"
    )
    prep_score: float | None = Field(
        description="sum of the members' weights - lambda * tour_length_km"
    )
    cluster: list[tuple[float, float, int]] = Field(
        description="the PREP tour: [lon, lat, weight] per member cell in visiting order; "
        "weight = events in that cell; at most the heaviest 50 cells by default"
    )
    event_density: int | None = Field(None, description="with ?frame=: events within the radius")
    hazard_severity: float | None = Field(None, description="with ?frame=: in [0, 1]")
    active: bool | None = Field(None, description="with ?frame=: at least one event in range")


class WaypointFeature(BaseModel):
    """One waypoint as a GeoJSON Feature; its id is its IRI."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PointGeometry
    properties: WaypointProperties


class WaypointCollection(BaseModel):
    """The waypoints of one data set in rank order."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    dataset: str
    frame: int | None = Field(None, description="the frame index asked for, if any")
    time: datetime | None = Field(None, description="the start of that frame")
    features: list[WaypointFeature]


def json_error(description: str) -> dict:
    """An error's OpenAPI entry: ErrorOut as application/json (not the route's GeoJSON type).

    With "model" FastAPI would file the schema under the route's media type; the error
    handlers answer in JSON. ErrorOut itself is in the components through the plans routes.
    """
    ref = {"$ref": f"#/components/schemas/{ErrorOut.__name__}"}
    return {"description": description, "content": {"application/json": {"schema": ref}}}


ERRORS = {
    404: json_error("no data set of that name"),
    409: json_error("no data set has been ingested yet"),
    422: json_error("invalid data set name or frame (the field is named), or no such frame"),
}

router = APIRouter(prefix="/v1", tags=["features"], responses=ERRORS)
DatasetQuery = Annotated[
    str | None,
    Query(
        max_length=64,
        # Shown in the schema; check_name refuses a misfit as invalid_request, naming it.
        json_schema_extra={"pattern": NAME_PATTERN},
        description="a data-set name (default: the latest plannable data set)",
    ),
]


@router.get(
    "/waypoints",
    response_model=WaypointCollection,
    response_class=GeoJSONResponse,
    responses={200: {"description": "the waypoints as a GeoJSON FeatureCollection"}},
)
def list_waypoints(
    store: StoreDep,
    dataset: DatasetQuery = None,
    frame: Annotated[
        int | None, Query(ge=0, description="frame index: add that frame's node states")
    ] = None,
) -> GeoJSONResponse:
    """The waypoints of a data set with their PREP cluster tours, as GeoJSON."""
    name = resolve_dataset(store, dataset)
    return GeoJSONResponse(waypoint_collection(store, name, frame))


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


# ---------------------------------------------------------------------------------------------
# Data sets, frames, hazards, events, pathlets
# ---------------------------------------------------------------------------------------------

DEFAULT_LIMIT = 5000
MAX_LIMIT = 50_000
# A whole-Gulf data set has about 3,800 nodes and 14,500 edges: some 4 MB of GeoJSON.
MAX_PATHLET_NODES = 5000
ONT = str(WAITR._NS)

FrameQuery = Annotated[
    int | None,
    Query(ge=0, description="frame index, 0-based (default: the current frame, see /v1/frames)"),
]
LimitQuery = Annotated[
    int, Query(ge=1, le=MAX_LIMIT, description=f"at most this many features (max {MAX_LIMIT})")
]


class PolygonGeometry(BaseModel):
    """A GeoJSON Polygon: rings of [lon, lat] positions, the first and last the same."""

    type: Literal["Polygon"] = "Polygon"
    coordinates: list[list[list[float]]]


class LineStringGeometry(BaseModel):
    """A GeoJSON LineString: two or more [lon, lat] positions."""

    type: Literal["LineString"] = "LineString"
    coordinates: list[list[float]] = Field(min_length=2)


class DatasetProperties(BaseModel):
    """What the graph says about one data set."""

    name: str
    iri: str
    frames: int
    start: datetime = Field(description="the start of its first frame")
    end: datetime = Field(description="the end of its last frame")
    hours_per_frame: float | None = Field(description="null when its frames differ in length")
    plannable: bool = Field(description="two frames or more: a plan has a frame to move into")
    waypoints: int


class DatasetFeature(BaseModel):
    """A data set as a Feature: the box around its nodes (null if it has none)."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PolygonGeometry | None
    properties: DatasetProperties


class DatasetCollection(BaseModel):
    """Every data set with committed frames, by name."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    features: list[DatasetFeature]


class FrameProperties(BaseModel):
    """One time frame: its interval and what happens in it."""

    index: int
    iri: str
    graph: str = Field(description="the named graph of the frame's states, events and hazards")
    start: datetime
    end: datetime
    events: int
    hazards: int
    current: bool = Field(
        description="the frame a plan made now starts in: the earliest not yet over, else the first"
    )


class FrameFeature(BaseModel):
    """A frame as a Feature without geometry (a time slice of the whole data set)."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: None = None
    properties: FrameProperties


class FrameCollection(BaseModel):
    """The frames of one data set in time order."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    dataset: str
    features: list[FrameFeature]


class HazardProperties(BaseModel):
    """One hazard of one frame (a connected region of strong current)."""

    iri: str
    severity: float = Field(description="0 (harmless) to 1 (worst): its worst cell's")
    kind: str | None = Field(description="its class, such as StrongCurrentHazard")
    max_speed_mps: float | None = Field(description="the fastest current in it")
    cell_count: int | None = Field(description="model grid cells in it")
    wkt: str | None = Field(
        description="its outline, the union of its cells, as WKT (POLYGON or MULTIPOLYGON)"
    )


class HazardFeature(BaseModel):
    """A hazard as a Point at its centroid; its id is its IRI."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PointGeometry
    properties: HazardProperties


class FrameSlice(BaseModel):
    """The members of a collection of one frame's features."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    dataset: str
    frame: int
    time: datetime = Field(description="the start of the frame")
    limit: int
    matched: int = Field(description="how many the frame holds")
    truncated: bool = Field(description="more matched than limit: these are the first limit")


class HazardCollection(FrameSlice):
    """The hazards of one frame, worst first."""

    features: list[HazardFeature]


class EventProperties(BaseModel):
    """One event: a point of interest (a grid cell) whose event fires in the frame."""

    iri: str
    value: float | None = Field(
        description="the change of the data set's event variable at the cell over the frame"
    )


class EventFeature(BaseModel):
    """An event as a Point at its cell's centre; its id is its IRI."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PointGeometry
    properties: EventProperties


class EventCollection(FrameSlice):
    """The events of one frame, largest value first."""

    features: list[EventFeature]


class PathletNodeProperties(BaseModel):
    """A node of a pathlet and its condition in the frame, as the planner sees it."""

    kind: Literal["waypoint", "bridge"]
    iri: str
    events: int = Field(description="events of the frame within the observation radius")
    active: bool = Field(description="at least one event within the observation radius")
    hazard_severity: float = Field(description="0 to 1, at the node in the frame")
    significant: bool = Field(description="TED flags the node as dynamically significant")


class PathletNodeFeature(BaseModel):
    """A node as a Point; its id is its IRI."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PointGeometry
    properties: PathletNodeProperties


class PathletEdgeProperties(BaseModel):
    """A traversal edge and its conditions in the frame (the planner uses it both ways)."""

    kind: Literal["edge"] = "edge"
    from_: str = Field(alias="from")
    to: str
    distance_km: float
    hazard_exposure: float
    current_along_mps: float = Field(description="the current's component from -> to")
    travel_time_s: float | None = Field(
        description="from -> to at speed_mps (null: no headway against the current)"
    )
    travel_time_back_s: float | None = Field(description="to -> from at speed_mps")


class PathletEdgeFeature(BaseModel):
    """An edge as a LineString from -> to; its id is "{from} {to}"."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: LineStringGeometry
    properties: PathletEdgeProperties


class PathletCollection(BaseModel):
    """The pathlet the planner's query cuts out of the graph for a box, in one frame."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    dataset: str
    frame: int
    time: datetime
    bbox: list[float] = Field(description="the box asked for: [minlon, minlat, maxlon, maxlat]")
    radius_km: float = Field(description="the data set's observation radius (for events)")
    speed_mps: float = Field(description="the speed of the travel times")
    features: list[PathletNodeFeature | PathletEdgeFeature] = Field(
        description="the nodes (waypoints first), then the edges"
    )


def _collection_route(path: str, model: type[BaseModel], description: str, **extra) -> dict:
    """The route arguments of a GeoJSON collection."""
    return {
        "path": path,
        "response_model": model,
        "response_class": GeoJSONResponse,
        "responses": {200: {"description": description}, **extra},
    }


@router.get(**_collection_route("/datasets", DatasetCollection, "the data sets"))
def get_datasets(store: StoreDep) -> GeoJSONResponse:
    """Every data set as a Feature: the box around its nodes, its frames' span and counts."""
    return GeoJSONResponse(dataset_collection(store))


@router.get(**_collection_route("/frames", FrameCollection, "the frames of the data set"))
def get_frames(store: StoreDep, dataset: DatasetQuery = None) -> GeoJSONResponse:
    """The frames of a data set with their event and hazard counts, and which is current."""
    return GeoJSONResponse(frame_collection(store, resolve_dataset(store, dataset)))


@router.get(**_collection_route("/hazards", HazardCollection, "the hazards of the frame"))
def get_hazards(
    store: StoreDep,
    dataset: DatasetQuery = None,
    frame: FrameQuery = None,
    limit: LimitQuery = DEFAULT_LIMIT,
) -> GeoJSONResponse:
    """The hazards of one frame, worst first, as Points at their centroids."""
    name = resolve_dataset(store, dataset)
    return GeoJSONResponse(hazard_collection(store, name, frame, limit=limit))


@router.get(**_collection_route("/events", EventCollection, "the events of the frame"))
def get_events(
    store: StoreDep,
    dataset: DatasetQuery = None,
    frame: FrameQuery = None,
    limit: LimitQuery = DEFAULT_LIMIT,
) -> GeoJSONResponse:
    """The events (POIs) of one frame, largest first, as Points at their cells' centres."""
    name = resolve_dataset(store, dataset)
    return GeoJSONResponse(event_collection(store, name, frame, limit=limit))


@router.get(**_collection_route("/pathlet", PathletCollection, "the pathlet of the box"))
def get_pathlet(
    store: StoreDep,
    settings: SettingsDep,
    bbox: Annotated[
        str,
        Query(
            max_length=200,
            description="minlon,minlat,maxlon,maxlat in WGS 84 degrees",
            examples=["-88,24,-86,26"],
        ),
    ],
    dataset: DatasetQuery = None,
    frame: FrameQuery = None,
    speed_mps: Annotated[
        float | None,
        Query(
            ge=MIN_SPEED_MPS,
            le=MAX_SPEED_MPS,
            description="the speed of the travel times (default: the nominal)",
        ),
    ] = None,
) -> GeoJSONResponse:
    """The nodes and edges the planner's SPARQL query cuts out of the graph for a box."""
    box = parse_bbox(bbox)
    name = resolve_dataset(store, dataset)
    speed = speed_mps or settings.nominal_speed_mps
    return GeoJSONResponse(pathlet_collection(store, name, frame, box, speed_mps=speed))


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


# ---------------------------------------------------------------------------------------------
# Plans as GeoJSON (Accept: application/geo+json on the /v1/plans routes)
# ---------------------------------------------------------------------------------------------


class PlanPathProperties(BaseModel):
    """One agent's route through its steps."""

    kind: Literal["path"] = "path"
    agent_id: str
    speed_mps: float
    observation_radius_km: float
    expected_events: float
    score: float


class PlanPathFeature(BaseModel):
    """An agent's route as a LineString (null: it has no steps); id "{plan_id}/{agent_id}"."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: LineStringGeometry | None
    properties: PlanPathProperties


class PlanStepProperties(BaseModel):
    """Where one agent is in one frame of the plan."""

    kind: Literal["step"] = "step"
    agent_id: str
    frame: int
    time: datetime
    waypoint: str
    node_kind: str = Field(description="waypoint or bridge")
    expected_events: float
    hazard_exposure: float
    distance_km: float
    significant: bool
    reservation: str | None = Field(description="held, released or expired; null: none")
    reservation_id: str | None


class PlanStepFeature(BaseModel):
    """A step as a Point; its id is "{plan_id}/{agent_id}/{frame}"."""

    type: Literal["Feature"] = "Feature"
    id: str
    geometry: PointGeometry
    properties: PlanStepProperties


class PlanCollection(BaseModel):
    """A plan as GeoJSON: per agent its path, then its steps."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    id: str
    planner: str
    predictor: str
    dataset: str
    kg_version: str
    status: str
    created_at: datetime
    start: datetime
    horizon: int
    stale: bool
    replaces: str | None
    features: list[PlanPathFeature | PlanStepFeature]


def wants_geojson(accept: str | None) -> bool:
    """Whether an Accept header prefers application/geo+json to JSON (only if it names it)."""
    geo, json_q, wild = 0.0, -1.0, -1.0
    for part in (accept or "").split(","):
        media, *params = (p.strip() for p in part.split(";"))
        q = 1.0
        for param in params:
            name, _, value = param.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        media = media.lower()
        if media == GEOJSON:
            geo = max(geo, q)
        elif media == "application/json":
            json_q = max(json_q, q)
        elif media in ("*/*", "application/*"):
            wild = max(wild, q)
    # Named geo+json beats a wildcard of the same weight; named JSON of the same weight wins.
    return geo > 0 and geo > json_q and geo >= wild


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


def geojson_content(model: type[BaseModel], description: str) -> dict:
    """A response's application/geo+json content, for the routes that negotiate it."""
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {"description": description, "content": {GEOJSON: {"schema": ref}}}


def document_geojson(app: FastAPI) -> None:
    """Put the schemas that only geo+json responses name (PlanCollection) in the components.

    A route documents one model per status; the plan routes' second media type refers to
    PlanCollection by $ref, so its schema is added here.
    """
    plain = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = plain()
        _, defs = models_json_schema(
            [(PlanCollection, "serialization")], ref_template="#/components/schemas/{model}"
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, definition in defs.get("$defs", {}).items():
            components.setdefault(name, definition)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi
