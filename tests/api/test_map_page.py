"""The live map at /: local assets only, the vendored coastline, and headless Chromium using it."""

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser

import httpx
import pytest

from app.api.map_page import CONTENT_SECURITY_POLICY, map_page
from app.main import create_app
from tests.api.test_auth import make_key
from tests.conftest import REPO, make_settings
from tests.harness import LiveServer
from tests.kg.test_examples import demo_copy

STATIC = REPO / "app" / "api" / "static"
MAP_CHECK = REPO / "tests" / "browser" / "map_check.mjs"
SCREENSHOT = REPO / "var" / "screenshots" / "map.png"
CHROMIUM = "/usr/bin/chromium"
# Pages of the service itself that the map links to (not assets).
OWN_LINKS = {"/sparql", "/docs"}
HELD_AGENT = {"id": "glider-7", "position": {"lat": 27.0, "lon": -93.0}, "speed_mps": 0.5}
# What tests/browser/map_check.mjs writes into the API's answers in its "xss" mode.
EVIL = '<img src=x onerror="window.__xss=1">'


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """A live server over a copy of the demo store (no keys: open, on loopback)."""
    folder = tmp_path_factory.mktemp("map-page")
    demo_copy(tmp_path_factory, folder)
    with LiveServer(create_app(make_settings(folder))) as live:
        # A plan made elsewhere, holding its waypoints: the page finds it through its holds.
        body = {"agents": [HELD_AGENT], "horizon": 3}
        held = httpx.post(live.url + "/v1/plans", json=body, timeout=300)
        assert held.status_code == 201 and held.json()["reservations"], held.text
        live.held_plan = held.json()["id"]
        yield live


