"""OGC API - Features (Part 1: Core, GeoJSON) under /ogc: waypoints, hazards and plans.

The features are those of app.api.features (the /v1 GeoJSON endpoints), served the way GIS
clients such as QGIS expect: a landing page, conformance classes, collections with extents,
and items pages with bbox, datetime, limit and offset, linked by next and prev.
"""

from collections.abc import Callable
from datetime import UTC, datetime
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse

from app.api.deps import PlanningDep, StoreDep
from app.api.features import (
    ERRORS,
    MAX_LIMIT,
    GeoJSONResponse,
    hazard_collection,
    parse_bbox,
    plan_collection,
    waypoint_collection,
)
from app.api.schemas import ErrorOut, PlanOut
from app.errors import InvalidRequestError, NoDataError, NotFoundError, ProtocolError
from app.kg.pathlets import FrameInfo, list_frames, node_extent, resolve_dataset
from app.kg.store import AnyStore
from app.kg.terms import check_name
from app.reservations import list_plan_responses

CONFORMANCE = [
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/oas30",
]
CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
GREGORIAN = "http://www.opengis.net/def/uom/ISO-8601/0/Gregorian"
JSON = "application/json"
GEOJSON = "application/geo+json"
DEFAULT_LIMIT = 100
MAX_ITEMS = 10_000
# The plans collection shows the newest plans only: a GIS layer, not an archive.
MAX_PLANS = 1000
COLLECTIONS = {
    "waypoints": (
        "Waypoints",
        "The data set's waypoints (PR/WPR ranked) with their PREP tours; with datetime, "
        "their state in the frame it falls in (event density, hazard severity, active).",
    ),
    "hazards": (
        "Hazards",
        "Strong-current hazard regions of a frame (default: the current frame; datetime "
        "picks the frames it touches), a Point each with the region as WKT.",
    ),
    "plans": (
        "Plans",
        f"The newest {MAX_PLANS} plans: one LineString per agent through its steps.",
    ),
}
# Parameters each kind of page takes; any other is refused (OGC API - Features, /req/core).
COMMON = frozenset({"f", "dataset"})
ITEMS = COMMON | {"bbox", "datetime", "limit", "offset"}

Interval = tuple[datetime | None, datetime | None]


def _only(allowed: frozenset) -> Callable[[Request], None]:
    """A dependency refusing (400) query parameters outside allowed, and f other than json."""

    def check(request: Request) -> None:
        unknown = sorted(set(request.query_params) - allowed)
        if unknown:
            raise ProtocolError(
                f"unknown query parameter {unknown[0]!r}; this resource takes "
                f"{', '.join(sorted(allowed))}",
                details={"field": unknown[0]},
            )
        fmt = request.query_params.get("f")
        if fmt is not None and fmt not in ("json", "geojson"):
            raise ProtocolError(
                f"f={fmt!r}: this service answers in JSON only (f=json)",
                details={"field": "f", "value": fmt},
            )

    return check


def error_response(description: str) -> dict:
    """An error's OpenAPI entry: the JSON error body (not the route's GeoJSON media type)."""
    ref = {"$ref": f"#/components/schemas/{ErrorOut.__name__}"}
    return {"description": description, "content": {"application/json": {"schema": ref}}}


OGC_ERRORS = {
    **ERRORS,
    400: error_response(
        "an unknown query parameter, or a malformed bbox, datetime, limit or offset"
    ),
    404: error_response("no such collection, feature or data set"),
}
router = APIRouter(prefix="/ogc", tags=["ogc"], responses=OGC_ERRORS)
DatasetParam = Annotated[
    str | None,
    Query(max_length=64, description="a data-set name (default: the latest plannable data set)"),
]


def _url(request: Request, path: str, **params) -> str:
    """An absolute URL of this service, with query parameters (None ones left out)."""
    base = str(request.base_url).rstrip("/")
    query = urlencode({k: v for k, v in params.items() if v is not None})
    return f"{base}{path}" + (f"?{query}" if query else "")


def _link(href: str, rel: str, kind: str, title: str | None = None) -> dict:
    """An OGC link object."""
    link = {"href": href, "rel": rel, "type": kind}
    if title:
        link["title"] = title
    return link


def _dataset(store: AnyStore, name: str | None) -> str:
    """The named data set or the default one (404 unknown, 409 none ingested)."""
    if name is not None:
        check_name(name)
    return resolve_dataset(store, name)


