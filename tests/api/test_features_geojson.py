"""The GeoJSON feature endpoints and plans as GeoJSON, on a live server over the ingested store.

Counts are checked against SPARQL COUNTs sent to the same server's /sparql; shapes against
RFC 7946 (types, [lon, lat] order and ranges, unique ids) and the documented response models.
"""

import shutil
from datetime import UTC, datetime, timedelta

import httpx
import pytest

from app.api.features.builders import (
    frame_collection,
    hazard_collection,
    parse_bbox,
    pathlet_collection,
)
from app.api.features.schemas import (
    DatasetCollection,
    EventCollection,
    FrameCollection,
    HazardCollection,
    PathletCollection,
    PlanCollection,
)
from app.api.negotiation import wants_geojson
from app.errors import InvalidRequestError
from app.kg.namespace import graph_iri
from app.kg.pathlets import fetch_pathlet, list_frames
from app.kg.store import EmbeddedStore
from app.main import create_app
from tests.api.test_features import assert_error
from tests.api.test_plans import agents, top_waypoints
from tests.conftest import make_settings

GEOJSON = "application/geo+json"
PREFIX = "PREFIX waitr: <https://w3id.org/waitr/ont#> "
TIMEOUT = 120


def sparql(url: str, query: str) -> list[dict]:
    """The rows of a SELECT sent to the server's /sparql, as {name: lexical value}."""
    r = httpx.get(url + "/sparql", params={"query": PREFIX + query}, timeout=TIMEOUT)
    assert r.status_code == 200, r.text
    return [{k: v["value"] for k, v in b.items()} for b in r.json()["results"]["bindings"]]


def count(url: str, query: str) -> int:
    """The ?n of a COUNT query."""
    return int(sparql(url, query)[0]["n"])


def geojson(url: str, path: str, **params) -> dict:
    """GET a feature endpoint: 200, application/geo+json, a valid FeatureCollection."""
    r = httpx.get(url + path, params=params, timeout=TIMEOUT)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith(GEOJSON)
    body = r.json()
    assert_collection(body)
    return body


def assert_position(position) -> None:
    """A [lon, lat] position within range."""
    assert len(position) == 2 and all(isinstance(x, float | int) for x in position)
    lon, lat = position
    assert -180 <= lon <= 180 and -90 <= lat <= 90, position


def assert_collection(body: dict) -> None:
    """An RFC 7946 FeatureCollection: its features' types, positions and unique ids."""
    assert body["type"] == "FeatureCollection" and isinstance(body["features"], list)
    ids = [f["id"] for f in body["features"]]
    assert len(ids) == len(set(ids)), "feature ids must be unique"
    for feature in body["features"]:
        assert feature["type"] == "Feature" and isinstance(feature["properties"], dict)
        geometry = feature["geometry"]
        if geometry is None:
            continue
        if geometry["type"] == "Point":
            assert_position(geometry["coordinates"])
        elif geometry["type"] == "LineString":
            assert len(geometry["coordinates"]) >= 2
            for position in geometry["coordinates"]:
                assert_position(position)
        else:
            assert geometry["type"] == "Polygon"
            for ring in geometry["coordinates"]:
                assert len(ring) >= 4 and ring[0] == ring[-1]
                for position in ring:
                    assert_position(position)


def frame_graphs(url: str) -> list[str]:
    """The frame graphs of data set 'small' in index order, as SPARQL gives them."""
    rows = sparql(
        url,
        "SELECT ?g WHERE { ?f a waitr:TimeFrame ; waitr:frameIndex ?i ; waitr:frameGraph ?g ; "
        "waitr:dataset <https://w3id.org/waitr/id/dataset/small> } ORDER BY ?i",
    )
    return [r["g"] for r in rows]


