"""The live map at /: Leaflet (vendored under /static/leaflet) over the feature endpoints."""

from html import escape
from string import Template

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from app.api.html import json_for_script
from app.planning.models import PlannerName

router = APIRouter(tags=["map"])

PAGE = Template("""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>WAITR-KG live map</title>
<link rel="icon" href="$static/map/icon.svg" type="image/svg+xml">
<link rel="stylesheet" href="$static/leaflet/leaflet.css">
<link rel="stylesheet" href="$static/map/map.css">
</head>
<body>
<aside id="panel">
  <header>
    <h1><img src="$static/map/icon.svg" alt="" width="22" height="22"> WAITR-KG live map</h1>
    <p>AUV routes over the knowledge graph of a changing Gulf of Mexico. Data from
    <code>/v1</code>; queries at <a href="/sparql">/sparql</a>,
    API at <a href="/docs">/docs</a>.</p>
    <label class="row">API key
      <input id="key" type="password" autocomplete="off" spellcheck="false"
             placeholder="only when the service has keys"></label>
  </header>
  <div id="messages" role="status" aria-live="polite"></div>

  <section id="data">
    <h2>Data</h2>
    <label class="row">Data set <select id="dataset"></select></label>
    <div id="frame-box">
      <div class="row"><span>Frame <b id="frame-label">–</b></span>
        <span id="frame-time" class="muted">loading…</span></div>
      <input id="frame" type="range" min="0" max="0" value="0" step="1" disabled
             aria-label="time frame">
    </div>
    <p id="counts" class="muted"></p>
  </section>

  <section id="plan">
    <h2>Ask for a plan</h2>
    <p class="hint">Click the sea to place an agent; drag it to move it.</p>
    <table id="agents">
      <thead><tr><th></th><th>id</th><th>lat</th><th>lon</th><th>m/s</th><th></th></tr></thead>
      <tbody></tbody>
    </table>
    <div class="row buttons">
      <button type="button" id="add-agent">Add agent</button>
      <button type="button" id="clear-agents" class="quiet">Clear</button>
    </div>
    <div class="grid">
      <label>Planner <select id="planner">$planner_options</select></label>
      <label>Horizon (frames) <input id="horizon" type="number" min="1" max="$max_horizon"
                            value="$horizon"></label>
    </div>
    <label class="row">Events to cover <select id="target">
      <option value="waypoints">near the top waypoints</option>
      <option value="all">all events</option></select></label>
    <label class="check"><input id="from-frame" type="checkbox"> start at the slider's frame
      (else the current one)</label>
    <label class="check"><input id="reserve" type="checkbox"> hold the waypoints
      (reservations; needs the planner role)</label>
    <div class="row buttons">
      <button type="button" id="submit" class="primary">Plan</button>
    </div>
    <div id="summary"></div>
  </section>

  <section id="plans-box">
    <h2>Plans on the map</h2>
    <ul id="plans"></ul>
    <div class="row">
      <input id="plan-id" placeholder="plan id" spellcheck="false" aria-label="plan id">
      <button type="button" id="load-plan">Load</button>
    </div>
    <div class="row buttons">
      <button type="button" id="find-held" class="quiet">Plans holding waypoints now…</button>
    </div>
    <ul id="held"></ul>
  </section>

  <section id="compare-box">
    <h2>WAITR and greedy</h2>
    <p class="hint">The paper's protocol on this data set with the form's number of agents
    (at least 1, at most 10), horizon and events to cover, and the optimum (solved in the
    background).</p>
    <button type="button" id="compare">Compare WAITR and greedy</button>
    <div id="comparison"></div>
  </section>
</aside>
<main id="map" data-state="loading"></main>
<script id="waitr-config" type="application/json">$config</script>
<script src="$static/leaflet/leaflet.js"></script>
<script type="module" src="$static/map/map.js"></script>
</body>
</html>
""")


# What the page may load: its own scripts, styles, data and images only. No inline script runs
# (its settings are a JSON block, which no browser executes); Leaflet positions its panes and
# markers with inline styles, and swaps in a data: GIF for images it drops.
CONTENT_SECURITY_POLICY = "; ".join(
    [
        "default-src 'self'",
        "script-src 'self'",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data:",
        "connect-src 'self'",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'none'",
        "frame-ancestors 'none'",
    ]
)


# The planners a map user picks from; the oracle (a MILP) is left to the API and the CLI.
MAP_PLANNERS = [p for p in PlannerName.__args__ if p != "oracle"]


def map_page(
    *,
    static: str = "/static",
    horizon: int = 6,
    max_horizon: int = 48,
    max_agents: int = 50,
    radius_km: float = 55.6,
) -> str:
    """The HTML of the live map; its script reads the settings from a JSON block."""
    config = {
        "horizon": horizon,
        "maxHorizon": max_horizon,
        "maxAgents": max_agents,
        "radiusKm": radius_km,
        "planners": MAP_PLANNERS,
    }
    options = "".join(f'<option value="{escape(p)}">{escape(p)}</option>' for p in MAP_PLANNERS)
    return PAGE.substitute(
        static=escape(static.rstrip("/"), quote=True),
        planner_options=options,
        horizon=int(horizon),
        max_horizon=int(max_horizon),
        config=json_for_script(config),
    )


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def live_map(request: Request) -> HTMLResponse:
    """The live map: public, for the data it loads carries the page's key itself."""
    settings = request.app.state.settings
    return HTMLResponse(
        map_page(
            horizon=min(settings.horizon, settings.max_horizon),
            max_horizon=settings.max_horizon,
            max_agents=settings.max_agents,
            radius_km=settings.observation_radius_km,
        ),
        headers={"Content-Security-Policy": CONTENT_SECURITY_POLICY},
    )
