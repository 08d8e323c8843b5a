"""/v1/waypoints: a data set's waypoints and their PREP cluster tours as GeoJSON."""

from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from app.api.deps import StoreDep
from app.api.schemas import ErrorOut
from app.errors import InvalidRequestError
from app.kg import queries
from app.kg.namespace import graph_iri, iri
from app.kg.pathlets import list_datasets, resolve_dataset
from app.kg.store import AnyStore
from app.kg.terms import NAME_PATTERN, check_name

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


def _error(description: str) -> dict:
    """An error response: ErrorOut as application/json (not the route's GeoJSON media type).

    With "model" FastAPI would file the schema under the route's media type; the error
    handlers answer in JSON. ErrorOut itself is in the components through the plans routes.
    """
    ref = {"$ref": f"#/components/schemas/{ErrorOut.__name__}"}
    return {"description": description, "content": {"application/json": {"schema": ref}}}


ERRORS = {
    404: _error("no data set of that name"),
    409: _error("no data set has been ingested yet"),
    422: _error("invalid data set name or frame (the field is named), or no such frame"),
}

router = APIRouter(prefix="/v1", tags=["features"], responses=ERRORS)


@router.get(
    "/waypoints",
    response_model=WaypointCollection,
    response_class=GeoJSONResponse,
    responses={200: {"description": "the waypoints as a GeoJSON FeatureCollection"}},
)
def list_waypoints(
    store: StoreDep,
    dataset: Annotated[
        str | None,
        Query(
            max_length=64,
            # Shown in the schema; check_name refuses a misfit as invalid_request, naming it.
            json_schema_extra={"pattern": NAME_PATTERN},
            description="a data-set name (default: the latest plannable data set)",
        ),
    ] = None,
    frame: Annotated[
        int | None, Query(ge=0, description="frame index: add that frame's node states")
    ] = None,
) -> GeoJSONResponse:
    """The waypoints of a data set with their PREP cluster tours, as GeoJSON."""
    if dataset is not None:
        # Before the store is asked anything: a bad name is refused the same with or without data.
        check_name(dataset)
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