def test_datasets_and_frames(served):
    url = served.url
    body = geojson(url, "/v1/datasets")
    DatasetCollection.model_validate(body)
    [feature] = body["features"]
    props = feature["properties"]
    assert feature["id"] == props["iri"] == "https://w3id.org/waitr/id/dataset/small"
    assert props["name"] == "small" and props["plannable"] is True
    assert props["frames"] == len(frame_graphs(url)) == 6
    assert props["hours_per_frame"] == 24.0
    assert props["waypoints"] == count(
        url, "SELECT (COUNT(?w) AS ?n) WHERE { ?w a waitr:Waypoint }"
    )
    [extent] = sparql(
        url,
        "SELECT (MIN(?y) AS ?s) (MIN(?x) AS ?w) (MAX(?y) AS ?n) (MAX(?x) AS ?e) WHERE { "
        "VALUES ?t { waitr:Waypoint waitr:BridgeNode } ?a a ?t ; waitr:lat ?y ; waitr:lon ?x }",
    )
    s, w, n, e = (float(extent[k]) for k in ("s", "w", "n", "e"))
    ring = feature["geometry"]["coordinates"][0]
    assert ring == [[w, s], [e, s], [e, n], [w, n], [w, s]]

    frames = geojson(url, "/v1/frames")
    FrameCollection.model_validate(frames)
    assert frames["dataset"] == "small"
    assert geojson(url, "/v1/frames", dataset="small") == frames
    features = frames["features"]
    assert [f["properties"]["index"] for f in features] == list(range(6))
    assert [f["properties"]["graph"] for f in features] == frame_graphs(url)
    assert features[0]["properties"]["start"] == props["start"]
    assert features[-1]["properties"]["end"] == props["end"]
    for feature in features:
        p = feature["properties"]
        assert feature["geometry"] is None and feature["id"] == p["iri"]
        g = f"<{p['graph']}>"
        assert p["events"] == count(
            url, f"SELECT (COUNT(?p) AS ?n) WHERE {{ GRAPH {g} {{ ?p a waitr:PointOfInterest }} }}"
        )
        assert p["hazards"] == count(
            url,
            f"SELECT (COUNT(?h) AS ?n) WHERE {{ GRAPH {g} {{ ?h a waitr:StrongCurrentHazard }} }}",
        )
    # The data set lies in 2024, wholly past: a plan would start at its first frame.
    assert [f["properties"]["current"] for f in features] == [True] + [False] * 5
    assert sum(f["properties"]["events"] for f in features) > 0

    assert_error(httpx.get(url + "/v1/frames", params={"dataset": "nope"}), 404, "not_found")
    error = assert_error(
        httpx.get(url + "/v1/frames", params={"dataset": "bad name!"}), 422, "invalid_request"
    )
    assert error["details"]["field"] == "dataset"


def test_hazards_and_events_per_frame(served):
    url = served.url
    graphs = frame_graphs(url)
    for index, graph in enumerate(graphs):
        hazards = geojson(url, "/v1/hazards", frame=index)
        HazardCollection.model_validate(hazards)
        want = sparql(
            url,
            f"SELECT ?h ?lat ?lon ?s WHERE {{ GRAPH <{graph}> {{ ?h a waitr:StrongCurrentHazard ; "
            "waitr:lat ?lat ; waitr:lon ?lon ; waitr:severity ?s } }",
        )
        assert hazards["frame"] == index and hazards["matched"] == len(want)
        assert hazards["truncated"] is False and hazards["time"].endswith("Z")
        got = {f["id"]: f for f in hazards["features"]}
        assert set(got) == {w["h"] for w in want}
        for w in want:
            feature = got[w["h"]]
            assert feature["geometry"]["coordinates"] == [float(w["lon"]), float(w["lat"])]
            assert feature["properties"]["severity"] == float(w["s"])
            assert feature["properties"]["kind"] == "StrongCurrentHazard"
            assert feature["properties"]["wkt"].startswith("POLYGON")
            assert feature["properties"]["max_speed_mps"] > 0
        severities = [f["properties"]["severity"] for f in hazards["features"]]
        assert severities == sorted(severities, reverse=True)
        assert all(0 <= s <= 1 for s in severities)

        events = geojson(url, "/v1/events", frame=index)
        EventCollection.model_validate(events)
        n = count(
            url,
            f"SELECT (COUNT(?p) AS ?n) WHERE {{ GRAPH <{graph}> "
            "{ ?p a waitr:PointOfInterest } }",
        )
        assert events["matched"] == len(events["features"]) == n
        values = [f["properties"]["value"] for f in events["features"]]
        assert values == sorted(values, reverse=True)
    assert any(geojson(url, "/v1/hazards", frame=i)["features"] for i in range(len(graphs)))

    # No frame: the current one (the first, for a data set in the past).
    assert geojson(url, "/v1/hazards") == geojson(url, "/v1/hazards", frame=0)
    assert geojson(url, "/v1/events")["frame"] == 0

    # A limit below the count cuts to the largest, as SPARQL orders them.
    busiest = max(
        range(len(graphs)),
        key=lambda i: geojson(url, "/v1/frames")["features"][i]["properties"]["events"],
    )
    top = sparql(
        url,
        f"SELECT ?p WHERE {{ GRAPH <{graphs[busiest]}> {{ ?p a waitr:PointOfInterest ; "
        "waitr:eventValue ?v } } ORDER BY DESC(?v) ?p LIMIT 3",
    )
    cut = geojson(url, "/v1/events", frame=busiest, limit=3)
    assert [f["id"] for f in cut["features"]] == [t["p"] for t in top]
    assert cut["truncated"] is True and cut["limit"] == 3 and cut["matched"] > 3

    for path in ("/v1/hazards", "/v1/events"):
        error = assert_error(httpx.get(url + path, params={"frame": 6}), 422, "invalid_request")
        assert error["details"]["field"] == "frame" and "0..5" in error["message"]
        for bad in ({"frame": -1}, {"limit": 0}, {"limit": 50_001}, {"limit": "many"}):
            assert_error(httpx.get(url + path, params=bad), 422, "validation_error")
        assert_error(httpx.get(url + path, params={"dataset": "nope"}), 404, "not_found")