class Assets(HTMLParser):
    """The URLs a page loads or links to (src and href attributes), and its script elements."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[tuple[str, str]] = []
        self.scripts: list[dict] = []
        self.inline_handlers: list[str] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.urls.append((tag, value))
            if name.startswith("on") or (value or "").strip().lower().startswith("javascript:"):
                self.inline_handlers.append(f"<{tag} {name}>")
        if tag == "script":
            self.scripts.append(dict(attrs))


def _browser_ready() -> None:
    """Skip, saying why, unless Chromium and playwright-core are installed."""
    if not shutil.which(CHROMIUM):
        pytest.skip(f"no {CHROMIUM} (apt-get install -y chromium)")
    if not shutil.which("node"):
        pytest.skip("no node on PATH (the browser check is a node script)")
    if not (REPO / "node_modules" / "playwright-core" / "package.json").exists():
        pytest.skip("node_modules/playwright-core is missing (run `npm ci`)")


def run_map_check(url: str, screenshot, profile, mode: str = "full") -> dict:
    """Run tests/browser/map_check.mjs against url: what the browser saw, as a dict."""
    done = subprocess.run(
        ["node", str(MAP_CHECK), url, str(screenshot), str(profile), mode],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert "failure" not in seen, seen["failure"]
    return seen


def test_page_loads_only_assets_of_its_own(server):
    page = httpx.get(server.url + "/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    parser = Assets()
    parser.feed(page.text)
    tags = {tag for tag, _ in parser.urls}
    assert {"script", "link", "a"} <= tags
    script = httpx.get(server.url + "/static/map/map.js").text
    for text in (page.text, script):
        assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", text), "a URL off this service"
    for tag, url in parser.urls:
        assert url.startswith("/"), f"<{tag}> loads {url}"
        if url in OWN_LINKS:
            continue
        assert url.startswith("/static/"), url
        asset = httpx.get(server.url + url)
        assert asset.status_code == 200 and len(asset.content) > 300, url
    # What map.js fetches besides the API: the coastline.
    fetched = set(re.findall(r'"(/static/[^"]+)"', script))
    assert fetched == {"/static/map/coastline/gulf.geojson"}
    for url in fetched:
        assert httpx.get(server.url + url).status_code == 200
    # Leaflet's style sheet names its images relative to itself: all of them are vendored.
    css = (STATIC / "leaflet" / "leaflet.css").read_text()
    for image in set(re.findall(r"url\((images/[^)]+)\)", css)):
        assert httpx.get(f"{server.url}/static/leaflet/{image}").status_code == 200, image


def test_the_page_sends_a_csp_its_own_markup_keeps(server):
    page = httpx.get(server.url + "/")
    policy = page.headers["content-security-policy"]
    assert policy == CONTENT_SECURITY_POLICY
    directives = dict(d.strip().split(" ", 1) for d in policy.split(";"))
    assert directives["default-src"] == "'self'"
    assert directives["script-src"] == "'self'"  # no 'unsafe-inline', no 'unsafe-eval'
    assert directives["frame-ancestors"] == "'none'" and directives["object-src"] == "'none'"
    # Nothing in the page needs an inline script: scripts are files, the settings a JSON block.
    parser = Assets()
    parser.feed(page.text)
    assert parser.inline_handlers == []
    assert len(parser.scripts) == 3
    for script in parser.scripts:
        assert script.get("src", "").startswith("/static/") or script["type"] == "application/json"
    # Only the page carries it: the API's JSON answers are no documents to protect.
    assert "content-security-policy" not in httpx.get(server.url + "/healthz").headers


def test_page_offers_the_map_planners_and_the_limits():
    html = map_page(horizon=4, max_horizon=12, max_agents=7)
    config = json.loads(re.search(r'id="waitr-config"[^>]*>(.*?)</script>', html, re.S).group(1))
    assert config["planners"] == ["waitr", "greedy", "greedy-reachable"]
    assert config["maxAgents"] == 7 and config["maxHorizon"] == 12
    assert 'id="horizon" type="number" min="1" max="12"' in html and 'value="4"' in html
    assert '<option value="oracle">' not in html
    # The target set of plans and comparisons: events near the top waypoints (the default) or all.
    targets = re.findall(r'<option value="(\w+)">', html.split('id="target"')[1])[:2]
    assert targets == ["waypoints", "all"]


def _inside(point, ring) -> bool:
    """Whether (lon, lat) is inside a ring (ray casting)."""
    x, y = point
    inside = False
    for (x1, y1), (x2, y2) in zip(ring, ring[1:], strict=False):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _on_land(coast: dict, lon: float, lat: float) -> bool:
    """Whether the vendored coastline puts (lon, lat) on land."""
    polygons = coast["features"][0]["geometry"]["coordinates"]
    return any(
        _inside((lon, lat), rings[0]) and not any(_inside((lon, lat), h) for h in rings[1:])
        for rings in polygons
    )


def test_the_vendored_coastline_is_the_gulf():
    path = STATIC / "map" / "coastline" / "gulf.geojson"
    assert path.stat().st_size < 300_000
    coast = json.loads(path.read_text())
    assert coast["bbox"] == [-100, 15, -74, 35]
    points = [p for rings in coast["features"][0]["geometry"]["coordinates"] for p in rings[0]]
    assert all(-100 <= lon <= -74 and 15 <= lat <= 35 for lon, lat in points)
    land = {
        "Austin": (-97.74, 30.27),
        "Mérida": (-89.62, 20.97),
        "Lakeland": (-81.95, 28.04),
        "central Cuba": (-79.5, 22.0),
        "Mississippi": (-89.5, 32.3),
    }
    sea = {
        "central Gulf": (-90.0, 25.0),
        "auv-1": (-86.5, 25.5),
        "Florida Straits": (-81.0, 24.2),
        "Bay of Campeche": (-94.0, 20.0),
        "Caribbean": (-84.0, 17.0),
        "Atlantic": (-77.0, 30.0),
    }
    assert [name for name, p in land.items() if not _on_land(coast, *p)] == []
    assert [name for name, p in sea.items() if _on_land(coast, *p)] == []


def test_vendored_files_record_version_integrity_and_licence():
    for folder, package in [("leaflet", "leaflet 1.9.4"), ("map/coastline", "world-atlas 2.0.2")]:
        version = (STATIC / folder / "VERSION").read_text()
        assert version.startswith(package) and "integrity sha512-" in version
        assert (STATIC / folder / "LICENSE").stat().st_size > 300
    assert (STATIC / "leaflet" / "leaflet.js").stat().st_size < 200_000


def test_the_page_is_public_and_its_data_needs_a_key_once_keys_exist(tmp_path):
    settings = make_settings(tmp_path, store_url="memory:")
    key = make_key(settings.database_url, "analyst")
    with LiveServer(create_app(settings)) as live:
        assert httpx.get(live.url + "/").status_code == 200
        assert httpx.get(live.url + "/static/map/map.js").status_code == 200
        assert httpx.get(live.url + "/v1/waypoints").status_code == 401
        answer = httpx.get(live.url + "/v1/waypoints", headers={"Authorization": f"Bearer {key}"})
        assert answer.status_code == 409  # past the key: nothing ingested yet


@pytest.mark.slow
def test_chromium_sends_the_pages_key(tmp_path_factory, tmp_path):
    _browser_ready()
    folder = tmp_path_factory.mktemp("map-page-keyed")
    demo_copy(tmp_path_factory, folder)
    settings = make_settings(folder)
    key = make_key(settings.database_url, "analyst")
    with LiveServer(create_app(settings)) as live:
        refused = run_map_check(live.url + "/", tmp_path / "a.png", tmp_path / "a", "load")
        assert refused["waypointMarkers"] == 0
        assert "enter an API key" in refused["message"], refused["message"]
        seen = run_map_check(live.url + f"/#key={key}", tmp_path / "b.png", tmp_path / "b", "load")
        assert seen["errors"] == [] and seen["message"] == ""
        assert seen["waypointMarkers"] == 20


@pytest.mark.slow
def test_chromium_shows_the_demo_and_draws_a_plan(server, tmp_path):
    _browser_ready()
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    SCREENSHOT.unlink(missing_ok=True)
    seen = run_map_check(server.url + "/", SCREENSHOT, tmp_path / "profile")
    print(f"screenshot: {SCREENSHOT}")
    assert seen["errors"] == [], seen["errors"]
    assert all(u.startswith((server.url, "data:")) for u in seen["requests"]), seen["requests"]
    # The waypoints of the frame it opened on, one marker each; the coastline drawn.
    frame = int(seen["loaded"]["frame"])
    waypoints = httpx.get(server.url + "/v1/waypoints", params={"frame": frame}).json()
    active = [f for f in waypoints["features"] if f["properties"]["active"]]
    assert seen["waypointMarkers"] == len(waypoints["features"]) == 20
    assert seen["activeMarkers"] == len(active)
    assert seen["coastPaths"] >= 1
    # Two clicks placed two agents; the plan drew a path and its steps per agent.
    assert seen["agentRows"] == 2
    assert seen["message"] == "", seen["message"]
    assert seen["pathLines"] == 2 and seen["afterPlan"]["paths"] == "2"
    assert seen["stepMarkers"] == 2 * 7  # horizon 6: seven steps each
    assert seen["summaryRows"] == 3 and seen["planListed"] == 1
    # The slider moved two frames on and the page loaded that frame.
    assert int(seen["frameAfter"]) == frame + 2
    assert seen["frameLabelAfter"].startswith(f"{frame + 2} of ")
    assert seen["nowCircles"] == 2
    # That frame's hazards and event cells: as many drawn as /v1/hazards and /v1/events return.
    shown = {"frame": frame + 2, "limit": 5000}
    hazards = httpx.get(server.url + "/v1/hazards", params=shown).json()["features"]
    events = httpx.get(server.url + "/v1/events", params=shown).json()["features"]
    assert hazards and events, "the demo's frame should show both layers"
    assert seen["frameShown"]["hazards"] == str(len(hazards)) == str(seen["hazardPaths"])
    assert seen["frameShown"]["events"] == str(len(events))
    assert f"{len(hazards):,} hazard cells" in seen["countsText"], seen["countsText"]
    assert f"{len(events):,} event cells" in seen["countsText"], seen["countsText"]
    # The comparison table: a header and the metrics, for both planners and the optimum, which
    # is pending at first (no one asked this server for it before) and then known.
    header, *rows = seen["comparison"]
    assert header == ["", "waitr", "greedy", "optimum"]
    assert [r[0] for r in rows][:3] == ["ECR", "covered events", "share of the optimum"]
    assert rows[0][1].endswith("%")
    assert seen["optimumFirst"] == "pending"
    assert all(r[3] == "pending" for r in rows) and rows[2][1] == "–"
    assert seen["optimum"] == "ready", seen["optimumStatus"]
    header, *rows = seen["comparisonWithOptimum"]
    assert header == ["", "waitr", "greedy", "optimum"]
    share = rows[2]
    assert share[3] == "100 %" and all(cell.endswith(" %") for cell in share[1:])
    if seen["optimumStatus"].startswith("Optimum: optimal,"):
        assert all(float(cell.removesuffix(" %")) <= 100 for cell in share[1:])
    # Once the optimum is shown, the page stops asking for it.
    assert seen["comparisonRequestsLater"] == seen["comparisonRequests"]
    assert SCREENSHOT.stat().st_size > 50_000
    # The plan made elsewhere: found through its holds, loaded by id, drawn beside the first.
    assert seen["heldPlans"] == [server.held_plan]
    assert seen["afterLoad"]["plans"] == "2" and seen["afterLoad"]["paths"] == "3"
    # Its JSON form and its GeoJSON give each step the same hold (the interval rule both ways).
    both = seen["jsonPlan"]
    assert both["fromJson"] == both["fromGeoJson"]
    assert sum(h.endswith(" held") for h in both["fromJson"]) >= both["reservations"] > 0
    # The page's CSP: sent, never violated by the page, and enforced (an inline script is refused).
    assert seen["csp"] == CONTENT_SECURITY_POLICY
    assert seen["cspViolations"] == []
    assert seen["inlineScriptRan"] is False
    assert any(v.startswith("script-src") for v in seen["probeViolations"]), seen["probeViolations"]


@pytest.mark.slow
def test_chromium_shows_markup_in_the_apis_text_as_text(server, tmp_path):
    _browser_ready()
    seen = run_map_check(server.url + "/", tmp_path / "x.png", tmp_path / "profile", "xss")
    shown = seen["escaping"]
    # No markup ran or entered the DOM, with the CSP bypassed: the escaping alone kept it out.
    assert shown["xss"] is None and shown["injected"] == 0
    assert seen["errors"] == [], seen["errors"]  # an <img src=x> would have failed to load
    # Each place shows the text literally: badge, data set list, tooltips, held list, plan, popup.
    for place in ("badge", "datasetOption", "hazard", "waypoint", "held", "summary", "popup"):
        assert EVIL in shown[place], (place, shown[place])
    assert shown["popup"].count(EVIL) == 4  # agent id, node kind, waypoint IRI, reservation
    for built in shown["builders"] + shown["comparison"]:
        assert EVIL in built["text"] and "IMG" not in built["elements"], built
    # A hold over [start, end) covers the steps inside it, not the one at its end.
    assert shown["interval"] == ["held", "held", None]
