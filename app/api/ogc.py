"""OGC API - Features (Part 1: Core, GeoJSON) under /ogc: waypoints, hazards and plans.

The features are those of app.api.features (the /v1 GeoJSON endpoints), served the way GIS
clients such as QGIS expect: a landing page, conformance classes, collections with extents,
and items pages with bbox, datetime, limit and offset, linked by next and prev.
"""

from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from app.api.deps import PlanningDep, StoreDep
from app.api.features.builders import (
    hazard_collection,
    parse_bbox,
    plan_collection,
    waypoint_collection,
)
from app.api.features.routes import ERRORS, DatasetQuery, json_error
from app.api.features.schemas import GEOJSON, GeoJSONResponse
from app.errors import InvalidRequestError, NoDataError, NotFoundError, ProtocolError
from app.kg.pathlets import (
    FrameInfo,
    current_index,
    list_frames,
    node_extent,
    parse_time,
    resolve_dataset,
)
from app.kg.store import AnyStore
from app.kg.terms import iso
from app.lru import LRUCache
from app.planning.models import PlanOut
from app.planning.service import PlanningService

CONFORMANCE = [
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/oas30",
]
CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
GREGORIAN = "http://www.opengis.net/def/uom/ISO-8601/0/Gregorian"
JSON = "application/json"
DEFAULT_LIMIT = 100
MAX_ITEMS = 10_000
# The plans collection shows the newest plans only: a GIS layer, not an archive.
MAX_PLANS = 1000
# Feature lists kept per graph version (plans: per database state too): every page, item
# and collection request of one version shares them.
CACHE_SIZE = 64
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


@dataclass(frozen=True)
class Listing:
    """A collection's features in order, and the same by id (never changed once made)."""

    features: list[dict]
    by_id: dict[str, dict]

    @classmethod
    def of(cls, features: list[dict]) -> "Listing":
        """The listing of features."""
        return cls(features, {f["id"]: f for f in features})


class FeatureCache:
    """One app's OGC feature lists by graph version, so a request's work does not grow with data.

    Entries are keyed by what they are built from (the graph version; for plans also the
    database state), so a key that still matches is never out of date.
    """

    def __init__(self, size: int = CACHE_SIZE) -> None:
        self.entries = LRUCache(size=size)

    def get(self, key: tuple, build: Callable[[], object]):
        """The value cached for key, built and kept first if missing."""
        value = self.entries.get(key)
        if value is None:
            # Two requests missing at once both build: the same value, no lock held meanwhile.
            value = build()
            self.entries.put(key, value)
        return value


def get_feature_cache(request: Request) -> FeatureCache:
    """This app's FeatureCache (made with the app)."""
    return request.app.state.ogc_features


CacheDep = Annotated[FeatureCache, Depends(get_feature_cache)]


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


OGC_ERRORS = {
    **ERRORS,
    400: json_error("an unknown query parameter, or a malformed bbox, datetime, limit or offset"),
    404: json_error("no such collection, feature or data set"),
}
router = APIRouter(prefix="/ogc", tags=["ogc"], responses=OGC_ERRORS)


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


@dataclass(frozen=True)
class _Source:
    """What one request reads: the store at one graph version, the plans, the cache."""

    store: AnyStore
    planning: PlanningService
    cache: FeatureCache
    version: int

    @classmethod
    def of(cls, store: AnyStore, planning: PlanningService, cache: FeatureCache) -> "_Source":
        """The source as of now (the version read first: what follows is as new or newer)."""
        return cls(store, planning, cache, store.version())

    def frames(self, dataset: str) -> list[FrameInfo]:
        """The data set's frames."""
        key = ("frames", self.version, dataset)
        return self.cache.get(key, lambda: list_frames(self.store, dataset))


def _interval(frames: list[FrameInfo]) -> list[str | None]:
    """[first start, last end] of frames as ISO strings, or [None, None]."""
    if not frames:
        return [None, None]
    return [iso(frames[0].start), iso(frames[-1].end)]


def _extent(source: _Source, collection_id: str, name: str | None) -> dict | None:
    """The spatial and temporal extent of a collection, None when it has no features yet."""
    if collection_id == "plans":
        paths = [f for f in _plan_features(source.planning, source.cache).features]
        coords = [c for f in paths if f["geometry"] for c in f["geometry"]["coordinates"]]
        if not coords:
            return None
        lons, lats = [c[0] for c in coords], [c[1] for c in coords]
        bbox = [min(lons), min(lats), max(lons), max(lats)]
        # An agent with no steps has no times.
        times = [f["properties"][k] for f in paths for k in ("start", "end")]
        times = [t for t in times if t is not None]
        interval = [min(times), max(times)] if times else [None, None]
    else:
        try:
            dataset = resolve_dataset(source.store, name)
        except NoDataError:
            return None
        box = source.cache.get(
            ("extent", source.version, dataset), lambda: node_extent(source.store, dataset)
        )
        if box is None:
            return None
        south, west, north, east = box
        bbox = [west, south, east, north]
        interval = _interval(source.frames(dataset))
    return {
        "spatial": {"bbox": [bbox], "crs": CRS84},
        "temporal": {"interval": [interval], "trs": GREGORIAN},
    }


