"""app/api/static/apikey.js: the API key's handling that the live map and the SPARQL page share.

Both pages import the one module; its behaviour (the #key= fragment, sessionStorage, the
Authorization header for this origin only) is checked under node with a stand-in browser, and
in Chromium by the pages' own tests (test_map_page.py, test_sparql_page.py).
"""

import json
import re
import shutil
import subprocess

import httpx
import pytest

from app.api.map_page import map_page
from app.api.sparql_page import yasgui_page
from app.main import create_app
from tests.conftest import REPO, make_settings
from tests.harness import LiveServer

STATIC = REPO / "app" / "api" / "static"
SCRIPT = STATIC / "apikey.js"

# A stand-in for the browser globals apikey.js reads, then the scenarios; prints one JSON line.
DRIVER = """
import { pathToFileURL } from "node:url";

function page(address, stored) {
  const store = new Map(Object.entries(stored || {}));
  globalThis.window = { location: new URL(address) };
  globalThis.sessionStorage = {
    getItem: (k) => (store.has(k) ? store.get(k) : null),
    setItem: (k, v) => store.set(k, String(v)),
  };
  const replaced = [];
  globalThis.history = {
    replaceState: (_state, _title, url) => {
      replaced.push(url);
      window.location = new URL(url, window.location.href);
    },
  };
  const listeners = {};
  const input = {
    value: "unset",
    addEventListener: (type, fn) => { (listeners[type] = listeners[type] || []).push(fn); },
    change(value) { this.value = value; (listeners.change || []).forEach((fn) => fn()); },
  };
  return { store, replaced, input };
}

const { apiKey } = await import(pathToFileURL(process.argv[2]).href);
const out = {};

let p = page("http://127.0.0.1:8000/sparql?run=1#key=abc", {});
let changes = 0;
let auth = apiKey(p.input, () => { changes += 1; });
out.linked = {
  stored: p.store.get("waitr-key"), input: p.input.value, replaced: p.replaced,
  href: window.location.href, path: auth("/sparql"), absolute: auth("http://127.0.0.1:8000/x"),
  otherHost: auth("https://example.org/sparql"), otherPort: auth("http://127.0.0.1:8001/sparql"),
};
p.input.change("  xyz ");
out.changed = { stored: p.store.get("waitr-key"), changes, path: auth("/v1/waypoints") };
p.input.change("   ");
out.cleared = { stored: p.store.get("waitr-key"), changes, path: auth("/v1/waypoints") };

p = page("http://127.0.0.1:8000/#other=1", { "waitr-key": "kept" });
auth = apiKey(p.input);
out.kept = {
  input: p.input.value, replaced: p.replaced, href: window.location.href, path: auth("/"),
};
p.input.change("new");
out.keptChanged = { stored: p.store.get("waitr-key"), path: auth("/") };

p = page("http://127.0.0.1:8000/", {});
auth = apiKey(p.input);
out.none = { input: p.input.value, path: auth("/") };
console.log(JSON.stringify(out));
"""


def test_the_shared_script_under_node(tmp_path):
    if not shutil.which("node"):
        pytest.skip("no node on PATH")
    module = tmp_path / "apikey.mjs"  # an ES module whatever package.json says
    shutil.copy(SCRIPT, module)
    driver = tmp_path / "driver.mjs"
    driver.write_text(DRIVER)
    done = subprocess.run(
        ["node", str(driver), str(module)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    bearer = {"Authorization": "Bearer abc"}
    # The link's key is kept, shown, sent to this origin only, and taken out of the address.
    assert out["linked"] == {
        "stored": "abc",
        "input": "abc",
        "replaced": ["/sparql?run=1"],
        "href": "http://127.0.0.1:8000/sparql?run=1",
        "path": bearer,
        "absolute": bearer,
        "otherHost": {},
        "otherPort": {},
    }
    # A typed key is kept trimmed, and the page hears of it; a blank one sends nothing.
    assert out["changed"] == {
        "stored": "xyz",
        "changes": 1,
        "path": {"Authorization": "Bearer xyz"},
    }
    assert out["cleared"] == {"stored": "", "changes": 2, "path": {}}
    # Without #key= the tab's key stands and the address is left alone.
    assert out["kept"] == {
        "input": "kept",
        "replaced": [],
        "href": "http://127.0.0.1:8000/#other=1",
        "path": {"Authorization": "Bearer kept"},
    }
    assert out["keptChanged"] == {"stored": "new", "path": {"Authorization": "Bearer new"}}
    assert out["none"] == {"input": "", "path": {}}


def test_both_pages_import_the_one_script():
    sparql = yasgui_page("/sparql")
    assert '<script type="module">\nimport { apiKey } from "/static/apikey.js";' in sparql
    assert 'id="waitr-key"' in sparql
    page = map_page()
    assert '<script type="module" src="/static/map/map.js"></script>' in page
    assert 'id="key"' in page
    script = (STATIC / "map" / "map.js").read_text()
    # ../apikey.js from /static/map/map.js is /static/apikey.js.
    assert re.search(r'^import \{ apiKey \} from "\.\./apikey\.js";$', script, re.M)
    # No page keeps a copy of its own.
    for text in (sparql, script):
        assert not re.search(r'sessionStorage\.\w+\("waitr-key"', text)
        assert '.get("key")' not in text and "replaceState" not in text
        assert "Bearer" not in text


def test_the_script_is_served_as_javascript(tmp_path):
    # Browsers run a module only if it comes as JavaScript.
    with LiveServer(create_app(make_settings(tmp_path, store_url="memory:"))) as live:
        served = httpx.get(live.url + "/static/apikey.js")
        assert served.status_code == 200
        assert served.headers["content-type"].split(";")[0] == "text/javascript"
        assert served.text == SCRIPT.read_text()
