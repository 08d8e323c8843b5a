"""The GeoJSON response models of the feature endpoints and of plans as GeoJSON (RFC 7946).

They document the responses (OpenAPI) and let tests check them; the builders return plain dicts.
"""

from datetime import datetime
from typing import Literal

from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

GEOJSON = "application/geo+json"


class GeoJSONResponse(JSONResponse):
    """A JSON body served as GeoJSON (RFC 7946)."""

    media_type = GEOJSON


class Feature(BaseModel):
    """A GeoJSON Feature with an id; each kind of feature gives its geometry and properties."""

    type: Literal["Feature"] = "Feature"
    id: str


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


class WaypointFeature(Feature):
    """One waypoint as a GeoJSON Feature; its id is its IRI."""

    geometry: PointGeometry
    properties: WaypointProperties


class WaypointCollection(BaseModel):
    """The waypoints of one data set in rank order."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    dataset: str
    frame: int | None = Field(None, description="the frame index asked for, if any")
    time: datetime | None = Field(None, description="the start of that frame")
    features: list[WaypointFeature]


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


class DatasetFeature(Feature):
    """A data set as a Feature: the box around its nodes (null if it has none)."""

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


class FrameFeature(Feature):
    """A frame as a Feature without geometry (a time slice of the whole data set)."""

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


class HazardFeature(Feature):
    """A hazard as a Point at its centroid; its id is its IRI."""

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


class EventFeature(Feature):
    """An event as a Point at its cell's centre; its id is its IRI."""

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


class PathletNodeFeature(Feature):
    """A node as a Point; its id is its IRI."""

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


class PathletEdgeFeature(Feature):
    """An edge as a LineString from -> to; its id is "{from} {to}"."""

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


# Plans as GeoJSON (Accept: application/geo+json on the /v1/plans routes)


class PlanPathProperties(BaseModel):
    """One agent's route through its steps."""

    kind: Literal["path"] = "path"
    agent_id: str
    speed_mps: float
    observation_radius_km: float
    expected_events: float
    score: float


class PlanPathFeature(Feature):
    """An agent's route as a LineString (null: it has no steps); id "{plan_id}/{agent_id}"."""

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


class PlanStepFeature(Feature):
    """A step as a Point; its id is "{plan_id}/{agent_id}/{frame}"."""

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