def _collection(request: Request, source: _Source, collection_id: str, name: str | None) -> dict:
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
    extent = _extent(source, collection_id, name)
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
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    cache: CacheDep,
    dataset: DatasetQuery = None,
) -> JSONResponse:
    """Every collection this service serves."""
    source = _Source.of(store, planning, cache)
    return JSONResponse(
        {
            "links": [_link(_url(request, "/ogc/collections", dataset=dataset), "self", JSON)],
            "collections": [_collection(request, source, c, dataset) for c in COLLECTIONS],
        }
    )


@router.get("/collections/{collection_id}", dependencies=[Depends(_only(COMMON))])
def collection(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    cache: CacheDep,
    collection_id: str,
    dataset: DatasetQuery = None,
) -> JSONResponse:
    """One collection's description."""
    _known(collection_id)
    source = _Source.of(store, planning, cache)
    return JSONResponse(_collection(request, source, collection_id, dataset))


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
        # RFC 3339 allows a lower-case z.
        return parse_time(text.replace("z", "Z"))
    except ValueError:
        raise _bad_datetime(whole) from None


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
    """bbox=minlon,minlat,maxlon,maxlat as (south, west, north, east); 400 if malformed.

    minlon > maxlon is a box across the antimeridian (OGC API - Features, /req/core/fc-bbox).
    """
    parts = text.split(",")
    if len(parts) == 6:
        # minlon,minlat,minz,maxlon,maxlat,maxz: heights do not matter on the sea surface.
        text = ",".join([parts[0], parts[1], parts[3], parts[4]])
    try:
        return parse_bbox(text, antimeridian=True)
    except InvalidRequestError as exc:
        raise ProtocolError(exc.message, details=exc.details) from None


def _in_box(feature: dict, box: tuple[float, float, float, float]) -> bool:
    """Whether a feature's geometry's bounding box meets the box (which may cross lon 180)."""
    geometry = feature.get("geometry")
    if not geometry:
        return False
    coords = geometry["coordinates"]
    points = [coords] if geometry["type"] == "Point" else coords
    south, west, north, east = box
    lons = [p[0] for p in points]
    lats = [p[1] for p in points]
    if min(lats) > north or max(lats) < south:
        return False
    # Across the antimeridian the box is two: west..180 and -180..east.
    spans = [(west, east)] if west <= east else [(west, 180.0), (-180.0, east)]
    return any(min(lons) <= high and max(lons) >= low for low, high in spans)


def local_id(iri: str, dataset: str) -> str:
    """A feature's id in a URL path: its IRI after the data set's name, '/' as '_'."""
    _, _, tail = iri.rpartition(f"/{dataset}/")
    return (tail or iri).replace("/", "_")


def _framed(features: list[dict], dataset: str, frame: FrameInfo | None) -> list[dict]:
    """Features with local ids and, given a frame, its index and interval in their properties."""
    for feature in features:
        feature["id"] = local_id(feature["id"], dataset)
        if frame is not None:
            feature["properties"].update(
                frame=frame.index, start=iso(frame.start), end=iso(frame.end)
            )
    return features


def _waypoint_features(source: _Source, dataset: str, interval: Interval | None) -> Listing:
    """The waypoints, with their state in the first frame the interval touches."""
    frame = None
    if interval is not None:
        touched = [f for f in source.frames(dataset) if _touches(f.start, f.end, interval)]
        if not touched:
            return Listing.of([])
        frame = touched[0]
    index = None if frame is None else frame.index

    def build() -> Listing:
        body = waypoint_collection(source.store, dataset, index)
        return Listing.of(_framed(body["features"], dataset, frame))

    return source.cache.get(("waypoints", source.version, dataset, index), build)


def _frame_hazards(source: _Source, dataset: str, frame: FrameInfo) -> list[dict]:
    """Every hazard of one frame, worst first (no cap: numberMatched counts them all)."""

    def build() -> list[dict]:
        body = hazard_collection(source.store, dataset, frame.index, limit=None)
        return _framed(body["features"], dataset, frame)

    return source.cache.get(("hazards", source.version, dataset, frame.index), build)