@router.get("", dependencies=[Depends(_only(COMMON))])
def landing(request: Request) -> JSONResponse:
    """The landing page: links to the API definition, the conformance classes and the data."""
    return JSONResponse(
        {
            "title": "WAITR-KG features",
            "description": "Waypoints, hazards and AUV plans of the WAITR knowledge graph "
            "as OGC API - Features collections (GeoJSON).",
            "links": [
                _link(_url(request, "/ogc"), "self", JSON, "this document"),
                _link(
                    _url(request, "/openapi.json"),
                    "service-desc",
                    "application/vnd.oai.openapi+json;version=3.0",
                    "the API definition",
                ),
                _link(_url(request, "/docs"), "service-doc", "text/html", "the API documentation"),
                _link(_url(request, "/ogc/conformance"), "conformance", JSON, "conformance"),
                _link(_url(request, "/ogc/collections"), "data", JSON, "the collections"),
            ],
        }
    )


@router.get("/conformance", dependencies=[Depends(_only(COMMON))])
def conformance() -> JSONResponse:
    """The conformance classes this service implements."""
    return JSONResponse({"conformsTo": CONFORMANCE})


def _interval(frames: list[FrameInfo]) -> list[str | None]:
    """[first start, last end] of frames as ISO strings, or [None, None]."""
    if not frames:
        return [None, None]
    return [_iso(frames[0].start), _iso(frames[-1].end)]


def _iso(value: datetime) -> str:
    """An aware time as ISO 8601 UTC with Z."""
    return value.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _extent(store: AnyStore, planning, collection_id: str, name: str | None) -> dict | None:
    """The spatial and temporal extent of a collection, None when it has no features yet."""
    if collection_id == "plans":
        paths = _plan_features(planning)
        if not paths:
            return None
        lons = [c[0] for f in paths for c in f["geometry"]["coordinates"]]
        lats = [c[1] for f in paths for c in f["geometry"]["coordinates"]]
        bbox = [min(lons), min(lats), max(lons), max(lats)]
        times = [f["properties"]["start"] for f in paths] + [f["properties"]["end"] for f in paths]
        interval = [min(times), max(times)]
    else:
        try:
            dataset = _dataset(store, name)
        except NoDataError:
            return None
        box = node_extent(store, dataset)
        if box is None:
            return None
        south, west, north, east = box
        bbox = [west, south, east, north]
        interval = _interval(list_frames(store, dataset))
    return {
        "spatial": {"bbox": [bbox], "crs": CRS84},
        "temporal": {"interval": [interval], "trs": GREGORIAN},
    }


def _collection(request: Request, store, planning, collection_id: str, name: str | None) -> dict:
    """The description of one collection, with its links and extent."""
    title, description = COLLECTIONS[collection_id]
    path = f"/ogc/collections/{collection_id}"
    body = {
        "id": collection_id,
        "title": title,
        "description": description,
        "itemType": "feature",
        "crs": [CRS84],
        "links": [
            _link(_url(request, path, dataset=name), "self", JSON, title),
            _link(_url(request, path + "/items", dataset=name), "items", GEOJSON, title),
        ],
    }
    extent = _extent(store, planning, collection_id, name)
    if extent is not None:
        body["extent"] = extent
    return body


def _known(collection_id: str) -> str:
    """The collection id, or 404 naming the known ones."""
    if collection_id not in COLLECTIONS:
        raise NotFoundError(
            f"no collection {collection_id!r}; known: {', '.join(COLLECTIONS)}",
            details={"field": "collectionId", "value": collection_id},
        )
    return collection_id


@router.get("/collections", dependencies=[Depends(_only(COMMON))])
def collections(
    request: Request, store: StoreDep, planning: PlanningDep, dataset: DatasetParam = None
) -> JSONResponse:
    """Every collection this service serves."""
    return JSONResponse(
        {
            "links": [_link(_url(request, "/ogc/collections", dataset=dataset), "self", JSON)],
            "collections": [_collection(request, store, planning, c, dataset) for c in COLLECTIONS],
        }
    )


@router.get("/collections/{collection_id}", dependencies=[Depends(_only(COMMON))])
def collection(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    collection_id: str,
    dataset: DatasetParam = None,
) -> JSONResponse:
    """One collection's description."""
    _known(collection_id)
    return JSONResponse(_collection(request, store, planning, collection_id, dataset))


def parse_datetime(text: str) -> Interval:
    """An RFC 3339 instant or interval ("a/b", ".." or "" an open end) as (start, end)."""
    parts = text.split("/")
    if len(parts) > 2:
        raise _bad_datetime(text)
    if len(parts) == 1:
        instant = _instant(parts[0], text)
        if instant is None:
            raise _bad_datetime(text)
        return instant, instant
    start, end = (_instant(p, text) for p in parts)
    if start is not None and end is not None and start > end:
        raise _bad_datetime(text, "its start is after its end")
    return start, end


