// Drives headless Chromium through the live map as a user would, and prints what it saw as one
// JSON object:
//   node tests/browser/map_check.mjs URL SCREENSHOT.png PROFILE_DIR [full|load|xss]
// "load" stops once the page has loaded its data (for the API-key checks). "xss" answers the
// page with API data whose text holds markup (the server's answers, rewritten on the way) and
// reports what the page made of it, with the page's CSP bypassed so that only its escaping
// stands between the markup and the DOM. The pytest test (tests/api/test_map_page.py) starts the
// server and checks the figures.
import { chromium } from "playwright-core";

const [url, screenshot, profile, mode = "full"] = process.argv.slice(2);
const STEP_MS = 180_000;
// Markup that runs a script if any of the page's HTML builders lets it through.
const EVIL = '<img src=x onerror="window.__xss=1">';
// The README's two agents: open water, far enough apart to get paths of their own.
const AGENTS = [
  { lat: 25.5, lon: -86.5 },
  { lat: 24.5, lon: -84.0 },
];

const context = await chromium.launchPersistentContext(profile, {
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  bypassCSP: mode === "xss",
  viewport: { width: 1440, height: 900 },
  args: [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});
const result = { errors: [], requests: [] };
// Console errors from the last step, which provokes one on purpose, are kept apart.
let errorsGoTo = result.errors;
class Done extends Error {}

// Text made hostile and back: a data set's name is sent back to the server as it came.
const poison = (text) => EVIL + text;
const unpoison = (text) => (typeof text === "string" && text.startsWith(EVIL) ? text.slice(EVIL.length) : text);

// Rewrites the service's answers so that their names, kinds and IRIs carry EVIL.
function poisonBody(path, body) {
  const features = (body && body.features) || [];
  if (path === "/v1/datasets") features.forEach((f) => { f.properties.name = poison(f.properties.name); });
  if (path === "/v1/frames") body.dataset = poison(body.dataset);
  if (path === "/v1/hazards") features.forEach((f) => { f.properties.kind = poison(f.properties.kind); });
  if (path === "/v1/waypoints") features.forEach((f) => { f.properties.iri += "/" + EVIL; });
  if (path === "/v1/reservations") body.forEach((r) => { r.agent_id = poison(r.agent_id); });
  if (path.startsWith("/v1/plans/")) {
    body.dataset = poison(body.dataset);
    features.forEach((f) => {
      const p = f.properties;
      p.agent_id = poison(p.agent_id);
      if (p.kind !== "step") return;
      p.node_kind = poison(p.node_kind);
      p.waypoint += "/" + EVIL;
      p.reservation = poison(p.reservation);
    });
  }
  return body;
}

async function poisonRoutes(context) {
  await context.route("**/v1/**", async (route) => {
    const address = new URL(route.request().url());
    const dataset = address.searchParams.get("dataset");
    if (dataset) address.searchParams.set("dataset", unpoison(dataset));
    const response = await route.fetch({ url: address.toString() });
    let body;
    try {
      body = await response.json();
    } catch {
      return route.fulfill({ response });
    }
    return route.fulfill({ response, json: poisonBody(address.pathname, body) });
  });
}

// What the page made of EVIL: a tooltip or popup's text, and whether markup got into the DOM.
const shown = (page, selector) => page.$eval(selector, (el) => el.textContent);

try {
  const page = context.pages()[0] || (await context.newPage());
  page.setDefaultTimeout(STEP_MS);
  page.on("console", (message) => {
    if (message.type() === "error") errorsGoTo.push(`console: ${message.text()}`);
  });
  // Every CSP violation, as the page itself sees them (a report, not only a console line).
  await page.addInitScript(() => {
    window.__cspViolations = [];
    document.addEventListener("securitypolicyviolation", (event) => {
      window.__cspViolations.push(`${event.violatedDirective} ${event.blockedURI}`);
    });
  });
  if (mode === "xss") await poisonRoutes(context);
  page.on("pageerror", (error) => result.errors.push(`page: ${error.message}`));
  page.on("requestfailed", (request) => result.errors.push(`request failed: ${request.url()}`));
  page.on("request", (request) => result.requests.push(request.url()));

  const response = await page.goto(url, { waitUntil: "load" });
  result.csp = response.headers()["content-security-policy"] || null;
  await page.waitForSelector("#map[data-state=ready]");
  const mapData = () => page.$eval("#map", (el) => ({ ...el.dataset }));
  result.loaded = await mapData();
  result.waypointMarkers = await page.locator("path.waitr-waypoint").count();
  result.activeMarkers = await page.locator("path.waitr-waypoint.active").count();
  result.coastPaths = await page.locator(".leaflet-land-pane path").count();
  result.frameLabel = await page.textContent("#frame-label");
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));
  if (mode === "load") throw new Done();
  if (mode === "xss") {
    await checkEscaping(page);
    throw new Done();
  }

  // Place the agents by clicking the map where they are.
  const box = await page.locator("#map").boundingBox();
  for (const agent of AGENTS) {
    const point = await page.evaluate(
      ([lat, lon]) => window.waitrMap.latLngToContainerPoint([lat, lon]),
      [agent.lat, agent.lon],
    );
    await page.mouse.click(box.x + point.x, box.y + point.y);
  }
  result.agentRows = await page.locator("#agents tbody tr[data-agent]").count();
  await page.selectOption("#planner", "waitr");
  await page.fill("#horizon", "6");
  await page.click("#submit");
  await page.waitForFunction(
    () => Number(document.getElementById("map").dataset.paths) >= 2 || document.querySelector(".message"),
  );
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));
  result.afterPlan = await mapData();
  result.pathLines = await page.locator("path.waitr-path").count();
  result.stepMarkers = await page.locator("path.waitr-step").count();
  result.summaryRows = await page.locator("#plan-summary tbody tr").count();
  result.planListed = await page.locator("#plans li[data-plan]").count();

  // Move the slider with the keyboard, as a user would: two frames on.
  const before = (await mapData()).frame;
  await page.focus("#frame");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.waitForFunction(
    (old) => {
      const el = document.getElementById("map");
      return el.dataset.frame !== old && el.dataset.loading === "false";
    },
    before,
  );
  result.frameBefore = before;
  result.frameAfter = (await mapData()).frame;
  result.frameLabelAfter = await page.textContent("#frame-label");
  result.nowCircles = await page.locator("path.waitr-observation.now").count();
  result.countsText = await page.textContent("#counts");
  // What the frame shows: hazard shapes in the DOM (SVG), event cells on the canvas (counted by
  // the page), for the test to set against /v1/hazards and /v1/events of that frame.
  result.frameShown = await mapData();
  result.hazardPaths = await page.locator("path.waitr-hazard").count();

  await page.selectOption("#target", "waypoints");
  await page.click("#compare");
  await page.waitForFunction(() => ["ready", "failed"].includes(document.getElementById("map").dataset.comparison));
  const table = () => page.$$eval("#comparison-table tr", (rows) =>
    rows.map((row) => Array.from(row.children, (cell) => cell.textContent.trim())),
  );
  const comparisonRequests = () => result.requests.filter((u) => u.includes("/v1/comparison")).length;
  result.comparison = await table();
  result.optimumFirst = (await mapData()).optimum || null;
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));
  // The page polls until the optimum is known (its solver has a time limit), then stops.
  await page.waitForFunction(() => ["ready", "failed", "gave-up"].includes(document.getElementById("map").dataset.optimum));
  result.optimum = (await mapData()).optimum;
  result.comparisonWithOptimum = await table();
  result.optimumStatus = await page.textContent("#optimum-status");
  result.comparisonRequests = comparisonRequests();
  await page.waitForTimeout(4000); // past the page's poll interval
  result.comparisonRequestsLater = comparisonRequests();
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));

  // The panel scrolled to the comparison, the map with the plan at the slider's frame.
  await page.$eval("#comparison", (el) => el.scrollIntoView({ block: "end" }));
  await page.screenshot({ path: screenshot });
  result.screenshot = screenshot;

  // A plan made elsewhere, found through its holds and loaded by its id.
  await page.click("#find-held");
  await page.waitForSelector("#held li");
  result.heldPlans = await page.$$eval("#held li[data-held-plan]", (items) => items.map((li) => li.dataset.heldPlan));
  if (result.heldPlans.length) {
    await page.click("#held li[data-held-plan] button");
    await page.waitForFunction(() => document.getElementById("map").dataset.plans === "2");
    result.afterLoad = await mapData();
    result.jsonPlan = await readPlanBothWays(page, result.heldPlans[0]);
  }
  result.cspViolations = await page.evaluate(() => window.__cspViolations);

  // Last: the browser enforces the page's CSP, so an injected inline script does not run.
  errorsGoTo = result.probeErrors = [];
  result.inlineScriptRan = await page.evaluate(async () => {
    const script = document.createElement("script");
    script.textContent = "window.__inline = 1;";
    document.body.appendChild(script);
    await new Promise((resolve) => setTimeout(resolve, 100));
    return window.__inline === 1;
  });
  result.probeViolations = await page.evaluate(() => window.__cspViolations);
} catch (error) {
  if (!(error instanceof Done)) result.failure = String(error && error.stack ? error.stack : error);
} finally {
  await context.close();
}
console.log(JSON.stringify(result));