def test_pathlet(served):
    url = served.url
    frames = geojson(url, "/v1/frames")["features"]
    busiest = max(frames, key=lambda f: f["properties"]["events"])["properties"]
    box = (-88.0, 24.0, -86.0, 26.5)
    bbox = ",".join(str(x) for x in box)
    body = geojson(url, "/v1/pathlet", bbox=bbox, frame=busiest["index"])
    PathletCollection.model_validate(body)
    assert body["bbox"] == list(box) and body["frame"] == busiest["index"]
    assert body["speed_mps"] == 1.0 and body["radius_km"] == 55.6
    nodes = {f["id"]: f for f in body["features"] if f["geometry"]["type"] == "Point"}
    edges = [f for f in body["features"] if f["geometry"]["type"] == "LineString"]
    in_box = f"FILTER(?y >= {box[1]} && ?y <= {box[3]} && ?x >= {box[0]} && ?x <= {box[2]})"
    want = sparql(
        url,
        "SELECT ?a ?t WHERE { VALUES ?t { waitr:Waypoint waitr:BridgeNode } "
        f"?a a ?t ; waitr:lat ?y ; waitr:lon ?x . {in_box} }}",
    )
    assert set(nodes) == {w["a"] for w in want} and len(nodes) > 10
    kinds = {w["a"]: "waypoint" if w["t"].endswith("Waypoint") else "bridge" for w in want}
    for iri, feature in nodes.items():
        lon, lat = feature["geometry"]["coordinates"]
        assert box[0] <= lon <= box[2] and box[1] <= lat <= box[3]
        assert feature["properties"]["kind"] == kinds[iri]
        assert feature["properties"]["active"] == (feature["properties"]["events"] > 0)
    # The waypoints' event counts are the graph's own event densities for the frame.
    states = sparql(
        url,
        f"SELECT ?w ?d WHERE {{ GRAPH <{busiest['graph']}> {{ ?s waitr:stateOf ?w ; "
        "waitr:eventDensity ?d } ?w a waitr:Waypoint }",
    )
    density = {s["w"]: int(s["d"]) for s in states}
    waypoints = [n for n in nodes.values() if n["properties"]["kind"] == "waypoint"]
    for node in waypoints:
        assert node["properties"]["events"] == density[node["id"]], node["id"]
    assert any(n["properties"]["active"] for n in nodes.values())

    n_edges = count(
        url,
        "SELECT (COUNT(?e) AS ?n) WHERE { ?e a waitr:TraversalEdge ; waitr:source ?a ; "
        "waitr:target ?b . ?a waitr:lat ?y ; waitr:lon ?x . ?b waitr:lat ?y2 ; waitr:lon ?x2 . "
        f"{in_box} {in_box.replace('?y', '?y2').replace('?x', '?x2')} }}",
    )
    assert len(edges) == n_edges > 0
    for edge in edges:
        p = edge["properties"]
        assert p["from"] in nodes and p["to"] in nodes and edge["id"] == f"{p['from']} {p['to']}"
        ends = [
            nodes[p["from"]]["geometry"]["coordinates"],
            nodes[p["to"]]["geometry"]["coordinates"],
        ]
        assert edge["geometry"]["coordinates"] == ends
        assert p["distance_km"] > 0 and p["hazard_exposure"] >= 0
        if p["travel_time_s"] is not None:
            assert p["travel_time_s"] == pytest.approx(
                p["distance_km"] * 1000 / (1.0 + p["current_along_mps"]), abs=0.1
            )
    slow = geojson(url, "/v1/pathlet", bbox=bbox, frame=busiest["index"], speed_mps=0.5)
    a, b = (next(f for f in c["features"] if f["id"] == edges[0]["id"]) for c in (body, slow))
    assert a["properties"]["travel_time_s"] is None or (
        b["properties"]["travel_time_s"] is None
        or b["properties"]["travel_time_s"] > a["properties"]["travel_time_s"]
    )

    # Default frame: the current one.
    assert geojson(url, "/v1/pathlet", bbox=bbox)["frame"] == 0
    for bad in (
        "1,2,3",
        "a,b,c,d",
        "-86,24,-88,26",
        "-88,26,-86,24",
        "-190,0,0,1",
        "0,-91,1,1",
        "nan,1,2,3",
        "1,2,3,4,5",
        "",
    ):
        error = assert_error(
            httpx.get(url + "/v1/pathlet", params={"bbox": bad}), 422, "invalid_request"
        )
        assert error["details"]["field"] == "bbox", bad
    crossing = httpx.get(url + "/v1/pathlet", params={"bbox": "-86,24,-88,26"}).json()["error"]
    assert "antimeridian" in crossing["message"] and "not supported" in crossing["message"]
    missing = assert_error(httpx.get(url + "/v1/pathlet"), 422, "validation_error")
    assert "bbox" in str(missing)
    error = assert_error(
        httpx.get(url + "/v1/pathlet", params={"bbox": bbox, "frame": 9}), 422, "invalid_request"
    )
    assert error["details"]["field"] == "frame"