def _instant(text: str, whole: str) -> datetime | None:
    """One end of a datetime parameter (None for an open end)."""
    if text in ("", ".."):
        return None
    try:
        value = datetime.fromisoformat(text.replace("z", "Z"))
    except ValueError:
        raise _bad_datetime(whole) from None
    # A time without an offset is taken as UTC, the service's only time zone.
    return value if value.tzinfo else value.replace(tzinfo=UTC)


def _bad_datetime(text: str, why: str = "") -> ProtocolError:
    """The 400 for a malformed datetime parameter."""
    reason = f": {why}" if why else ""
    return ProtocolError(
        f"datetime must be an RFC 3339 time or interval (start/end, '..' for an open end), "
        f"got {text[:100]!r}{reason}",
        details={"field": "datetime", "value": text[:100]},
    )


def _touches(start: datetime, end: datetime, interval: Interval) -> bool:
    """Whether [start, end) meets the interval (an instant: start <= t < end)."""
    low, high = interval
    if low is not None and high is not None and low == high:
        return start <= low < end
    return (high is None or start <= high) and (low is None or end > low)


def _bbox(text: str) -> tuple[float, float, float, float]:
    """bbox=minlon,minlat,maxlon,maxlat as (south, west, north, east); 400 if malformed."""
    parts = text.split(",")
    if len(parts) == 6:
        # minlon,minlat,minz,maxlon,maxlat,maxz: heights do not matter on the sea surface.
        text = ",".join([parts[0], parts[1], parts[3], parts[4]])
    try:
        return parse_bbox(text)
    except InvalidRequestError as exc:
        raise ProtocolError(exc.message, details=exc.details) from None


def _in_box(feature: dict, box: tuple[float, float, float, float]) -> bool:
    """Whether a feature's geometry's bounding box meets the box."""
    geometry = feature.get("geometry")
    if not geometry:
        return False
    coords = geometry["coordinates"]
    points = [coords] if geometry["type"] == "Point" else coords
    south, west, north, east = box
    lons = [p[0] for p in points]
    lats = [p[1] for p in points]
    return min(lons) <= east and max(lons) >= west and min(lats) <= north and max(lats) >= south


def local_id(iri: str, dataset: str) -> str:
    """A feature's id in a URL path: its IRI after the data set's name, '/' as '_'."""
    _, _, tail = iri.rpartition(f"/{dataset}/")
    return (tail or iri).replace("/", "_")


def _waypoint_features(store: AnyStore, dataset: str, interval: Interval | None) -> list[dict]:
    """The waypoints, with their state in the first frame the interval touches."""
    frame = None
    if interval is not None:
        frames = [f for f in list_frames(store, dataset) if _touches(f.start, f.end, interval)]
        if not frames:
            return []
        frame = frames[0]
    body = waypoint_collection(store, dataset, None if frame is None else frame.index)
    features = body["features"]
    for feature in features:
        feature["id"] = local_id(feature["id"], dataset)
        if frame is not None:
            feature["properties"].update(
                frame=frame.index, start=_iso(frame.start), end=_iso(frame.end)
            )
    return features


def _hazard_features(store: AnyStore, dataset: str, interval: Interval | None) -> list[dict]:
    """The hazards of each frame the interval touches (default: the current frame)."""
    if interval is None:
        chosen = [None]
    else:
        chosen = [
            f.index for f in list_frames(store, dataset) if _touches(f.start, f.end, interval)
        ]
    frames = {f.index: f for f in list_frames(store, dataset)}
    features = []
    for index in chosen:
        body = hazard_collection(store, dataset, index, limit=MAX_LIMIT)
        frame = frames[body["frame"]]
        for feature in body["features"]:
            feature["id"] = local_id(feature["id"], dataset)
            feature["properties"].update(
                frame=frame.index, start=_iso(frame.start), end=_iso(frame.end)
            )
            features.append(feature)
    return features


def _plan_features(planning) -> list[dict]:
    """One LineString per agent of each of the newest plans, newest plan first."""
    with planning.sessions() as session:
        rows = list_plan_responses(session=session, limit=MAX_PLANS)
    features = []
    for plan_id, status, response in rows:
        if not response:
            continue
        plan = PlanOut.model_validate({**response, "status": status, "reservations": []})
        for feature in plan_collection(plan)["features"]:
            if feature["properties"]["kind"] != "path":
                continue
            agent = next(a for a in plan.agents if a.agent_id == feature["properties"]["agent_id"])
            times = [s.time for s in agent.steps]
            feature["id"] = f"{plan_id}:{agent.agent_id}"
            feature["properties"].update(
                plan_id=plan_id,
                planner=plan.planner,
                dataset=plan.dataset,
                status=status,
                created_at=_iso(plan.created_at),
                start=_iso(min(times)) if times else None,
                end=_iso(max(times)) if times else None,
                steps=len(agent.steps),
            )
            features.append(feature)
    return features


