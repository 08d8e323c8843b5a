"""OGC API - Features under /ogc, as a GIS client walks it, on a live server."""

import shutil
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from sqlalchemy import update

from app.api.features import builders as features
from app.api.ogc import CONFORMANCE
from app.db import Plan
from tests.api.test_features import assert_error
from tests.conftest import make_settings
from tests.harness import running

AGENTS = [
    {"id": "auv-a", "position": {"lat": 25.5, "lon": -86.5}, "speed_mps": 1.0},
    {"id": "auv-b", "position": {"lat": 26.5, "lon": -88.0}, "speed_mps": 1.5},
]
NEWCOMER = {"id": "auv-c", "position": {"lat": 24.5, "lon": -87.0}, "speed_mps": 1.0}


@pytest.fixture(scope="module")
def server(ingested_kg, tmp_path_factory):
    """A live server over a copy of the small synthetic data set, with one plan made."""
    folder = tmp_path_factory.mktemp("ogc")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder), "embedded") as live:
        plan = httpx.post(live.url + "/v1/plans", json={"agents": AGENTS}, timeout=300)
        assert plan.status_code == 201, plan.text
        live.plan = plan.json()
        yield live


def get(server, path: str, **params) -> httpx.Response:
    return httpx.get(server.url + path, params=params, timeout=120)


def ok(response: httpx.Response, media: str = "application/geo+json") -> dict:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(media)
    return response.json()


def walk(server, url: str) -> list[dict]:
    """Every page of an items URL, following next links to the end: the pages' bodies."""
    pages = []
    while url:
        page = ok(httpx.get(url, timeout=120))
        pages.append(page)
        url = next((link["href"] for link in page["links"] if link["rel"] == "next"), None)
        assert len(pages) < 100, "the next links do not end"
    return pages


def test_the_landing_page_links_resolve(server):
    landing = ok(get(server, "/ogc"), "application/json")
    rels = {link["rel"]: link for link in landing["links"]}
    assert {"self", "service-desc", "conformance", "data"} <= set(rels)
    for link in landing["links"]:
        assert link["href"].startswith(server.url)
        assert httpx.get(link["href"], timeout=60).status_code == 200, link
    assert "openapi" in httpx.get(rels["service-desc"]["href"]).json()
    assert httpx.get(rels["data"]["href"]).json()["collections"]


def test_conformance_names_core_geojson_and_oas30(server):
    body = ok(get(server, "/ogc/conformance"), "application/json")
    assert set(CONFORMANCE) <= set(body["conformsTo"])
    assert any(c.endswith("/conf/core") for c in body["conformsTo"])


def test_collections_have_extents_and_item_links(server):
    body = ok(get(server, "/ogc/collections"), "application/json")
    by_id = {c["id"]: c for c in body["collections"]}
    assert set(by_id) == {"waypoints", "hazards", "plans"}
    frames = ok(get(server, "/v1/frames", dataset="small"))["features"]
    for cid, c in by_id.items():
        assert ok(get(server, f"/ogc/collections/{cid}"), "application/json") == c
        (west, south, east, north) = c["extent"]["spatial"]["bbox"][0]
        assert -90 <= west < east <= -84 and 23 <= south < north <= 28, cid
        items = next(link["href"] for link in c["links"] if link["rel"] == "items")
        assert ok(httpx.get(items, timeout=60))["type"] == "FeatureCollection"
    interval = by_id["waypoints"]["extent"]["temporal"]["interval"][0]
    assert interval == [frames[0]["properties"]["start"], frames[-1]["properties"]["end"]]
    assert_error(get(server, "/ogc/collections/nope"), 404, "not_found")