@pytest.fixture
def store(ingested_kg, tmp_path):
    """An embedded store over a copy of the ingested data set 'small'."""
    copy = tmp_path / "kg"
    shutil.copytree(ingested_kg, copy)
    opened = EmbeddedStore(str(copy))
    yield opened
    opened.close()


def test_current_frame_follows_the_clock_and_the_pathlet_cap(store):
    frames = frame_collection(store, "small")["features"]
    third = frames[2]["properties"]
    during = datetime.fromisoformat(third["start"].replace("Z", "+00:00")) + timedelta(hours=1)
    moved = frame_collection(store, "small", now=during)["features"]
    assert [f["properties"]["current"] for f in moved] == [i == 2 for i in range(6)]
    assert hazard_collection(store, "small", None, now=during)["frame"] == 2
    later = datetime(2100, 1, 1, tzinfo=UTC)
    # Every frame over: the first, as a plan would start there.
    assert frame_collection(store, "small", now=later)["features"][0]["properties"]["current"]

    box = parse_bbox("-90,23,-84,28")
    assert box == (23.0, -90.0, 28.0, -84.0)
    with pytest.raises(InvalidRequestError) as refused:
        pathlet_collection(store, "small", 0, box, max_nodes=10)
    details = refused.value.details
    assert details["field"] == "bbox" and details["nodes"] > 10 and details["max_nodes"] == 10
    assert "narrow the bbox" in refused.value.message
    whole = pathlet_collection(store, "small", 0, box)
    n_nodes = sum(f["properties"]["kind"] != "edge" for f in whole["features"])
    assert n_nodes == details["nodes"]


