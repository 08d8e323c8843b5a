"""The /v1 GeoJSON feature routes: the router, its query parameters and its error entries.

Also the OpenAPI side of plans as GeoJSON (geojson_content, document_geojson): the plan routes
answer a PlanCollection for Accept: application/geo+json.
"""

from typing import Annotated

from fastapi import APIRouter, FastAPI, Query
from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from app.api.deps import SettingsDep, StoreDep
from app.api.features.builders import (
    DEFAULT_LIMIT,
    MAX_LIMIT,
    dataset_collection,
    event_collection,
    frame_collection,
    hazard_collection,
    parse_bbox,
    pathlet_collection,
    waypoint_collection,
)
from app.api.features.schemas import (
    GEOJSON,
    DatasetCollection,
    EventCollection,
    FrameCollection,
    GeoJSONResponse,
    HazardCollection,
    PathletCollection,
    PlanCollection,
    WaypointCollection,
)
from app.api.schemas import ErrorOut
from app.kg.pathlets import resolve_dataset
from app.kg.terms import NAME_PATTERN
from app.planning.models import MAX_SPEED_MPS, MIN_SPEED_MPS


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


FrameQuery = Annotated[
    int | None,
    Query(ge=0, description="frame index, 0-based (default: the current frame, see /v1/frames)"),
]
LimitQuery = Annotated[
    int, Query(ge=1, le=MAX_LIMIT, description=f"at most this many features (max {MAX_LIMIT})")
]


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