def _hazard_features(source: _Source, dataset: str, interval: Interval | None) -> Listing:
    """The hazards of each frame the interval touches (default: the current frame)."""
    frames = source.frames(dataset)
    if interval is None:
        chosen = [frames[current_index(f.end for f in frames)]] if frames else []
    else:
        chosen = [f for f in frames if _touches(f.start, f.end, interval)]

    def build() -> Listing:
        return Listing.of([h for f in chosen for h in _frame_hazards(source, dataset, f)])

    key = ("hazard-frames", source.version, dataset, tuple(f.index for f in chosen))
    return source.cache.get(key, build)


def _plan_lines(plan: PlanOut) -> list[dict]:
    """One feature per agent of a plan: its LineString (null without steps) and its times."""
    paths = [f for f in plan_collection(plan)["features"] if f["properties"]["kind"] == "path"]
    for feature, agent in zip(paths, plan.agents, strict=True):
        times = [s.time for s in agent.steps]
        feature["id"] = f"{plan.id}:{agent.agent_id}"
        feature["properties"].update(
            plan_id=plan.id,
            planner=plan.planner,
            dataset=plan.dataset,
            status=plan.status,
            stale=plan.stale,
            created_at=iso(plan.created_at),
            start=iso(min(times)) if times else None,
            end=iso(max(times)) if times else None,
            steps=len(agent.steps),
        )
    return paths


def _plan_features(planning: PlanningService, cache: FeatureCache) -> Listing:
    """One line per agent of each of the newest plans, newest plan first."""

    def build() -> Listing:
        return Listing.of([f for p in planning.list_plans(MAX_PLANS) for f in _plan_lines(p)])

    return cache.get(("plans", *planning.plans_version()), build)


def _features(
    source: _Source, collection_id: str, name: str | None, interval: Interval | None
) -> Listing:
    """Every feature of a collection that the datetime interval selects."""
    if collection_id == "plans":
        paths = _plan_features(source.planning, source.cache)
        if interval is None:
            return paths
        low, high = interval
        # A path spans its first to its last step time, both included.
        return Listing.of(
            [
                f
                for f in paths.features
                if f["properties"]["start"] is not None
                and (high is None or parse_time(f["properties"]["start"]) <= high)
                and (low is None or parse_time(f["properties"]["end"]) >= low)
            ]
        )
    dataset = resolve_dataset(source.store, name)
    if collection_id == "waypoints":
        return _waypoint_features(source, dataset, interval)
    return _hazard_features(source, dataset, interval)


@router.get(
    "/collections/{collection_id}/items",
    dependencies=[Depends(_only(ITEMS))],
    response_class=GeoJSONResponse,
)
def items(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    cache: CacheDep,
    collection_id: str,
    dataset: DatasetQuery = None,
    bbox: Annotated[
        str | None,
        Query(
            max_length=200,
            description="minlon,minlat,maxlon,maxlat (CRS84; minlon > maxlon crosses lon 180)",
        ),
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
    source = _Source.of(store, planning, cache)
    features = _features(source, collection_id, dataset, interval).features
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
            "timeStamp": iso(datetime.now(UTC)),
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


def _plan_item(planning: PlanningService, feature_id: str) -> dict | None:
    """The line of one agent of one plan, read directly ("{plan_id}:{agent_id}"), or None."""
    plan_id, _, agent_id = feature_id.partition(":")
    try:
        plan = planning.get_plan(plan_id)
    except (NotFoundError, ValidationError):
        # No such plan, or one stored by an older version that no longer reads.
        return None
    return next((f for f in _plan_lines(plan) if f["properties"]["agent_id"] == agent_id), None)


@router.get(
    "/collections/{collection_id}/items/{feature_id}",
    dependencies=[Depends(_only(COMMON))],
    response_class=GeoJSONResponse,
)
def item(
    request: Request,
    store: StoreDep,
    planning: PlanningDep,
    cache: CacheDep,
    collection_id: str,
    feature_id: str,
    dataset: DatasetQuery = None,
) -> GeoJSONResponse:
    """One feature by its id (waypoints: their static properties; hazards: any frame's)."""
    _known(collection_id)
    if collection_id == "plans":
        found = _plan_item(planning, feature_id)
    else:
        everything = (None, None) if collection_id == "hazards" else None
        source = _Source.of(store, planning, cache)
        found = _features(source, collection_id, dataset, everything).by_id.get(feature_id)
    if found is None:
        raise NotFoundError(
            f"collection {collection_id!r} has no feature {feature_id!r}",
            details={"field": "featureId", "value": feature_id},
        )
    path = f"/ogc/collections/{collection_id}"
    # A copy: the cached feature stays as every other request sees it.
    found = {
        **found,
        "links": [
            _link(_url(request, f"{path}/items/{feature_id}", dataset=dataset), "self", GEOJSON),
            _link(_url(request, path, dataset=dataset), "collection", JSON),
        ],
    }
    return GeoJSONResponse(found)