def test_a_pathlet_leaves_out_edges_to_untyped_nodes(store):
    box = parse_bbox("-90,23,-84,28")
    before = pathlet_collection(store, "small", 0, box)
    node = next(f for f in before["features"] if f["properties"]["kind"] == "waypoint")
    lon, lat = node["geometry"]["coordinates"]
    # A node with a position but neither Waypoint nor BridgeNode, joined by an edge in frame 0.
    static = graph_iri("static", "small", base=store.base_iri)
    frame = frame_collection(store, "small")["features"][0]["properties"]["graph"]
    odd, edge = "https://w3id.org/waitr/id/node/odd", "https://w3id.org/waitr/id/edge/odd"
    store.update(
        f"{PREFIX} INSERT DATA {{ GRAPH <{static}> {{ <{odd}> waitr:lat {lat + 0.01} ; "
        f"waitr:lon {lon + 0.01} . <{edge}> waitr:source <{node['id']}> ; waitr:target <{odd}> ; "
        f"waitr:distanceKm 1.5 . }} GRAPH <{frame}> {{ <{edge}> waitr:currentAlongMps 0.1 ; "
        "waitr:hazardExposure 0.0 . } }"
    )
    # The planner's query does cut that edge out: the GeoJSON must pass over it, as the
    # planner's input does.
    frames = list_frames(store, "small")
    cut = fetch_pathlet(store, "small", frames[:1], box, margin_km=0)
    assert any(odd in (a, b) for a, b, *_ in cut.edges[frame]) and odd not in cut.nodes
    after = pathlet_collection(store, "small", 0, box)
    assert [f["id"] for f in after["features"]] == [f["id"] for f in before["features"]]


def test_accept_negotiation_rules():
    assert not wants_geojson(None) and not wants_geojson("") and not wants_geojson("*/*")
    assert not wants_geojson("application/json")
    assert wants_geojson("application/geo+json")
    assert wants_geojson("application/geo+json, */*")
    assert wants_geojson("Application/GEO+JSON; charset=utf-8")
    assert not wants_geojson("application/json, application/geo+json")
    assert not wants_geojson("application/geo+json;q=0.5, application/json")
    assert wants_geojson("application/json;q=0.5, application/geo+json")
    assert not wants_geojson("application/geo+json;q=0")
    assert not wants_geojson("application/geo+json;q=0.5, */*")


def test_plans_as_geojson(served):
    url = served.url
    body = {"agents": agents(top_waypoints(url)[:2]), "horizon": 3}
    geo = {"Accept": GEOJSON}
    r = httpx.post(url + "/v1/plans", json=body, headers=geo, timeout=TIMEOUT)
    assert r.status_code == 201, r.text
    assert r.headers["content-type"].startswith(GEOJSON) and "Accept" in r.headers["vary"]
    collection = r.json()
    assert_collection(collection)
    PlanCollection.model_validate(collection)
    plan_id = collection["id"]
    assert r.headers["location"] == f"/v1/plans/{plan_id}"

    plain = httpx.get(url + f"/v1/plans/{plan_id}", timeout=TIMEOUT)
    assert plain.headers["content-type"].startswith("application/json")
    plan = plain.json()
    for key in ("planner", "dataset", "kg_version", "status", "horizon"):
        assert collection[key] == plan[key], key
    assert collection["start"] == plan["start"].replace("+00:00", "Z")
    assert_plan_matches(collection, plan)

    again = httpx.get(url + f"/v1/plans/{plan_id}", headers=geo, timeout=TIMEOUT)
    assert again.status_code == 200 and again.headers["content-type"].startswith(GEOJSON)
    assert again.json()["features"] == collection["features"]
    for accept in ("application/json", "*/*", "application/json, application/geo+json"):
        r = httpx.get(url + f"/v1/plans/{plan_id}", headers={"Accept": accept})
        assert r.headers["content-type"].startswith("application/json"), accept
        assert r.json() == plan
    missing = httpx.get(url + "/v1/plans/no-such-plan", headers=geo)
    assert_error(missing, 404, "not_found")
    refused = httpx.post(url + "/v1/plans", json={"agents": []}, headers=geo)
    assert_error(refused, 422, "validation_error")

    replanned = httpx.post(url + f"/v1/plans/{plan_id}/replan", headers=geo, timeout=TIMEOUT)
    assert replanned.status_code == 201, replanned.text
    assert replanned.headers["content-type"].startswith(GEOJSON)
    new = replanned.json()
    assert replanned.headers["location"] == f"/v1/plans/{new['id']}"
    assert new["replaces"] == plan_id
    assert_plan_matches(new, httpx.get(url + f"/v1/plans/{new['id']}").json())
    old = httpx.get(url + f"/v1/plans/{plan_id}", headers=geo).json()
    steps = [f for f in old["features"] if f["properties"]["kind"] == "step"]
    assert {f["properties"]["reservation"] for f in steps} == {"released"}


