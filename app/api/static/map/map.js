// The live map at /: data sets, frames, waypoints, hazards and event cells from /v1, plans asked
// for with the form and drawn per agent, and the WAITR vs greedy comparison with its optimum.
// Plain Leaflet, no build step; every request goes to this page's own origin. An ES module, for
// the API key's handling that it shares with the SPARQL page.
import { apiKey } from "../apikey.js";

(function () {
  "use strict";

  var config = JSON.parse(document.getElementById("waitr-config").textContent);
  var GEOJSON = "application/geo+json";
  // Path colours, one per agent id: dark enough for the pale sea, none of them the hazards' red
  // or the active waypoints' green.
  var PALETTE = ["#7b2cbf", "#c2185b", "#1d3557", "#e76f51", "#00838f", "#8a5a00", "#3a0ca3", "#d81b60"];
  var STORED_PLANS = "waitr-map-plans";
  var mapElement = document.getElementById("map");
  var $ = function (id) { return document.getElementById(id); };

  var state = {
    dataset: null,       // the selected data set's name (null: the service's default)
    datasets: [],        // features of /v1/datasets
    frames: [],          // features of /v1/frames
    frame: 0,            // the frame index shown
    loadToken: 0,        // drops answers to a frame the slider has already left
    plans: [],           // {id, plan, layer, nowCircles, visible}
    agents: [],          // the form's rows: {id, lat, lon, speed, marker}
    colours: {}          // agent id -> colour
  };

  // ---- the API key, as the SPARQL page keeps it (static/apikey.js); a new key reloads ----
  var authorization = apiKey($("key"), loadAll);

  function ApiError(status, code, message, details) {
    this.status = status;
    this.code = code;
    this.message = message;
    this.details = details;
  }

  // A request to this service: the parsed body, or an ApiError with the error body's message.
  function api(path, options) {
    options = options || {};
    var headers = { Accept: options.accept || "application/json" };
    Object.assign(headers, authorization(path));
    var init = { method: options.method || "GET", headers: headers };
    if (options.body !== undefined) {
      headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(options.body);
    }
    return fetch(path, init).then(function (response) {
      return response.text().then(function (text) {
        var data = null;
        try { data = text ? JSON.parse(text) : null; } catch (e) { data = null; }
        if (!response.ok) {
          var error = (data && data.error) || {};
          throw new ApiError(response.status, error.code || "http_" + response.status,
            error.message || (text || response.statusText).slice(0, 300), error.details);
        }
        return data;
      });
    }, function (reason) {
      throw new ApiError(0, "network", "the service did not answer (" + reason.message + ")");
    });
  }

  function query(params) {
    var search = new URLSearchParams();
    Object.keys(params).forEach(function (name) {
      if (params[name] !== null && params[name] !== undefined) search.set(name, params[name]);
    });
    var text = search.toString();
    return text ? "?" + text : "";
  }

  // ---- messages: one per topic, replaced when the topic speaks again, gone when it succeeds ----
  var messages = {};
  function say(topic, text, kind) {
    clearMessage(topic);
    var box = document.createElement("div");
    box.className = "message " + (kind || "error");
    box.dataset.topic = topic;
    var span = document.createElement("span");
    span.textContent = text;
    var close = document.createElement("button");
    close.type = "button";
    close.textContent = "×";
    close.title = "dismiss";
    close.addEventListener("click", function () { clearMessage(topic); });
    box.appendChild(span);
    box.appendChild(close);
    $("messages").appendChild(box);
    messages[topic] = box;
  }
  function clearMessage(topic) {
    if (messages[topic]) {
      messages[topic].remove();
      delete messages[topic];
    }
  }
  function failed(topic, what, error) {
    var text = what + ": " + (error && error.message ? error.message : String(error));
    if (error && error.status === 401) text += " (enter an API key above)";
    if (error && error.status === 403) text += " (this key's role may not do that)";
    say(topic, text, error && error.status === 404 && !error.details ? "notice" : "error");
  }

  // ---- formatting ----
  var DAYS = ["Sun", "Mon", "Tue", "Wed", "Thu", "Fri", "Sat"];
  function when(iso) {
    if (!iso) return "–";
    var d = new Date(iso);
    if (isNaN(d)) return String(iso);
    return DAYS[d.getUTCDay()] + " " + d.toISOString().slice(0, 16).replace("T", " ") + " UTC";
  }
  function number(value, digits) {
    if (value === null || value === undefined || isNaN(value)) return "–";
    return Number(value).toLocaleString("en", {
      maximumFractionDigits: digits === undefined ? 1 : digits,
      minimumFractionDigits: 0
    });
  }
  function shortIri(iri) {
    if (!iri) return "";
    var parts = String(iri).split("/");
    return parts.slice(-2).join("/");
  }
  // Text as HTML that shows it literally: every value from the API or the user that goes into
  // Leaflet's tooltips and popups (which take HTML strings) passes through here.
  var ESCAPES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
  function esc(value) {
    if (value === null || value === undefined) return "";
    return String(value).replace(/[&<>"']/g, function (c) { return ESCAPES[c]; });
  }
  function element(tag, attrs, children) {
    var node = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (name) {
      if (name === "text") node.textContent = attrs[name];
      else if (name === "className") node.className = attrs[name];
      else node.setAttribute(name, attrs[name]);
    });
    (children || []).forEach(function (child) {
      node.appendChild(typeof child === "string" ? document.createTextNode(child) : child);
    });
    return node;
  }
  function colourOf(agentId) {
    if (!state.colours[agentId]) {
      state.colours[agentId] = PALETTE[Object.keys(state.colours).length % PALETTE.length];
    }
    return state.colours[agentId];
  }

  // ---- the map: a plain sea, the vendored coastline, a graticule; no tiles ----
  var map = L.map(mapElement, {
    center: [25.0, -88.5],
    zoom: 6,
    minZoom: 4,
    maxZoom: 11,
    maxBounds: [[10, -106], [40, -68]],
    worldCopyJump: false
  });
  window.waitrMap = map;
  map.attributionControl.setPrefix("Leaflet");
  map.attributionControl.addAttribution("Coastline: Natural Earth (world-atlas)");
  L.control.scale({ imperial: false, position: "bottomleft" }).addTo(map);

  // Panes, bottom to top: hazards (under the land: a hazard region's outline may cross the
  // coast, the current it stands for does not), land, event cells (canvas, thousands of them),
  // waypoints, plans.
  [["hazards", 290], ["land", 300], ["cells", 360], ["waypoints", 420], ["plans", 450]].forEach(function (pane) {
    map.createPane(pane[0]).style.zIndex = pane[1];
  });
  var renderers = {
    land: L.svg({ pane: "land" }),
    cells: L.canvas({ pane: "cells" }),
    hazards: L.svg({ pane: "hazards" }),
    waypoints: L.svg({ pane: "waypoints" }),
    plans: L.svg({ pane: "plans" })
  };

  var graticule = L.layerGroup().addTo(map);
  for (var lon = -105; lon <= -70; lon += 5) {
    L.polyline([[10, lon], [40, lon]], { renderer: renderers.land, color: "#9fbdd0", weight: 0.7,
      interactive: false }).addTo(graticule);
  }
  for (var lat = 10; lat <= 40; lat += 5) {
    L.polyline([[lat, -106], [lat, -68]], { renderer: renderers.land, color: "#9fbdd0", weight: 0.7,
      interactive: false }).addTo(graticule);
  }
  for (var glon = -100; glon <= -75; glon += 5) {
    for (var glat = 15; glat <= 35; glat += 5) {
      L.marker([glat, glon], {
        interactive: false,
        keyboard: false,
        pane: "land",
        icon: L.divIcon({ className: "graticule-label", iconSize: [60, 12], iconAnchor: [-3, 13],
          html: Math.abs(glat) + "°N " + Math.abs(glon) + "°W" })
      }).addTo(graticule);
    }
  }

  var land = L.layerGroup().addTo(map);
  api("/static/map/coastline/gulf.geojson").then(function (coast) {
    L.geoJSON(coast, {
      renderer: renderers.land,
      interactive: false,
      style: { color: "#8d9aa5", weight: 1, fillColor: "#efe9dc", fillOpacity: 1 }
    }).addTo(land);
  }, function (error) { failed("coast", "the coastline did not load", error); });

  var layers = {
    events: L.layerGroup().addTo(map),
    hazards: L.layerGroup().addTo(map),
    waypoints: L.layerGroup().addTo(map),
    plans: L.layerGroup().addTo(map)
  };
  L.control.layers(null, {
    "Event cells": layers.events,
    "Hazard cells": layers.hazards,
    "Waypoints": layers.waypoints,
    "Plans": layers.plans,
    "Graticule": graticule
  }, { position: "topright", collapsed: false }).addTo(map);

  // The frame badge: which time the map shows, readable in a screenshot without the panel.
  var badge = L.control({ position: "topleft" });
  badge.onAdd = function () {
    var div = L.DomUtil.create("div", "frame-badge");
    div.id = "frame-badge";
    div.textContent = "loading…";
    return div;
  };
  badge.addTo(map);

  var legend = L.control({ position: "bottomright" });
  legend.onAdd = function () {
    var div = L.DomUtil.create("div", "legend");
    function dot(fill, stroke, r, dash) {
      return '<svg width="22" height="14"><circle cx="11" cy="7" r="' + r + '" fill="' + fill +
        '" stroke="' + stroke + '" stroke-width="1.5"' + (dash ? ' stroke-dasharray="2 2"' : "") +
        "/></svg>";
    }
    div.innerHTML = "<b>Legend</b>" +
      dot("#2b8a3e", "#14451f", 5) + "waypoint, active (events in range)<br>" +
      dot("#ffffff", "#7d8a96", 5, true) + "waypoint, inactive<br>" +
      '<svg width="22" height="14"><rect x="2" y="2" width="18" height="10" fill="rgba(229,56,59,0.35)" ' +
      'stroke="#c1121f" stroke-width="1.5" stroke-dasharray="4 2"/></svg>hazard region (strong current)<br>' +
      dot("rgba(244,161,0,0.85)", "none", 3) + "event cell<br>" +
      '<svg width="22" height="14"><line x1="1" y1="7" x2="21" y2="7" stroke="#7b2cbf" ' +
      'stroke-width="4"/><circle cx="11" cy="7" r="4" fill="#fff" stroke="#7b2cbf" ' +
      'stroke-width="2"/></svg>plan path, step (label: frame)<br>' +
      '<svg width="22" height="14"><circle cx="11" cy="7" r="6" fill="rgba(123,44,191,0.15)" ' +
      'stroke="#7b2cbf" stroke-width="1.5"/></svg>observation radius at the frame<br>' +
      '<span class="key" style="background:#efe9dc;border:1px solid #8d9aa5"></span>land' +
      ' &nbsp;<span class="key" style="background:#cfe3ef;border:1px solid #9fbdd0"></span>sea';
    return div;
  };
  legend.addTo(map);

  // ---- data sets and frames ----
  function loadAll() {
    return loadDatasets().then(loadFrames).then(function () {
      return showFrame(state.frame);
    }).then(function () {
      mapElement.dataset.state = "ready";
    });
  }

  function loadDatasets() {
    return api("/v1/datasets").then(function (body) {
      clearMessage("datasets");
      state.datasets = body.features || [];
      var select = $("dataset");
      select.innerHTML = "";
      state.datasets.forEach(function (feature) {
        var p = feature.properties || {};
        var label = p.name + " · " + number(p.frames, 0) + " frames" + (p.plannable ? "" : " (not plannable)");
        select.appendChild(element("option", { value: p.name, text: label }));
      });
      if (!state.datasets.length) {
        select.appendChild(element("option", { value: "", text: "no data ingested yet" }));
      }
    }, function (error) {
      failed("datasets", "the data sets are unavailable", error);
    });
  }

  function loadFrames() {
    return api("/v1/frames" + query({ dataset: state.dataset })).then(function (body) {
      clearMessage("frames");
      state.dataset = body.dataset || state.dataset;
      state.frames = (body.features || []).slice().sort(function (a, b) {
        return a.properties.index - b.properties.index;
      });
      var current = state.frames.filter(function (f) { return f.properties.current; })[0];
      state.frame = current ? current.properties.index : 0;
      if (state.dataset) $("dataset").value = state.dataset;
      var slider = $("frame");
      slider.max = Math.max(state.frames.length - 1, 0);
      slider.value = state.frame;
      slider.disabled = state.frames.length < 2;
    }, function (error) {
      state.frames = [];
      $("frame").disabled = true;
      failed("frames", "the frames are unavailable, only frame 0 is shown", error);
    });
  }

  function frameFeature(index) {
    return state.frames.filter(function (f) { return f.properties.index === index; })[0];
  }

  function frameText(index) {
    var feature = frameFeature(index);
    if (!feature) return { label: String(index), time: "" };
    var p = feature.properties;
    return {
      label: index + " of " + (state.frames.length - 1),
      time: when(p.start) + (p.current ? " · now" : "")
    };
  }

  function showFrameLabel(index) {
    var text = frameText(index);
    $("frame-label").textContent = text.label;
    $("frame-time").textContent = text.time;
    var feature = frameFeature(index);
    var badgeBox = $("frame-badge");
    badgeBox.textContent = "";
    badgeBox.appendChild(element("b", { text: state.dataset || "" }));
    badgeBox.appendChild(document.createTextNode(" · frame " + index +
      (feature ? " · " + when(feature.properties.start) : "")));
  }

  // Loads and draws one frame's waypoints, hazards and events; each may fail on its own.
  function showFrame(index) {
    state.frame = index;
    var token = ++state.loadToken;
    mapElement.dataset.loading = "true";
    showFrameLabel(index);
    var params = { dataset: state.dataset, frame: index };
    var counts = {};
    var jobs = [
      api("/v1/waypoints" + query(params), { accept: GEOJSON }).then(function (body) {
        if (token !== state.loadToken) return;
        clearMessage("waypoints");
        if (!state.dataset && body.dataset) state.dataset = body.dataset;
        drawWaypoints(body.features || []);
        counts.waypoints = body.features.length;
        counts.active = body.features.filter(function (f) { return f.properties.active; }).length;
      }, function (error) {
        if (token !== state.loadToken) return;
        layers.waypoints.clearLayers();
        mapElement.dataset.waypoints = "0";
        failed("waypoints", "the waypoints are unavailable", error);
      }),
      cells("/v1/hazards", "hazards", token, params, counts),
      cells("/v1/events", "events", token, params, counts)
    ];
    return Promise.all(jobs).then(function () {
      if (token !== state.loadToken) return;
      var parts = [];
      if (counts.waypoints !== undefined) {
        parts.push(counts.waypoints + " waypoints (" + counts.active + " active)");
      }
      if (counts.hazards !== undefined) parts.push(number(counts.hazards, 0) + " hazard cells");
      if (counts.events !== undefined) parts.push(number(counts.events, 0) + " event cells");
      $("counts").textContent = parts.join(" · ");
      updatePlanFrame();
      mapElement.dataset.frame = String(index);
      mapElement.dataset.loading = "false";
    });
  }

  function cells(path, kind, token, params, counts) {
    var limit = 5000;
    return api(path + query({ dataset: params.dataset, frame: params.frame, limit: limit }),
      { accept: GEOJSON }).then(function (body) {
      if (token !== state.loadToken) return;
      clearMessage(kind);
      var features = body.features || [];
      counts[kind] = features.length;
      if (body.truncated) {
        say(kind, "showing the first " + features.length + " " + kind + " of this frame", "notice");
      }
      if (kind === "hazards") drawHazards(features);
      else drawEvents(features);
    }, function (error) {
      if (token !== state.loadToken) return;
      layers[kind].clearLayers();
      mapElement.dataset[kind] = "0";
      failed(kind, "the " + kind + " are unavailable", error);
    });
  }

  // Event cells: thousands of them, on a canvas; the stronger the event, the less transparent.
  function drawEvents(features) {
    layers.events.clearLayers();
    var values = features.map(function (f) { return Math.abs(Number(f.properties.value)) || 0; });
    var top = Math.max.apply(null, values.concat([1e-9]));
    features.forEach(function (feature, i) {
      var c = feature.geometry && feature.geometry.coordinates;
      if (!c) return;
      L.circleMarker([c[1], c[0]], {
        renderer: renderers.cells, radius: 2.6, stroke: false, interactive: false,
        fillColor: "#f4a100", fillOpacity: 0.35 + 0.55 * (values[i] / top)
      }).addTo(layers.events);
    });
    mapElement.dataset.events = String(layers.events.getLayers().length);
  }

  // Hazards: the region's outline where the graph records one (WKT), else its centre.
  function drawHazards(features) {
    layers.hazards.clearLayers();
    features.forEach(function (feature) {
      var p = feature.properties || {};
      var severity = clamp(p.severity, 0, 1);
      var rings = p.wkt ? wktPolygons(p.wkt) : null;
      var c = feature.geometry && feature.geometry.coordinates;
      var shape;
      if (rings && rings.length) {
        shape = L.polygon(rings, { renderer: renderers.hazards, color: "#c1121f", weight: 1.5,
          dashArray: "6 4", fillColor: "#e5383b", fillOpacity: 0.1 + 0.22 * severity,
          className: "waitr-hazard" });
      } else if (c) {
        shape = L.circleMarker([c[1], c[0]], { renderer: renderers.hazards, radius: 4, stroke: false,
          fillColor: "#d62828", fillOpacity: 0.3 + 0.6 * severity, className: "waitr-hazard" });
      } else {
        return;
      }
      shape.bindTooltip(hazardTooltip(p, severity), { sticky: true });
      shape.addTo(layers.hazards);
    });
    mapElement.dataset.hazards = String(layers.hazards.getLayers().length);
  }

  // A hazard's tooltip (HTML): its kind in words, its severity and extent.
  function hazardTooltip(p, severity) {
    var kind = String(p.kind || "").replace(/Hazard$/, " hazard").replace(/([a-z])([A-Z])/g, "$1 $2").toLowerCase();
    var lines = ["<b>Hazard</b> " + esc(kind), "severity " + esc(number(severity, 2))];
    if (p.max_speed_mps !== undefined) lines.push("strongest current " + esc(number(p.max_speed_mps, 2)) + " m/s");
    if (p.cell_count !== undefined) lines.push(esc(number(p.cell_count, 0)) + " grid cells");
    return lines.join("<br>");
  }

  // POLYGON / MULTIPOLYGON WKT as Leaflet [lat, lon] rings; null for anything else.
  function wktPolygons(wkt) {
    var text = String(wkt).trim();
    if (!/^(MULTI)?POLYGON\s*\(/i.test(text)) return null;
    var polygons = [];
    var parts = text.replace(/^(MULTI)?POLYGON\s*/i, "").split(/\)\s*\)\s*,\s*\(\s*\(/);
    parts.forEach(function (part) {
      var rings = part.replace(/[()]/g, " ").length ? part.split(/\)\s*,\s*\(/) : [];
      polygons.push(rings.map(function (ring) {
        return ring.replace(/[()]/g, "").split(",").map(function (pair) {
          var xy = pair.trim().split(/\s+/).map(Number);
          return [xy[1], xy[0]];
        }).filter(function (ll) { return !isNaN(ll[0]) && !isNaN(ll[1]); });
      }));
    });
    return polygons.length === 1 ? polygons[0] : polygons;
  }

  function clamp(value, low, high) {
    var v = Number(value);
    if (isNaN(v)) return low;
    return Math.min(high, Math.max(low, v));
  }

  function drawWaypoints(features) {
    layers.waypoints.clearLayers();
    features.forEach(function (feature) {
      var c = feature.geometry.coordinates;
      var p = feature.properties;
      var active = p.active;
      var style = active === false
        ? { color: "#7d8a96", fillColor: "#ffffff", fillOpacity: 0.9, dashArray: "2 2" }
        : { color: "#14451f", fillColor: "#2b8a3e", fillOpacity: 0.9 };
      style.renderer = renderers.waypoints;
      style.radius = p.rank <= 5 ? 6.5 : 5;
      style.weight = 1.5;
      style.className = "waitr-waypoint" + (active === false ? " inactive" : " active");
      var marker = L.circleMarker([c[1], c[0]], style).addTo(layers.waypoints);
      marker.bindTooltip(waypointTooltip(p), { direction: "top", offset: [0, -6] });
    });
    mapElement.dataset.waypoints = String(features.length);
  }

  // A waypoint's tooltip (HTML): its rank, whether active, its scores and IRI.
  function waypointTooltip(p) {
    var active = p.active;
    return [
      "<b>Waypoint #" + esc(p.rank) + "</b> " + (active === false ? "inactive" : active ? "active" : ""),
      "events in range: " + esc(number(p.event_density, 0)),
      "hazard severity: " + esc(number(p.hazard_severity, 2)),
      "PR " + esc(number(p.pr_score, 3)) + " · WPR " + esc(number(p.wpr_score, 3)),
      "<small>" + esc(shortIri(p.iri)) + "</small>"
    ].join("<br>");
  }

  $("dataset").addEventListener("change", function (event) {
    state.dataset = event.target.value || null;
    loadFrames().then(function () { return showFrame(state.frame); });
  });

  var slideTimer = null;
  $("frame").addEventListener("input", function (event) {
    var index = Number(event.target.value);
    showFrameLabel(index);
    clearTimeout(slideTimer);
    // While dragging: the label at once, the data once the thumb rests.
    slideTimer = setTimeout(function () { showFrame(index); }, 150);
  });

  // ---- the form's agents: click the map to place one, drag its pin to move it ----
  function agentIcon(agent, index) {
    return L.divIcon({
      className: "",
      iconSize: [18, 18],
      iconAnchor: [9, 9],
      html: '<div class="agent-pin" style="background:' + esc(colourOf(agent.id)) + '">' + (index + 1) + "</div>"
    });
  }

  function addAgent(latlng) {
    if (state.agents.length >= config.maxAgents) {
      say("agents", "at most " + config.maxAgents + " agents in one plan", "notice");
      return;
    }
    var n = state.agents.length + 1;
    var used = state.agents.map(function (a) { return a.id; });
    while (used.indexOf("auv-" + n) !== -1) n += 1;
    var agent = { id: "auv-" + n, lat: round(latlng.lat), lon: round(latlng.lng), speed: 1.0 };
    agent.marker = L.marker([agent.lat, agent.lon], { draggable: true, title: agent.id, autoPan: true })
      .addTo(map);
    agent.marker.on("dragend", function () {
      var p = agent.marker.getLatLng();
      agent.lat = round(p.lat);
      agent.lon = round(p.lng);
      renderAgents();
    });
    state.agents.push(agent);
    renderAgents();
  }

  // 0.01 degree is about 1 km: finer than a click on the map.
  function round(value) { return Math.round(value * 100) / 100; }

  function renderAgents() {
    var body = $("agents").querySelector("tbody");
    body.innerHTML = "";
    if (!state.agents.length) {
      body.appendChild(element("tr", { className: "empty" },
        [element("td", { colspan: "6", text: "no agents yet: click the sea on the map" })]));
    }
    state.agents.forEach(function (agent, index) {
      agent.marker.setIcon(agentIcon(agent, index));
      agent.marker.setLatLng([agent.lat, agent.lon]);
      var swatch = element("span", { className: "swatch", style: "background:" + colourOf(agent.id) });
      function field(name, attrs) {
        var input = element("input", attrs);
        input.value = agent[name];
        input.addEventListener("change", function () {
          agent[name] = name === "id" ? input.value.trim() : Number(input.value);
          renderAgents();
        });
        return element("td", {}, [input]);
      }
      var remove = element("button", { type: "button", className: "remove", title: "remove", text: "×" });
      remove.addEventListener("click", function () {
        map.removeLayer(agent.marker);
        state.agents.splice(state.agents.indexOf(agent), 1);
        renderAgents();
      });
      body.appendChild(element("tr", { "data-agent": agent.id }, [
        element("td", {}, [swatch]),
        field("id", { "aria-label": "agent id", spellcheck: "false" }),
        field("lat", { type: "number", step: "0.01", min: "-90", max: "90", "aria-label": "latitude" }),
        field("lon", { type: "number", step: "0.01", min: "-180", max: "180", "aria-label": "longitude" }),
        field("speed", { type: "number", step: "0.1", min: "0.1", max: "10", "aria-label": "speed m/s" }),
        element("td", {}, [remove])
      ]));
    });
  }

  map.on("click", function (event) { addAgent(event.latlng); });
  $("add-agent").addEventListener("click", function () { addAgent(map.getCenter()); });
  $("clear-agents").addEventListener("click", function () {
    state.agents.forEach(function (agent) { map.removeLayer(agent.marker); });
    state.agents = [];
    renderAgents();
  });

  // ---- plans: asked for, loaded by id, drawn per agent ----
  function planRequest() {
    var body = {
      agents: state.agents.map(function (agent) {
        return { id: agent.id, position: { lat: agent.lat, lon: agent.lon }, speed_mps: agent.speed };
      }),
      planner: $("planner").value,
      horizon: Number($("horizon").value),
      target: $("target").value,
      reserve: $("reserve").checked
    };
    if (state.dataset) body.dataset = state.dataset;
    var frame = frameFeature(state.frame);
    if ($("from-frame").checked && frame) body.start = frame.properties.start;
    return body;
  }

  $("submit").addEventListener("click", function () {
    if (!state.agents.length) {
      say("plan", "place at least one agent first: click the sea on the map", "notice");
      return;
    }
    var button = $("submit");
    button.disabled = true;
    button.textContent = "Planning…";
    clearMessage("plan");
    api("/v1/plans", { method: "POST", body: planRequest(), accept: GEOJSON + ", application/json;q=0.9" })
      .then(function (body) {
        var plan = addPlan(normalise(body));
        showSummary(plan);
        rememberPlans();
      }, function (error) { failed("plan", "no plan", error); })
      .then(function () {
        button.disabled = false;
        button.textContent = "Plan";
      });
  });

  // A plan as GeoJSON (path and step features) or as the JSON form, in one shape.
  function normalise(body) {
    if (body && body.type === "FeatureCollection") return fromGeoJSON(body);
    var reservations = body.reservations || [];
    // As the server's GeoJSON does: a step's hold is its agent's reservation of its node over an
    // interval that contains the step's time (start <= time < end).
    function holdOf(agentId, step) {
      var time = Date.parse(step.time);
      var hold = reservations.filter(function (r) {
        return r.agent_id === agentId && r.waypoint === step.waypoint &&
          Date.parse(r.start) <= time && time < Date.parse(r.end);
      })[0];
      return hold ? hold.status : null;
    }
    return {
      id: body.id, planner: body.planner, dataset: body.dataset, kg_version: body.kg_version,
      status: body.status, start: body.start, horizon: body.horizon, stale: body.stale,
      agents: body.agents.map(function (a) {
        return {
          agent_id: a.agent_id, speed_mps: a.speed_mps, observation_radius_km: a.observation_radius_km,
          expected_events: a.expected_events, score: a.score,
          steps: a.steps.map(function (s) {
            return {
              frame: s.frame, time: s.time, waypoint: s.waypoint, node_kind: s.kind, lat: s.lat, lon: s.lon,
              expected_events: s.expected_events, hazard_exposure: s.hazard_exposure,
              distance_km: s.distance_km,
              reservation: holdOf(a.agent_id, s)
            };
          })
        };
      })
    };
  }

  function fromGeoJSON(collection) {
    var agents = {};
    var order = [];
    function agentOf(id) {
      if (!agents[id]) {
        agents[id] = { agent_id: id, steps: [] };
        order.push(id);
      }
      return agents[id];
    }
    collection.features.forEach(function (feature) {
      var p = feature.properties || {};
      if (p.kind === "path") {
        var agent = agentOf(p.agent_id);
        ["speed_mps", "observation_radius_km", "expected_events", "score"].forEach(function (name) {
          agent[name] = p[name];
        });
      } else if (p.kind === "step") {
        var c = feature.geometry.coordinates;
        var reservation = p.reservation;
        agentOf(p.agent_id).steps.push({
          frame: p.frame, time: p.time, waypoint: p.waypoint, node_kind: p.node_kind,
          lat: c[1], lon: c[0], expected_events: p.expected_events,
          hazard_exposure: p.hazard_exposure, distance_km: p.distance_km,
          reservation: reservation && typeof reservation === "object" ? reservation.status : reservation || null
        });
      }
    });
    order.forEach(function (id) {
      agents[id].steps.sort(function (a, b) { return a.frame - b.frame; });
    });
    return {
      id: collection.id, planner: collection.planner, dataset: collection.dataset,
      kg_version: collection.kg_version, status: collection.status, start: collection.start,
      horizon: collection.horizon, stale: collection.stale,
      agents: order.map(function (id) { return agents[id]; })
    };
  }

  function addPlan(plan) {
    var old = state.plans.filter(function (p) { return p.id === plan.id; })[0];
    if (old) removePlan(old, true);
    var entry = { id: plan.id, plan: plan, layer: L.layerGroup(), nowCircles: [], visible: true };
    plan.agents.forEach(function (agent) { drawAgent(entry, agent); });
    entry.layer.addTo(layers.plans);
    state.plans.push(entry);
    renderPlanList();
    updatePlanFrame();
    var points = [];
    plan.agents.forEach(function (a) { a.steps.forEach(function (s) { points.push([s.lat, s.lon]); }); });
    if (points.length) {
      var bounds = L.latLngBounds(points);
      if (!map.getBounds().contains(bounds)) map.fitBounds(bounds.pad(0.3), { maxZoom: 7 });
    }
    countPaths();
    return entry;
  }

  function drawAgent(entry, agent) {
    var colour = colourOf(agent.agent_id);
    var line = agent.steps.map(function (s) { return [s.lat, s.lon]; });
    var radius = (agent.observation_radius_km || config.radiusKm) * 1000;
    if (!line.length) return;
    // Where it starts, with its observation radius: a dashed ring.
    L.circle(line[0], { renderer: renderers.plans, radius: radius, color: colour, weight: 1.2,
      dashArray: "5 5", fill: false, interactive: false, className: "waitr-observation start" })
      .addTo(entry.layer);
    // The radius at the slider's frame: a filled disc that follows the slider.
    var now = L.circle(line[0], { renderer: renderers.plans, radius: radius, color: colour, weight: 1.5,
      fillColor: colour, fillOpacity: 0.14, interactive: false, className: "waitr-observation now" });
    entry.nowCircles.push({ circle: now, agent: agent });
    L.polyline(line, { renderer: renderers.plans, color: "#ffffff", weight: 7, opacity: 0.75,
      interactive: false }).addTo(entry.layer);
    L.polyline(line, { renderer: renderers.plans, color: colour, weight: 3.5, opacity: 0.95,
      lineJoin: "round", className: "waitr-path", interactive: false }).addTo(entry.layer);
    agent.steps.forEach(function (step, k) {
      var isWaypoint = step.node_kind === "waypoint";
      var next = agent.steps[k + 1];
      var previous = agent.steps[k - 1];
      // An agent that waits at a node for some frames gets one label there: "3–6".
      var waits = next && next.lat === step.lat && next.lon === step.lon;
      var waited = previous && previous.lat === step.lat && previous.lon === step.lon;
      var last = k;
      while (agent.steps[last + 1] && agent.steps[last + 1].lat === step.lat &&
             agent.steps[last + 1].lon === step.lon) last += 1;
      var marker = L.circleMarker([step.lat, step.lon], {
        renderer: renderers.plans, radius: k === 0 ? 6 : 4.5, color: colour, weight: 2,
        fillColor: isWaypoint || k === 0 ? colour : "#ffffff", fillOpacity: 1,
        className: "waitr-step", bubblingMouseEvents: false
      }).addTo(entry.layer);
      if (!waited) {
        var label = waits ? step.frame + "–" + agent.steps[last].frame : String(step.frame);
        marker.bindTooltip(esc(label), {
          permanent: true, direction: "right", offset: [5, 0], className: "step-label"
        });
      }
      marker.bindPopup(stepPopup(agent, step));
    });
  }

  // A plan step's popup (HTML): whose step, when, where, what it gains, its hold.
  function stepPopup(agent, step) {
    return "<b>" + esc(agent.agent_id) + "</b> · frame " + esc(step.frame) + "<br>" + esc(when(step.time)) +
      "<br>" + esc(step.node_kind || "node") + " <small>" + esc(shortIri(step.waypoint)) + "</small>" +
      "<br>expected events " + esc(number(step.expected_events, 1)) +
      "<br>hazard exposure " + esc(number(step.hazard_exposure, 3)) +
      "<br>moved " + esc(number(step.distance_km, 1)) + " km" +
      (step.reservation ? "<br>reservation: " + esc(step.reservation) : "");
  }

  // The filled observation discs follow the slider: each at its agent's step of that frame.
  function updatePlanFrame() {
    state.plans.forEach(function (entry) {
      entry.nowCircles.forEach(function (item) {
        var step = item.agent.steps.filter(function (s) { return s.frame === state.frame; })[0];
        if (step && entry.visible) {
          item.circle.setLatLng([step.lat, step.lon]);
          if (!entry.layer.hasLayer(item.circle)) item.circle.addTo(entry.layer);
        } else if (entry.layer.hasLayer(item.circle)) {
          entry.layer.removeLayer(item.circle);
        }
      });
    });
  }

  function countPaths() {
    var drawn = 0;
    state.plans.forEach(function (entry) { if (entry.visible) drawn += entry.plan.agents.length; });
    mapElement.dataset.plans = String(state.plans.length);
    mapElement.dataset.paths = String(drawn);
  }

  function removePlan(entry, quietly) {
    layers.plans.removeLayer(entry.layer);
    state.plans.splice(state.plans.indexOf(entry), 1);
    if (!quietly) {
      renderPlanList();
      rememberPlans();
      countPaths();
    }
  }

  function renderPlanList() {
    var list = $("plans");
    list.innerHTML = "";
    if (!state.plans.length) {
      list.appendChild(element("li", { className: "empty", text: "none yet: use the form, or load one by id" }));
    }
    state.plans.forEach(function (entry) {
      var plan = entry.plan;
      var events = plan.agents.reduce(function (sum, a) { return sum + (a.expected_events || 0); }, 0);
      var show = element("input", { type: "checkbox", title: "show on the map" });
      show.checked = entry.visible;
      show.addEventListener("change", function () {
        entry.visible = show.checked;
        if (entry.visible) entry.layer.addTo(layers.plans);
        else layers.plans.removeLayer(entry.layer);
        updatePlanFrame();
        countPaths();
      });
      var what = element("span", { className: "what" }, [
        plan.planner + " · " + plan.agents.length + " agent" + (plan.agents.length === 1 ? "" : "s") +
          " · " + number(events, 0) + " events" + (plan.stale ? " · stale" : ""),
        element("br"),
        element("span", { className: "id", text: plan.id })
      ]);
      what.title = "show its summary";
      what.style.cursor = "pointer";
      what.addEventListener("click", function () { showSummary(entry); });
      var replan = element("button", { type: "button", className: "quiet", title: "plan again on the graph as it is now", text: "↻" });
      replan.addEventListener("click", function () {
        api("/v1/plans/" + encodeURIComponent(plan.id) + "/replan",
          { method: "POST", accept: GEOJSON + ", application/json;q=0.9" })
          .then(function (body) {
            clearMessage("plan");
            var fresh = addPlan(normalise(body));
            removePlan(entry);
            showSummary(fresh);
            rememberPlans();
          }, function (error) { failed("plan", "no new plan", error); });
      });
      var remove = element("button", { type: "button", className: "quiet", title: "take it off the map (the plan stays in the service)", text: "×" });
      remove.addEventListener("click", function () { removePlan(entry); });
      list.appendChild(element("li", { "data-plan": plan.id }, [show, what, replan, remove]));
    });
  }

  function showSummary(entry) {
    var plan = entry.plan;
    var box = $("summary");
    box.innerHTML = "";
    var held = 0;
    plan.agents.forEach(function (a) {
      a.steps.forEach(function (s) { if (s.reservation === "held") held += 1; });
    });
    box.appendChild(element("div", { className: "title",
      text: plan.planner + " plan on " + plan.dataset + ", from " + when(plan.start) }));
    var rows = plan.agents.map(function (a) {
      return element("tr", {}, [
        element("td", {}, [element("span", { className: "swatch", style: "display:inline-block;width:10px;height:10px;border-radius:50%;margin-right:5px;background:" + colourOf(a.agent_id) }), a.agent_id]),
        element("td", { text: String(a.steps.length) }),
        element("td", { text: number(a.expected_events, 1) }),
        element("td", { text: number(a.score, 1) })
      ]);
    });
    var total = plan.agents.reduce(function (sum, a) { return sum + (a.expected_events || 0); }, 0);
    rows.push(element("tr", {}, [
      element("th", { text: "all" }), element("th", { text: "" }),
      element("th", { text: number(total, 1) }), element("th", { text: "" })
    ]));
    box.appendChild(element("table", { className: "figures", id: "plan-summary" }, [
      element("thead", {}, [element("tr", {}, ["agent", "steps", "expected events", "score"].map(function (t) {
        return element("th", { text: t });
      }))]),
      element("tbody", {}, rows)
    ]));
    box.appendChild(element("p", { className: "muted", text:
      (held ? held + " waypoint holds" : "no waypoints held") + " · graph version " + plan.kg_version +
      (plan.stale ? " · stale: the data changed since, re-plan with ↻" : "") }));
  }

  function rememberPlans() {
    sessionStorage.setItem(STORED_PLANS, JSON.stringify(state.plans.map(function (p) { return p.id; })));
  }

  function loadPlan(id) {
    return api("/v1/plans/" + encodeURIComponent(id), { accept: GEOJSON + ", application/json;q=0.9" })
      .then(function (body) {
        clearMessage("load-plan");
        var entry = addPlan(normalise(body));
        rememberPlans();
        return entry;
      }, function (error) { failed("load-plan", "plan " + id + " did not load", error); });
  }

  $("load-plan").addEventListener("click", function () {
    var id = $("plan-id").value.trim();
    if (!id) return;
    loadPlan(id).then(function (entry) { if (entry) showSummary(entry); });
  });

  // Plans made elsewhere that hold waypoints now: the holds name their plans. (Every stored plan
  // is listed at /ogc/collections/plans/items; this button finds the ones that hold.)
  $("find-held").addEventListener("click", function () {
    api("/v1/reservations" + query({ status: "held", limit: 1000 })).then(function (holds) {
      clearMessage("held");
      var byPlan = {};
      holds.forEach(function (r) {
        var entry = byPlan[r.plan_id] = byPlan[r.plan_id] || { holds: 0, agents: {} };
        entry.holds += 1;
        entry.agents[r.agent_id] = true;
      });
      var list = $("held");
      list.innerHTML = "";
      var ids = Object.keys(byPlan);
      if (!ids.length) list.appendChild(element("li", { className: "empty", text: "no plan holds a waypoint now" }));
      ids.forEach(function (id) {
        var load = element("button", { type: "button", text: "Load" });
        load.addEventListener("click", function () {
          loadPlan(id).then(function (entry) { if (entry) showSummary(entry); });
        });
        list.appendChild(element("li", { "data-held-plan": id }, [
          element("span", { className: "what" }, [
            byPlan[id].holds + " holds · " + Object.keys(byPlan[id].agents).join(", "),
            element("br"), element("span", { className: "id", text: id })
          ]),
          load
        ]));
      });
    }, function (error) { failed("held", "the reservations are unavailable", error); });
  });

  // ---- the comparison: the paper's protocol on the stored data set, and its optimum ----
  var TARGET_NAMES = { waypoints: "events near the top waypoints", all: "all events" };
  // The optimum is solved in the background: the page asks again every POLL_MS until it is
  // known, at most MAX_POLLS times (minutes: well past the solver's time limit and a queue).
  var POLL_MS = 3000;
  var MAX_POLLS = 100;
  var polling = { token: 0, timer: null };

  function percent(value) {
    return value === null || value === undefined ? "–" : number(100 * value, 1) + " %";
  }

  // Each row: its label, its text for a column's figures, the number that ranks the planners
  // (null: none) and whether more (1) or less (-1) is better.
  function comparisonMetrics(report) {
    var other = TARGET_NAMES[report.other_target] || report.other_target;
    return [
      ["ECR", function (p) { return percent(p.ecr); }, function (p) { return p.ecr; }, 1],
      ["covered events", function (p) { return number(p.covered, 0); },
        function (p) { return p.covered; }, 1],
      ["share of the optimum", function (p) { return percent(p.ratio_to_optimum); },
        function (p) { return p.ratio_to_optimum; }, 1],
      ["ECR, " + other, function (p) { return percent(p.ecr_other); },
        function (p) { return p.ecr_other; }, 1],
      ["covered, " + other, function (p) { return number(p.covered_other, 0); },
        function (p) { return p.covered_other; }, 1],
      ["hazard exposure", function (p) { return number(p.hazard_exposure, 2); },
        function (p) { return p.hazard_exposure; }, -1],
      ["distance km", function (p) { return number(p.distance_km, 0); }, null, 0],
      ["planner time s", function (p) { return number(p.seconds, 2); }, null, 0]
    ];
  }

  // The optimum's column as a planner's figures; null while it is pending or failed.
  function optimumFigures(optimum) {
    if (!optimum || optimum.covered === undefined || optimum.covered === null) return null;
    return {
      ecr: optimum.ecr, covered: optimum.covered, ratio_to_optimum: 1,
      ecr_other: optimum.ecr_other, covered_other: optimum.covered_other,
      hazard_exposure: optimum.hazard_exposure, distance_km: optimum.distance_km,
      seconds: optimum.solver_seconds
    };
  }

  function stopPolling() {
    clearTimeout(polling.timer);
    polling.timer = null;
    return ++polling.token;
  }

  $("compare").addEventListener("click", function () {
    var button = $("compare");
    var agents = Math.min(10, Math.max(1, state.agents.length || 3));
    var horizon = Math.max(1, Number($("horizon").value) || config.horizon);
    var path = "/v1/comparison" + query({ dataset: state.dataset, agents: agents, horizon: horizon,
      planners: "waitr,greedy", target: $("target").value });
    var token = stopPolling();
    button.disabled = true;
    button.textContent = "Comparing…";
    mapElement.dataset.comparison = "running";
    delete mapElement.dataset.optimum;
    api(path).then(function (report) {
      clearMessage("comparison");
      showComparison(report);
      mapElement.dataset.comparison = "ready";
      followOptimum(path, report, token, 0);
    }, function (error) {
      mapElement.dataset.comparison = "failed";
      failed("comparison", "no comparison", error);
    }).then(function () {
      button.disabled = false;
      button.textContent = "Compare WAITR and greedy";
    });
  });

  // Asks for the comparison again until its optimum is known; a newer comparison stops it.
  function followOptimum(path, report, token, polls) {
    var status = (report.optimum || {}).status;
    if (status !== "pending") {
      mapElement.dataset.optimum = status === "failed" ? "failed" : "ready";
      return;
    }
    mapElement.dataset.optimum = "pending";
    if (polls >= MAX_POLLS) {
      mapElement.dataset.optimum = "gave-up";
      $("optimum-status").textContent = "Optimum: still pending; press Compare again to ask.";
      return;
    }
    polling.timer = setTimeout(function () {
      if (token !== polling.token) return;
      api(path).then(function (fresh) {
        if (token !== polling.token) return;
        clearMessage("comparison");
        showComparison(fresh);
        followOptimum(path, fresh, token, polls + 1);
      }, function (error) {
        if (token !== polling.token) return;
        // Busy: other comparisons run; the next poll may get through.
        if (error.status === 503) return followOptimum(path, report, token, polls + 1);
        mapElement.dataset.optimum = "failed";
        failed("comparison", "the optimum did not arrive", error);
      });
    }, POLL_MS);
  }

  function optimumText(optimum) {
    optimum = optimum || {};
    if (optimum.status === "pending") {
      return "Optimum: pending, being solved in the background (asked again every " +
        POLL_MS / 1000 + " s).";
    }
    if (optimum.status === "failed") return "Optimum: failed: " + (optimum.message || "no reason given");
    var text = "Optimum: " + optimum.status + ", gap " + percent(optimum.gap) + ", bound " +
      number(optimum.bound, 0) + " events, solved in " + number(optimum.solver_seconds, 1) +
      " s (time limit " + number(optimum.time_limit_s, 0) + " s).";
    if (optimum.status !== "optimal") {
      text += " Not proven optimal: a share can pass 100 %; the bound caps the optimum.";
    }
    return text;
  }

  function showComparison(report) {
    var box = $("comparison");
    box.innerHTML = "";
    var names = Object.keys(report.planners || {});
    var target = TARGET_NAMES[report.target] || report.target;
    var optimum = report.optimum || {};
    var best = optimumFigures(optimum);
    box.appendChild(element("div", { className: "title", text: report.dataset + " · " +
      report.agents + " agents · horizon " + report.horizon + " · " + report.frames + " frames · " +
      number(report.total, 0) + " events to cover (" + target + ")" }));
    var rows = comparisonMetrics(report).map(function (metric) {
      var values = names.map(function (n) { return metric[2] ? metric[2](report.planners[n]) : null; });
      var known = values.filter(function (v) { return v !== null && v !== undefined; });
      var top = !known.length || !metric[3] ? null : metric[3] > 0 ? Math.max.apply(null, known) : Math.min.apply(null, known);
      var cells = names.map(function (n, i) {
        var cell = element("td", { text: metric[1](report.planners[n]) });
        if (top !== null && names.length > 1 && values[i] === top) cell.className = "best";
        return cell;
      });
      var optimumCell = element("td", { className: "optimum",
        text: best ? metric[1](best) : optimum.status === "failed" ? "failed" : "pending" });
      return element("tr", {}, [element("td", { text: metric[0] })].concat(cells, [optimumCell]));
    });
    box.appendChild(element("table", { className: "figures", id: "comparison-table" }, [
      element("thead", {}, [element("tr", {}, [element("th", { text: "" })].concat(names.map(function (n) {
        return element("th", { text: n });
      }), [element("th", { className: "optimum", text: "optimum" })]))]),
      element("tbody", {}, rows)
    ]));
    box.appendChild(element("p", { id: "optimum-status", className: "muted", text: optimumText(optimum) }));
    box.appendChild(element("p", { className: "muted", text: "ECR (event coverage ratio): events " +
      "observed / the events to cover (" + target + "); the second ECR counts " +
      (TARGET_NAMES[report.other_target] || report.other_target) + ". Share of the optimum: " +
      "covered events / the most that any plan of these agents covers (a MILP on the true " +
      "events, within its time limit). Computed in " + number(report.elapsed_s, 1) + " s on graph version " +
      report.kg_version + " (kept until the graph changes)." }));
  }

  // The builders of the map's HTML and the plan reader, for the browser test to feed directly.
  window.waitrRender = {
    esc: esc, hazardTooltip: hazardTooltip, waypointTooltip: waypointTooltip, stepPopup: stepPopup,
    normalise: normalise, showComparison: showComparison
  };

  // ---- start ----
  renderAgents();
  renderPlanList();
  countPaths();
  loadAll().then(function () {
    var stored = [];
    try { stored = JSON.parse(sessionStorage.getItem(STORED_PLANS) || "[]"); } catch (e) { stored = []; }
    return stored.reduce(function (done, id) {
      return done.then(function () { return loadPlan(id); });
    }, Promise.resolve());
  });
})();