@pytest.mark.parametrize(
    ("collection", "params"),
    [("waypoints", {}), ("hazards", {"datetime": "../.."}), ("plans", {})],
)
def test_paging_follows_next_links_to_the_whole_collection(server, collection, params):
    path = f"/ogc/collections/{collection}/items"
    whole = ok(get(server, path, limit=10000, **params))
    assert whole["numberMatched"] == whole["numberReturned"] == len(whole["features"]) >= 2
    first = httpx.URL(server.url + path, params={"limit": 3, **params})
    pages = walk(server, str(first))
    ids = [f["id"] for page in pages for f in page["features"]]
    assert ids == [f["id"] for f in whole["features"]] and len(set(ids)) == len(ids)
    assert all(p["numberMatched"] == len(ids) for p in pages)
    assert [p["numberReturned"] for p in pages[:-1]] == [3] * (len(pages) - 1)
    assert len(pages) == -(-len(ids) // 3)
    # Every page after the first links back to the one before it.
    for before, page in zip(pages, pages[1:], strict=False):
        prev = next(link["href"] for link in page["links"] if link["rel"] == "prev")
        assert ok(httpx.get(prev))["features"] == before["features"]
    assert all(p["timeStamp"].endswith("Z") for p in pages)


def test_bbox_keeps_the_features_inside(server):
    everything = ok(get(server, "/v1/waypoints", dataset="small"))["features"]
    lons = sorted(f["geometry"]["coordinates"][0] for f in everything)
    lats = sorted(f["geometry"]["coordinates"][1] for f in everything)
    box = (lons[0] - 0.01, lats[0] - 0.01, lons[len(lons) // 2], lats[-1] + 0.01)
    inside = {
        f["id"].rpartition("/")[2]
        for f in everything
        if box[0] <= f["geometry"]["coordinates"][0] <= box[2]
        and box[1] <= f["geometry"]["coordinates"][1] <= box[3]
    }
    bbox = ",".join(str(v) for v in box)
    body = ok(get(server, "/ogc/collections/waypoints/items", bbox=bbox, limit=1000))
    assert {f["id"] for f in body["features"]} == inside
    assert 0 < len(inside) < len(everything) and body["numberMatched"] == len(inside)
    # The next link keeps the filter.
    page = ok(get(server, "/ogc/collections/waypoints/items", bbox=bbox, limit=1))
    if len(inside) > 1:
        nxt = next(link["href"] for link in page["links"] if link["rel"] == "next")
        assert "bbox=" in nxt and ok(httpx.get(nxt))["numberMatched"] == len(inside)
    far = ok(get(server, "/ogc/collections/waypoints/items", bbox="0,0,1,1"))
    assert far["features"] == [] and far["numberMatched"] == 0


def test_datetime_picks_the_frame(server):
    frames = ok(get(server, "/v1/frames", dataset="small"))["features"]
    for frame in frames[:3]:
        index = frame["properties"]["index"]
        start = datetime.fromisoformat(frame["properties"]["start"].replace("Z", "+00:00"))
        instant = (start + timedelta(hours=1)).strftime("%Y-%m-%dT%H:%M:%SZ")
        hazards = ok(get(server, "/ogc/collections/hazards/items", datetime=instant, limit=10000))
        expected = ok(get(server, "/v1/hazards", dataset="small", frame=index))["features"]
        assert [f["properties"]["iri"] for f in hazards["features"]] == [f["id"] for f in expected]
        assert all(f["properties"]["frame"] == index for f in hazards["features"])
        waypoints = ok(get(server, "/ogc/collections/waypoints/items", datetime=instant))
        states = ok(get(server, "/v1/waypoints", dataset="small", frame=index))["features"]
        assert [
            (f["properties"]["frame"], f["properties"]["event_density"])
            for f in waypoints["features"]
        ] == [(index, f["properties"]["event_density"]) for f in states]
    # An interval over frames 1 and 2: the hazards of both.
    span = f"{frames[1]['properties']['start']}/{frames[2]['properties']['start']}"
    hazards = ok(get(server, "/ogc/collections/hazards/items", datetime=span, limit=10000))
    assert {f["properties"]["frame"] for f in hazards["features"]} <= {1, 2}
    both = [ok(get(server, "/v1/hazards", dataset="small", frame=k))["features"] for k in (1, 2)]
    assert hazards["numberMatched"] == len(both[0]) + len(both[1])
    # Before the data set: nothing.
    early = ok(get(server, "/ogc/collections/hazards/items", datetime="2000-01-01T00:00:00Z"))
    assert early["features"] == [] and early["numberMatched"] == 0


def test_plans_are_one_line_per_agent(server):
    plan = server.plan
    body = ok(get(server, "/ogc/collections/plans/items"))
    lines = {f["id"]: f for f in body["features"] if f["properties"]["plan_id"] == plan["id"]}
    assert set(lines) == {f"{plan['id']}:{a['id']}" for a in AGENTS}
    for agent in plan["agents"]:
        line = lines[f"{plan['id']}:{agent['agent_id']}"]
        assert line["geometry"]["type"] == "LineString"
        steps = [[s["lon"], s["lat"]] for s in agent["steps"]]
        assert line["geometry"]["coordinates"] == (steps if len(steps) > 1 else steps * 2)
        assert line["properties"]["start"] == agent["steps"][0]["time"].replace("+00:00", "Z")
    one = ok(get(server, f"/ogc/collections/plans/items/{plan['id']}:auv-a"))
    assert one["id"] == f"{plan['id']}:auv-a" and one["properties"]["agent_id"] == "auv-a"
    before = ok(get(server, "/ogc/collections/plans/items", datetime="../2000-01-01T00:00:00Z"))
    assert before["numberMatched"] == 0


def test_items_by_id(server):
    waypoints = ok(get(server, "/ogc/collections/waypoints/items", limit=2))["features"]
    one = ok(get(server, f"/ogc/collections/waypoints/items/{waypoints[1]['id']}"))
    assert one["id"] == waypoints[1]["id"] and one["geometry"] == waypoints[1]["geometry"]
    assert any(link["rel"] == "collection" for link in one["links"])
    hazards = ok(get(server, "/ogc/collections/hazards/items", datetime="../..", limit=10000))
    last = hazards["features"][-1]
    assert (
        ok(get(server, f"/ogc/collections/hazards/items/{last['id']}"))["properties"]
        == (last["properties"])
    )
    assert_error(get(server, "/ogc/collections/waypoints/items/nope"), 404, "not_found")


@pytest.mark.parametrize(
    ("path", "params", "field"),
    [
        ("/ogc/collections/waypoints/items", {"colour": "red"}, "colour"),
        ("/ogc/collections/waypoints/items", {"bbox-crs": "EPSG:4326"}, "bbox-crs"),
        ("/ogc", {"nope": "1"}, "nope"),
        ("/ogc/collections", {"limit": "5"}, "limit"),
        ("/ogc/collections/waypoints/items", {"bbox": "1,2,3"}, "bbox"),
        ("/ogc/collections/waypoints/items", {"bbox": "-90,28,-84,23"}, "bbox"),
        ("/ogc/collections/waypoints/items", {"datetime": "yesterday"}, "datetime"),
        (
            "/ogc/collections/waypoints/items",
            {"datetime": "2026-02-01T00:00:00Z/2026-01-01"},
            "datetime",
        ),
        ("/ogc/collections/waypoints/items", {"datetime": "a/b/c"}, "datetime"),
        ("/ogc/collections/waypoints/items", {"limit": "0"}, "limit"),
        ("/ogc/collections/waypoints/items", {"limit": "many"}, "limit"),
        ("/ogc/collections/waypoints/items", {"offset": "-1"}, "offset"),
        ("/ogc/collections/waypoints/items", {"f": "html"}, "f"),
    ],
)
def test_bad_parameters_are_400(server, path, params, field):
    error = assert_error(get(server, path, **params), 400, "bad_request")
    assert error["details"]["field"] == field


def test_a_limit_over_the_maximum_is_cut_to_it(server):
    body = ok(get(server, "/ogc/collections/waypoints/items", limit=99999))
    assert "limit=10000" in next(link["href"] for link in body["links"] if link["rel"] == "self")
    assert ok(get(server, "/ogc/collections/waypoints/items", f="json"))["features"]


def test_plans_newest_first_on_each_database(ingested_kg, tmp_path, empty_db_url):
    shutil.copytree(ingested_kg, tmp_path / "kg")
    settings = make_settings(tmp_path, database_url=empty_db_url)
    with running(settings, "embedded") as live:
        made = []
        for agent in AGENTS:
            r = httpx.post(live.url + "/v1/plans", json={"agents": [agent]}, timeout=300)
            assert r.status_code == 201, r.text
            made.append(r.json()["id"])
        body = ok(httpx.get(live.url + "/ogc/collections/plans/items", timeout=60))
        assert [f["properties"]["plan_id"] for f in body["features"]] == made[::-1]
        plans = ok(httpx.get(live.url + "/ogc/collections/plans", timeout=60), "application/json")
        west, south, east, north = plans["extent"]["spatial"]["bbox"][0]
        coords = [c for f in body["features"] for c in f["geometry"]["coordinates"]]
        assert west == min(c[0] for c in coords) and north == max(c[1] for c in coords)


def test_a_bbox_across_the_antimeridian_keeps_both_sides(server):
    everything = ok(get(server, "/v1/waypoints", dataset="small"))["features"]
    # minlon -86 > maxlon -87: from lon -86 east over lon 180 round to lon -87.
    outside = {
        f["id"].rpartition("/")[2]
        for f in everything
        if f["geometry"]["coordinates"][0] >= -86 or f["geometry"]["coordinates"][0] <= -87
    }
    body = ok(get(server, "/ogc/collections/waypoints/items", bbox="-86,23,-87,28", limit=1000))
    assert {f["id"] for f in body["features"]} == outside
    assert 0 < len(outside) < len(everything) and body["numberMatched"] == len(outside)
    # Plans' lines too: a line meets the box when part of it lies east of -86 or west of -87.
    lines = ok(get(server, "/ogc/collections/plans/items"))["features"]
    crossing = ok(get(server, "/ogc/collections/plans/items", bbox="-86,23,-87,28"))["features"]
    lons = {f["id"]: [c[0] for c in f["geometry"]["coordinates"]] for f in lines}
    assert {f["id"] for f in crossing} == {
        i for i, xs in lons.items() if max(xs) >= -86 or min(xs) <= -87
    }


@pytest.fixture
def fresh(ingested_kg, tmp_path, empty_db_url):
    """A live server of its own (SQLite, PostgreSQL) with one plan made: it gets odd rows."""
    shutil.copytree(ingested_kg, tmp_path / "kg")
    with running(make_settings(tmp_path, database_url=empty_db_url), "embedded") as live:
        made = httpx.post(live.url + "/v1/plans", json={"agents": AGENTS}, timeout=300)
        assert made.status_code == 201, made.text
        live.plan = made.json()
        yield live


def store_plan(server, plan_id: str, response: dict, minutes: int) -> None:
    """Put a plan row straight into the server's database, minutes after the first plan."""
    created = datetime.fromisoformat(server.plan["created_at"]) + timedelta(minutes=minutes)
    with server.app.state.planning.sessions() as session:
        session.add(
            Plan(
                id=plan_id,
                planner="waitr",
                status="active",
                response=response,
                created_at=created.astimezone(UTC),
            )
        )
        session.commit()


def test_plans_that_no_longer_read_and_agents_without_steps(fresh):
    plan = fresh.plan
    # A row of an older version (its response no longer a PlanOut), and a plan whose second
    # agent has no steps: neither may break the collection.
    store_plan(fresh, "old-plan", {"id": "old-plan", "agents": "not a list"}, minutes=1)
    idle = {**plan, "id": "idle-plan", "reservations": []}
    idle["agents"] = [plan["agents"][0], {**plan["agents"][1], "steps": []}]
    store_plan(fresh, "idle-plan", idle, minutes=2)

    for path in ("/ogc/collections", "/ogc/collections/plans"):
        ok(httpx.get(fresh.url + path, timeout=60), "application/json")
    described = ok(httpx.get(fresh.url + "/ogc/collections/plans"), "application/json")
    start, end = described["extent"]["temporal"]["interval"][0]
    first = [s["time"] for a in plan["agents"] for s in a["steps"]]
    assert start == min(first).replace("+00:00", "Z") and end == max(first).replace("+00:00", "Z")

    body = ok(httpx.get(fresh.url + "/ogc/collections/plans/items", timeout=60))
    ids = [f["id"] for f in body["features"]]
    a, b = (agent["id"] for agent in AGENTS)
    assert ids == [f"idle-plan:{a}", f"idle-plan:{b}", f"{plan['id']}:{a}", f"{plan['id']}:{b}"]
    still = body["features"][1]
    assert still["geometry"] is None and still["properties"]["start"] is None
    assert still["properties"]["steps"] == 0
    # A box and a time filter pass over the line that is not there.
    boxed = ok(httpx.get(fresh.url + "/ogc/collections/plans/items?bbox=-98,18,-76,31"))
    assert f"idle-plan:{b}" not in {f["id"] for f in boxed["features"]} and boxed["features"]
    for feature_id, status in ((f"idle-plan:{b}", 200), (f"old-plan:{a}", 404)):
        r = httpx.get(fresh.url + f"/ogc/collections/plans/items/{feature_id}")
        assert r.status_code == status, r.text


def test_a_stale_plan_shows_stale_and_new_plans_show_up(fresh):
    plan = fresh.plan
    path = "/ogc/collections/plans/items"
    before = ok(httpx.get(fresh.url + path, timeout=60))["features"]
    assert [f["properties"]["stale"] for f in before] == [False, False]
    # The plan as if made when the graph counted other events at its first step (revision
    # bumped as every change of a plan does).
    response = {**plan, "reservations": []}
    step = response["agents"][0]["steps"][0]
    assert step["node_events"] is not None
    step["node_events"] += 1000
    with fresh.app.state.planning.sessions() as session:
        session.execute(
            update(Plan)
            .where(Plan.id == plan["id"])
            .values(response=response, revision=Plan.revision + 1)
        )
        session.commit()
    assert httpx.get(fresh.url + f"/v1/plans/{plan['id']}").json()["stale"] is True
    after = ok(httpx.get(fresh.url + path, timeout=60))["features"]
    assert {f["id"]: f["properties"]["stale"] for f in after} == {
        f"{plan['id']}:{a['id']}": True for a in AGENTS
    }
    one = ok(httpx.get(fresh.url + f"{path}/{plan['id']}:{AGENTS[0]['id']}"))
    assert one["properties"]["stale"] is True

    again = httpx.post(fresh.url + "/v1/plans", json={"agents": [NEWCOMER]}, timeout=300)
    assert again.status_code == 201, again.text
    newest = ok(httpx.get(fresh.url + path, timeout=60))["features"][0]
    assert newest["id"] == f"{again.json()['id']}:{NEWCOMER['id']}"
    assert newest["properties"]["stale"] is False


def test_hazards_are_not_cut_at_the_v1_limit(fresh, monkeypatch):
    url = fresh.url + "/ogc/collections/hazards/items?datetime=../..&limit=4"
    frames = ok(httpx.get(fresh.url + "/v1/frames"))["features"]
    before = walk(fresh, url)[0]["numberMatched"]
    assert before == sum(f["properties"]["hazards"] for f in frames)
    # Four more hazards in frame 1 (a write: the graph version moves on).
    graph = frames[1]["properties"]["graph"]
    added = " ".join(
        f"<https://w3id.org/waitr/id/hazard/test/{i}> a waitr:StrongCurrentHazard ; "
        f"waitr:severity 0.{i} ; waitr:lat 25.{i} ; waitr:lon -87.{i} ."
        for i in range(1, 5)
    )
    prefix = "PREFIX waitr: <https://w3id.org/waitr/ont#>"
    fresh.app.state.store.update(f"{prefix} INSERT DATA {{ GRAPH <{graph}> {{ {added} }} }}")
    counts = [
        f["properties"]["hazards"] for f in ok(httpx.get(fresh.url + "/v1/frames"))["features"]
    ]
    assert counts[1] >= 5 and sum(counts) == before + 4
    # /v1/hazards serves at most MAX_LIMIT a frame; OGC pages through every hazard instead.
    monkeypatch.setattr(features, "MAX_LIMIT", 2)
    cut = ok(httpx.get(fresh.url + "/v1/hazards", params={"frame": 1, "limit": 2}))
    assert cut["truncated"] is True and cut["matched"] == counts[1]
    pages = walk(fresh, url)
    assert all(p["numberMatched"] == sum(counts) for p in pages)
    ids = [f["id"] for p in pages for f in p["features"]]
    assert len(ids) == len(set(ids)) == sum(counts)
    frame_of = [f["properties"]["frame"] for p in pages for f in p["features"]]
    assert [frame_of.count(k) for k in range(len(counts))] == counts