def assert_plan_matches(collection: dict, plan: dict) -> None:
    """The GeoJSON of a plan says what its JSON says: per agent a path, then its steps."""
    features = iter(collection["features"])
    for agent in plan["agents"]:
        path = next(features)
        p = path["properties"]
        assert path["id"] == f"{plan['id']}/{agent['agent_id']}" and p["kind"] == "path"
        for key in ("agent_id", "speed_mps", "observation_radius_km", "expected_events", "score"):
            assert p[key] == agent[key], key
        assert path["geometry"]["coordinates"] == [[s["lon"], s["lat"]] for s in agent["steps"]]
        for step in agent["steps"]:
            point = next(features)
            q = point["properties"]
            assert point["id"] == f"{plan['id']}/{agent['agent_id']}/{step['frame']}"
            assert point["geometry"]["coordinates"] == [step["lon"], step["lat"]]
            assert q["kind"] == "step" and q["node_kind"] == step["kind"]
            for key in ("frame", "waypoint", "expected_events", "hazard_exposure", "distance_km"):
                assert q[key] == step[key], key
            assert q["time"] == step["time"].replace("+00:00", "Z")
            held = [
                r
                for r in plan["reservations"]
                if r["agent_id"] == agent["agent_id"]
                and r["waypoint"] == step["waypoint"]
                and r["start"] <= step["time"] < r["end"]
            ]
            assert q["reservation"] == (held[0]["status"] if held else None)
            assert q["reservation_id"] == (held[0]["id"] if held else None)
    assert next(features, None) is None
    if plan["reservations"]:
        assert any(f["properties"].get("reservation") for f in collection["features"])


def test_openapi_documents_the_collections_and_both_plan_media(tmp_path):
    spec = create_app(make_settings(tmp_path)).openapi()
    schemas = spec["components"]["schemas"]
    for path, model in (
        ("/v1/datasets", "DatasetCollection"),
        ("/v1/frames", "FrameCollection"),
        ("/v1/hazards", "HazardCollection"),
        ("/v1/events", "EventCollection"),
        ("/v1/pathlet", "PathletCollection"),
    ):
        responses = spec["paths"][path]["get"]["responses"]
        assert responses["200"]["content"][GEOJSON]["schema"] == {
            "$ref": f"#/components/schemas/{model}"
        }
        assert model in schemas
        for status in ("404", "409", "422"):
            assert set(responses[status]["content"]) == {"application/json"}, (path, status)
    for path, method, status in (
        ("/v1/plans", "post", "201"),
        ("/v1/plans/{plan_id}", "get", "200"),
        ("/v1/plans/{plan_id}/replan", "post", "201"),
    ):
        content = spec["paths"][path][method]["responses"][status]["content"]
        assert content["application/json"]["schema"] == {"$ref": "#/components/schemas/PlanOut"}
        assert content[GEOJSON]["schema"] == {"$ref": "#/components/schemas/PlanCollection"}
    # Every $ref in the document resolves.
    refs = set()

    def walk(node):
        if isinstance(node, dict):
            if isinstance(node.get("$ref"), str):
                refs.add(node["$ref"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(spec)
    assert {r.removeprefix("#/components/schemas/") for r in refs} <= set(schemas)
    edge = schemas["PathletEdgeProperties"]["properties"]
    assert "from" in edge and "from_" not in edge


def test_no_data_set_yet(live, empty_db_url):
    server = live(store_url="memory:", database_url=empty_db_url)
    assert geojson(server.url, "/v1/datasets")["features"] == []
    for path, params in (
        ("/v1/frames", {}),
        ("/v1/hazards", {}),
        ("/v1/events", {}),
        ("/v1/pathlet", {"bbox": "-88,24,-86,26"}),
    ):
        assert_error(httpx.get(server.url + path, params=params), 409, "no_data")
