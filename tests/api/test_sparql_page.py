"""The /sparql HTML page: YASGUI from /static, the example tabs, and a real browser running one."""

import shutil
import subprocess
from html.parser import HTMLParser

import httpx
import pytest

from app.api.sparql_page import yasgui_page
from app.kg.examples import EXAMPLE_QUERIES
from app.main import create_app
from tests.api.test_auth import make_key
from tests.conftest import REPO, make_settings
from tests.harness import LiveServer
from tests.kg.test_examples import DEMO_AGENTS, demo_copy

STATIC = REPO / "app" / "api" / "static"
# What YASGUI sends: a form POST asking for SPARQL JSON first.
YASGUI_ACCEPT = "application/sparql-results+json,*/*;q=0.9"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A live server over a copy of the demo store, with one plan made through the API."""
    folder = tmp_path_factory.mktemp("sparql-page")
    demo_copy(tmp_path_factory, folder)
    with LiveServer(create_app(make_settings(folder))) as live:
        plan = httpx.post(live.url + "/v1/plans", json={"agents": DEMO_AGENTS}, timeout=300)
        assert plan.status_code == 201, plan.text
        assert plan.json()["reservations"]
        yield live


class Assets(HTMLParser):
    """The URLs a page loads or links to (src and href attributes)."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[tuple[str, str]] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.urls.append((tag, value))


def _page(server) -> str:
    r = httpx.get(server.url + "/sparql", headers={"accept": "text/html"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    return r.text


def test_page_has_every_example_and_only_local_assets(server):
    html = _page(server)
    for title, _ in EXAMPLE_QUERIES:
        assert title in html
    parser = Assets()
    parser.feed(html)
    tags = {tag for tag, _ in parser.urls}
    assert {"script", "link"} <= tags
    for tag, url in parser.urls:
        assert not url.startswith(("http:", "https:", "//")), f"<{tag}> loads {url}"
        assert url.startswith("/static/yasgui/"), url
        asset = httpx.get(server.url + url)
        assert asset.status_code == 200 and len(asset.content) > 10_000, url


def test_page_escapes_the_endpoint():
    html = yasgui_page('/sparql?x="</script><b>')
    assert "</script><b>" not in html and "<b>" not in html
    assert "/static/yasgui/yasgui.min.js" in html


def test_other_requests_still_reach_the_endpoint(server):
    r = httpx.get(
        server.url + "/sparql",
        params={"query": "ASK { ?s a ?type }"},
        headers={"accept": "text/html,application/sparql-results+json;q=0.9"},
    )
    assert r.status_code == 200 and r.json()["boolean"] is True


@pytest.mark.parametrize(("title", "query"), EXAMPLE_QUERIES, ids=[t for t, _ in EXAMPLE_QUERIES])
def test_examples_through_the_endpoint_as_yasgui_sends_them(server, title, query):
    r = httpx.post(
        server.url + "/sparql", data={"query": query}, headers={"accept": YASGUI_ACCEPT}, timeout=60
    )
    assert r.status_code == 200, r.text
    assert r.json()["results"]["bindings"], f"{title!r} returned no rows"


def run_in_chromium(url: str, profile) -> str:
    """The DOM of url after headless Chromium ran its scripts (15 s of virtual time)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium binary on PATH (apt-get install -y chromium)")
    done = subprocess.run(
        [
            chromium,
            "--headless=new",
            "--disable-gpu",
            "--no-sandbox",
            "--no-first-run",
            f"--user-data-dir={profile}",
            "--virtual-time-budget=15000",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.slow
def test_headless_chromium_runs_the_first_tab(request, tmp_path):
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        pytest.skip("no chromium binary on PATH (apt-get install -y chromium)")
    server = request.getfixturevalue("server")
    title, query = EXAMPLE_QUERIES[0]
    answer = httpx.post(
        server.url + "/sparql", data={"query": query}, headers={"accept": YASGUI_ACCEPT}
    ).json()
    pois = [b["poi"]["value"] for b in answer["results"]["bindings"][:10]]
    dom = run_in_chromium(server.url + "/sparql?run=1", tmp_path / "chromium")
    # The tabs are drawn, the first is selected, and YASR has drawn its results table.
    assert 'aria-selected="true" tabindex="0"><span>' + title in dom
    assert 'class="dataTable' in dom
    assert "results in" in dom
    # Ties in event value may come in any order: one of the first rows is enough.
    assert any(f">{poi}</a>" in dom for poi in pois), dom[-3000:]


@pytest.mark.slow
def test_headless_chromium_sends_the_pages_api_key(tmp_path_factory, tmp_path):
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        pytest.skip("no chromium binary on PATH (apt-get install -y chromium)")
    folder = tmp_path_factory.mktemp("sparql-page-keyed")
    demo_copy(tmp_path_factory, folder)
    settings = make_settings(folder)
    key = make_key(settings.database_url, "analyst")
    with LiveServer(create_app(settings)) as live:
        refused = run_in_chromium(live.url + "/sparql?run=1", tmp_path / "a")
        assert 'class="dataTable' not in refused
        dom = run_in_chromium(live.url + f"/sparql?run=1#key={key}", tmp_path / "b")
        assert 'class="dataTable' in dom and "results in" in dom, dom[-3000:]
