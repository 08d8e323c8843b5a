"""The analysts' HTML page for /sparql: YASGUI (vendored under /static/yasgui) and example tabs."""

from html import escape
from string import Template

from app.api.html import json_for_script
from app.kg.examples import EXAMPLE_QUERIES

PAGE = Template("""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>WAITR-KG SPARQL</title>
<link rel="stylesheet" href="$static/yasgui/yasgui.min.css">
<style>
  body { margin: 0; font-family: system-ui, sans-serif; color: #1d2733; }
  header { padding: 0.8rem 1.2rem 0.4rem; border-bottom: 1px solid #d6dde4; }
  header h1 { margin: 0 0 0.3rem; font-size: 1.25rem; }
  header p { margin: 0.25rem 0; max-width: 70rem; line-height: 1.4; font-size: 0.92rem; }
  header code { background: #eef2f5; padding: 0 0.2rem; border-radius: 3px; }
  #yasgui { padding: 0 0.5rem; }
  #waitr-key { width: 22rem; font-family: monospace; }
</style>
</head>
<body>
<header>
  <h1>WAITR-KG SPARQL endpoint</h1>
  <p>The SPARQL 1.1 endpoint at <code>$endpoint_text</code> queries the knowledge graph:
  data sets, time frames, events, hazards, waypoints and edges from the ingest, and the plans
  and reservations of the planner, with their PROV-O provenance. Send a query by GET
  (<code>?query=</code>) or POST (form-encoded or <code>application/sparql-query</code>);
  results come as SPARQL JSON, XML, CSV or TSV, graphs as Turtle and other RDF formats.</p>
  <p>The default graph is the union of all named graphs, unless a query names its own with
  <code>FROM</code> / <code>FROM NAMED</code>. Use <code>GRAPH</code> to read one of them:
  <code>graph/static/{dataset}</code>,
  <code>graph/frame/{dataset}/{start, as 20240101T0000Z}</code>,
  <code>graph/temporal/{dataset}</code>, <code>graph/prov</code>,
  <code>graph/plan/{id}</code> and the ontology in <code>graph/tbox</code>
  (terms under <code>waitr:</code>).</p>
  <p>Limits: $limits
  Federated queries (<code>SERVICE</code>) are refused. Each tab below is an example to run
  (Ctrl-Enter) and edit; edits are not kept when the page is reloaded, so use a tab's share
  link to keep one.</p>
  <p><label>API key (analyst or above, when the service has keys):
  <input id="waitr-key" type="password" autocomplete="off" spellcheck="false"></label>
  kept in this browser tab only.</p>
</header>
<div id="yasgui"></div>
<script id="waitr-examples" type="application/json">$examples</script>
<script src="$static/yasgui/yasgui.min.js"></script>
<script type="module">
import { apiKey } from $apikey_js;

(function () {
  "use strict";
  var examples = JSON.parse(document.getElementById("waitr-examples").textContent);
  // An endpoint given as a path still needs a full URL for YASGUI's share links.
  var endpoint = new URL(examples.endpoint, window.location.href).href;
  // The property and class completers ask Linked Open Vocabularies on the internet; keep the
  // bundled prefix list and the query's own variables. Yasqe merges its defaults into every
  // editor's configuration, so they are changed here rather than passed in.
  Yasgui.Yasqe.defaults.autocompleters = ["variables", "prefixes"];
  // The API key (static/apikey.js): typed in, or handed over in the link's #key= fragment.
  var authorizationFor = apiKey(document.getElementById("waitr-key"));
  // The key goes to the selected tab's endpoint only if that is this page's own origin.
  function authorization() {
    var tab = yasgui && yasgui.getTab();
    return authorizationFor((tab && tab.getEndpoint()) || endpoint);
  }
  // A share link carries a tab's request headers: keep the key out of it.
  function withoutHeaders(link) {
    var url = new URL(link, window.location.href);
    [url.searchParams].concat(url.hash ? [new URLSearchParams(url.hash.slice(1))] : [])
      .forEach(function (params, i) {
        params.delete("headers");
        if (i === 1) url.hash = params.toString();
      });
    return url.toString();
  }
  var shareLink = Yasgui.Tab.prototype.getShareableLink;
  Yasgui.Tab.prototype.getShareableLink = function (base) {
    return withoutHeaders(shareLink.call(this, base));
  };
  var shareObject = Yasgui.Tab.prototype.getShareObject;
  Yasgui.Tab.prototype.getShareObject = function () {
    var config = shareObject.call(this);
    delete config.headers;
    return config;
  };
  var yasgui = new Yasgui(document.getElementById("yasgui"), {
    persistenceId: null,
    autoAddOnInit: false,
    copyEndpointOnNewTab: false,
    requestConfig: {
      endpoint: endpoint,
      method: "POST",
      acceptHeaderSelect: "application/sparql-results+json",
      acceptHeaderGraph: "text/turtle",
      headers: authorization
    },
    endpointCatalogueOptions: {
      getData: function () { return [{ endpoint: endpoint }]; },
      keys: []
    }
  });
  // A shared link (in the URL) opens its own tab first; the examples then come after it.
  var shared = yasgui.getTab() !== undefined;
  examples.tabs.forEach(function (tab, i) {
    yasgui.addTab(!shared && i === 0, {
      name: tab.title,
      yasqe: { value: tab.query },
      requestConfig: { endpoint: endpoint, headers: authorization }
    });
  });
  // ?run=1 runs the selected tab at once (for links into the page, and for tests).
  if (!shared && new URLSearchParams(window.location.search).get("run") === "1") {
    yasgui.getTab().query().catch(function () {});
  }
  window.waitrYasgui = yasgui;
})();
</script>
</body>
</html>
""")


def _limits(timeout_s: float | None, max_rows: int | None) -> str:
    """The sentence on query limits, with the numbers where the caller knows them."""
    if timeout_s is None or max_rows is None:
        return "a query may run for a limited time only and return a limited number of rows."
    return f"a query may run for at most {timeout_s:g} s and return at most {max_rows:,} rows."


def yasgui_page(
    endpoint: str,
    *,
    static: str = "/static",
    timeout_s: float | None = None,
    max_rows: int | None = None,
) -> str:
    """The HTML page of /sparql: YASGUI on endpoint, with one tab per example query."""
    examples = {
        "endpoint": endpoint,
        "tabs": [{"title": title, "query": query} for title, query in EXAMPLE_QUERIES],
    }
    return PAGE.substitute(
        static=escape(static.rstrip("/"), quote=True),
        endpoint_text=escape(endpoint),
        limits=escape(_limits(timeout_s, max_rows)),
        examples=json_for_script(examples),
        apikey_js=json_for_script(f"{static.rstrip('/')}/apikey.js"),
    )