def _features(
    store: AnyStore, planning, collection_id: str, name: str | None, interval: Interval | None
) -> list[dict]:
    """Every feature of a collection that the datetime interval selects."""
    if collection_id == "plans":
        paths = _plan_features(planning)
        if interval is None:
            return paths
        low, high = interval
        # A path spans its first to its last step time, both included.
        return [
            f
            for f in paths
            if f["properties"]["start"] is not None
            and (high is None or _parse_iso(f["properties"]["start"]) <= high)
            and (low is None or _parse_iso(f["properties"]["end"]) >= low)
        ]
    dataset = _dataset(store, name)
    if collection_id == "waypoints":
        return _waypoint_features(store, dataset, interval)
    return _hazard_features(store, dataset, interval)


def _parse_iso(text: str) -> datetime:
    """An ISO time with Z as an aware datetime."""
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


@router.get(
    "/collections/{collection_id}/items",
    dependencies=[Depends(_only(ITEMS))],
    response_class=GeoJSONResponse,
)
def items(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    collection_id: str,
    dataset: DatasetParam = None,
    bbox: Annotated[
        str | None, Query(max_length=200, description="minlon,minlat,maxlon,maxlat (CRS84)")
    ] = None,
    datetime_: Annotated[
        str | None,
        Query(
            alias="datetime",
            max_length=100,
            description="an RFC 3339 time or interval (start/end, '..' an open end); for "
            "waypoints and hazards it selects the frame(s)",
        ),
    ] = None,
    limit: Annotated[str | None, Query(description=f"1..{MAX_ITEMS}, default 100")] = None,
    offset: Annotated[str | None, Query(description="features to skip, default 0")] = None,
) -> GeoJSONResponse:
    """A page of a collection's features, with next and prev links."""
    _known(collection_id)
    size = _count("limit", limit, DEFAULT_LIMIT, low=1)
    size = min(size, MAX_ITEMS)
    skip = _count("offset", offset, 0, low=0)
    box = _bbox(bbox) if bbox is not None else None
    interval = parse_datetime(datetime_) if datetime_ is not None else None
    features = _features(store, planning, collection_id, dataset, interval)
    if box is not None:
        features = [f for f in features if _in_box(f, box)]
    page = features[skip : skip + size]
    path = f"/ogc/collections/{collection_id}/items"
    params = {"dataset": dataset, "bbox": bbox, "datetime": datetime_}
    links = [
        _link(_url(request, path, **params, limit=size, offset=skip), "self", GEOJSON),
        _link(
            _url(request, f"/ogc/collections/{collection_id}", dataset=dataset), "collection", JSON
        ),
    ]
    if skip + size < len(features):
        links.append(
            _link(_url(request, path, **params, limit=size, offset=skip + size), "next", GEOJSON)
        )
    if skip > 0:
        back = max(0, skip - size)
        links.append(_link(_url(request, path, **params, limit=size, offset=back), "prev", GEOJSON))
    return GeoJSONResponse(
        {
            "type": "FeatureCollection",
            "features": page,
            "numberMatched": len(features),
            "numberReturned": len(page),
            "timeStamp": _iso(datetime.now(UTC)),
            "links": links,
        }
    )


def _count(name: str, text: str | None, default: int, *, low: int) -> int:
    """An integer query parameter >= low; 400 naming it when it is not one."""
    if text is None:
        return default
    try:
        value = int(text)
    except ValueError:
        value = low - 1
    if value < low:
        raise ProtocolError(
            f"{name} must be an integer >= {low}, got {text[:50]!r}",
            details={"field": name, "value": text[:50]},
        )
    return value


@router.get(
    "/collections/{collection_id}/items/{feature_id}",
    dependencies=[Depends(_only(COMMON))],
    response_class=GeoJSONResponse,
)
def item(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    collection_id: str,
    feature_id: str,
    dataset: DatasetParam = None,
) -> GeoJSONResponse:
    """One feature by its id (waypoints: their static properties; hazards: any frame's)."""
    _known(collection_id)
    everything = (None, None) if collection_id == "hazards" else None
    found = next(
        (
            f
            for f in _features(store, planning, collection_id, dataset, everything)
            if f["id"] == feature_id
        ),
        None,
    )
    if found is None:
        raise NotFoundError(
            f"collection {collection_id!r} has no feature {feature_id!r}",
            details={"field": "featureId", "value": feature_id},
        )
    path = f"/ogc/collections/{collection_id}"
    found["links"] = [
        _link(_url(request, f"{path}/items/{feature_id}", dataset=dataset), "self", GEOJSON),
        _link(_url(request, path, dataset=dataset), "collection", JSON),
    ]
    return GeoJSONResponse(found)