// A plan read as the JSON form and as GeoJSON, both through the page's normalise(): the steps'
// holds per agent and frame, each way.
async function readPlanBothWays(page, id) {
  return page.evaluate(async (planId) => {
    const read = async (accept) => {
      const answer = await fetch(`/v1/plans/${encodeURIComponent(planId)}`, { headers: { Accept: accept } });
      return answer.json();
    };
    const holds = (plan) => plan.agents.flatMap((a) => a.steps.map((s) => `${a.agent_id} ${s.frame} ${s.reservation}`));
    const json = await read("application/json");
    return {
      reservations: json.reservations.length,
      fromJson: holds(window.waitrRender.normalise(json)),
      fromGeoJson: holds(window.waitrRender.normalise(await read("application/geo+json"))),
    };
  }, id);
}

// The "xss" mode: every place the poisoned answers reach, and the HTML builders fed directly.
async function checkEscaping(page) {
  const seen = {};
  seen.badge = await shown(page, "#frame-badge");
  seen.datasetOption = await shown(page, "#dataset option");
  // A hazard's and a waypoint's tooltip, opened as a pointer over them opens them.
  for (const [name, selector] of [["hazard", "path.waitr-hazard"], ["waypoint", "path.waitr-waypoint"]]) {
    await page.locator(selector).first().dispatchEvent("mouseover");
    seen[name] = await shown(page, ".leaflet-tooltip:not(.step-label)");
    await page.locator(selector).first().dispatchEvent("mouseout");
  }
  // A plan of another user, found through its holds: the list, then a step's popup on the map.
  await page.click("#find-held");
  await page.waitForSelector("#held li[data-held-plan]");
  seen.held = await shown(page, "#held li[data-held-plan]");
  await page.click("#held li[data-held-plan] button");
  await page.waitForSelector("path.waitr-step");
  seen.summary = await shown(page, "#summary");
  await page.locator("path.waitr-step").nth(1).dispatchEvent("click");
  seen.popup = await shown(page, ".leaflet-popup-content");
  // The builders with EVIL in every text field, rendered as Leaflet renders them (innerHTML).
  seen.builders = await page.evaluate((evil) => {
    const render = window.waitrRender;
    const html = [
      render.hazardTooltip({ kind: evil, max_speed_mps: evil, cell_count: evil }, 0.5),
      render.waypointTooltip({ rank: evil, iri: "urn:x/" + evil, active: true, event_density: evil }),
      render.stepPopup({ agent_id: evil }, { frame: evil, time: evil, node_kind: evil, waypoint: evil,
        reservation: evil, expected_events: evil }),
    ];
    return html.map((text) => {
      const box = document.createElement("div");
      box.innerHTML = text;
      return { text: box.textContent, elements: Array.from(box.querySelectorAll("*"), (el) => el.tagName) };
    });
  }, EVIL);
  // The comparison panel fed a report whose every text holds EVIL (as the DOM builds it).
  seen.comparison = await page.evaluate((evil) => {
    const planner = { ecr: 0.5, covered: 10, ratio_to_optimum: 0.5, ecr_other: 0.4, covered_other: 12 };
    const report = (optimum) => ({ dataset: evil, agents: evil, horizon: evil, frames: evil, total: 20,
      target: evil, other_target: evil, kg_version: evil, elapsed_s: 1, planners: { [evil]: planner },
      optimum });
    return [
      { status: "failed", message: evil },
      { status: evil, covered: 20, total: 20, ecr: 1, gap: 0, bound: 20, solver_seconds: 1, time_limit_s: 20 },
    ].map((optimum) => {
      window.waitrRender.showComparison(report(optimum));
      const box = document.getElementById("comparison");
      return { text: box.textContent, elements: Array.from(box.querySelectorAll("*"), (el) => el.tagName) };
    });
  }, EVIL);
  // The JSON form of a plan: a hold covers its interval, not only the instant it starts at.
  seen.interval = await page.evaluate(() => {
    const step = (frame, time) => ({ frame, time, waypoint: "urn:w/1", kind: "waypoint", lat: 25, lon: -88 });
    const plan = window.waitrRender.normalise({
      id: "p", agents: [{ agent_id: "a", steps: [step(0, "2024-01-01T00:00:00Z"), step(1, "2024-01-01T03:00:00Z"),
        step(2, "2024-01-01T06:00:00Z")] }],
      reservations: [{ agent_id: "a", waypoint: "urn:w/1", start: "2024-01-01T00:00:00Z",
        end: "2024-01-01T06:00:00Z", status: "held" }],
    });
    return plan.agents[0].steps.map((s) => s.reservation);
  });
  await page.waitForTimeout(300); // an <img src=x> would have failed to load by now
  seen.xss = await page.evaluate(() => window.__xss === undefined ? null : window.__xss);
  seen.injected = await page.evaluate(() => document.querySelectorAll("img[src='x'], [onerror]").length);
  result.escaping = seen;
}
