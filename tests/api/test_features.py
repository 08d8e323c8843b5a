"""GET /v1/waypoints: the ingested waypoints and their PREP tours as GeoJSON, on a live server."""

import httpx
import numpy as np
import pytest

from app.geo import haversine_km

SPARQL_WAYPOINTS = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?w ?lat ?lon ?covered WHERE { "
    "?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon ; "
    "waitr:coveredEvents ?covered } ORDER BY ?r"
)


def sparql_waypoints(url: str) -> list[dict]:
    r = httpx.get(url + "/sparql", params={"query": SPARQL_WAYPOINTS})
    assert r.status_code == 200
    return [
        {
            "iri": b["w"]["value"],
            "lat": float(b["lat"]["value"]),
            "lon": float(b["lon"]["value"]),
            "covered": int(b["covered"]["value"]),
        }
        for b in r.json()["results"]["bindings"]
    ]


def improving_two_opt_moves(stops, tolerance_km: float) -> list[tuple[int, int]]:
    """The (i, j) whose reversal of stops[i..j] shortens the open walk (stops[0] stays first)."""
    lat = np.array([s[0] for s in stops])
    lon = np.array([s[1] for s in stops])
    d = haversine_km(lat[:, None], lon[:, None], lat[None, :], lon[None, :])
    n = len(stops)
    moves = []
    for i in range(1, n - 1):
        for j in range(i + 1, n):
            gain = d[i - 1, i] - d[i - 1, j]
            if j + 1 < n:
                gain += d[j, j + 1] - d[i, j + 1]
            if gain > tolerance_km:
                moves.append((i, j))
    return moves


def assert_error(response: httpx.Response, status: int, code: str) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and body["error"]["code"] == code
    assert body["error"]["message"]
    return body["error"]


def test_waypoints_come_in_rank_order_with_their_tours(served):
    url = served.url
    r = httpx.get(url + "/v1/waypoints", timeout=60)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/geo+json")
    collection = r.json()
    assert collection["type"] == "FeatureCollection" and collection["dataset"] == "small"
    assert collection["frame"] is None
    features = collection["features"]
    expected = sparql_waypoints(url)
    assert len(features) == len(expected) == 20
    assert [f["properties"]["rank"] for f in features] == list(range(1, 21))
    for feature, want in zip(features, expected, strict=True):
        assert feature["type"] == "Feature"
        assert feature["id"] == feature["properties"]["iri"] == want["iri"]
        geometry = feature["geometry"]
        assert geometry["type"] == "Point"
        lon, lat = geometry["coordinates"]
        assert (lon, lat) == (want["lon"], want["lat"])
        assert -180 <= lon <= 180 and -90 <= lat <= 90
        props = feature["properties"]
        assert props["covered_events"] == want["covered"]
        assert "event_density" not in props  # only with ?frame=

        cluster = props["cluster"]
        assert 1 <= len(cluster) <= 50
        assert all(len(m) == 3 and m[2] >= 1 for m in cluster)
        assert len({(m[0], m[1]) for m in cluster}) == len(cluster)  # distinct cells
        assert sum(m[2] for m in cluster) <= props["covered_events"]
        # Every member is a covered event cell, so within the observation radius.
        for m_lon, m_lat, _ in cluster:
            assert haversine_km(lat, lon, m_lat, m_lon) <= 55.6 + 1.0
        # The tour is the walk in the listed order from the waypoint (coordinates are
        # rounded to 4 decimals in the graph, so allow metres per leg).
        stops = [(lat, lon)] + [(m[1], m[0]) for m in cluster]
        walk = sum(float(haversine_km(*stops[i], *stops[i + 1])) for i in range(len(stops) - 1))
        assert props["tour_length_km"] == pytest.approx(walk, abs=0.05 * len(cluster))
        assert props["prep_score"] == pytest.approx(
            sum(m[2] for m in cluster) - 0.01 * props["tour_length_km"], abs=1e-4
        )
        # Ordered for a short tour: no 2-opt move shortens it (beyond coordinate rounding).
        assert not improving_two_opt_moves(stops, tolerance_km=0.1)

    # The same data set named explicitly gives the same answer.
    named = httpx.get(url + "/v1/waypoints", params={"dataset": "small"}, timeout=60)
    assert named.status_code == 200 and named.json() == collection


def test_frame_states_and_errors(served):
    url = served.url
    r = httpx.get(url + "/v1/waypoints", params={"frame": 2}, timeout=60)
    assert r.status_code == 200, r.text
    collection = r.json()
    assert collection["frame"] == 2 and collection["time"].endswith("Z")
    features = collection["features"]
    assert len(features) == 20
    for feature in features:
        props = feature["properties"]
        assert isinstance(props["event_density"], int) and props["event_density"] >= 0
        assert 0.0 <= props["hazard_severity"] <= 1.0
        assert props["active"] == (props["event_density"] > 0)
        assert props["cluster"]
    assert any(f["properties"]["active"] for f in features)

    # Frame 0 has no events by construction (nothing came before it).
    first = httpx.get(url + "/v1/waypoints", params={"frame": 0}, timeout=60).json()
    assert {f["properties"]["event_density"] for f in first["features"]} == {0}

    assert_error(httpx.get(url + "/v1/waypoints", params={"frame": 6}), 422, "invalid_request")
    assert_error(httpx.get(url + "/v1/waypoints", params={"frame": -1}), 422, "validation_error")
    assert_error(httpx.get(url + "/v1/waypoints", params={"frame": "two"}), 422, "validation_error")
    assert_error(httpx.get(url + "/v1/waypoints", params={"dataset": "nope"}), 404, "not_found")
    assert_error(
        httpx.get(url + "/v1/waypoints", params={"dataset": "bad name!"}), 422, "invalid_request"
    )


def test_openapi_documents_every_response(served):
    spec = httpx.get(served.url + "/openapi.json").json()
    operation = spec["paths"]["/v1/waypoints"]["get"]
    assert {p["name"] for p in operation["parameters"]} == {"dataset", "frame"}
    responses = operation["responses"]
    assert "application/geo+json" in responses["200"]["content"]
    collection = responses["200"]["content"]["application/geo+json"]["schema"]
    assert collection == {"$ref": "#/components/schemas/WaypointCollection"}
    for status in ("404", "409", "422"):
        assert set(responses[status]["content"]) == {"application/json"}, status
        schema = responses[status]["content"]["application/json"]["schema"]
        assert schema == {"$ref": "#/components/schemas/ErrorOut"}, status
    assert "error" in spec["components"]["schemas"]["ErrorOut"]["properties"]
    props = spec["components"]["schemas"]["WaypointProperties"]["properties"]
    assert {"tour_length_km", "prep_score", "cluster", "event_density", "active"} <= set(props)


def test_no_data_set_yet_is_409(live, empty_db_url):
    server = live(store_url="memory:", database_url=empty_db_url)
    assert_error(httpx.get(server.url + "/v1/waypoints"), 409, "no_data")
